"""The identity scene family: each phenomenon the held-out benchmark needs is in the generated sessions."""

from __future__ import annotations

import math

import numpy as np
import pytest

from lab.sim.library import object_type
from lab.sim.output import cache_key
from lab.sim.robot import RobotSettings, render_session
from lab.sim.scenes import (
    GeneratorSpec,
    IdentityPlan,
    Placement,
    SceneSpec,
    identity_plan,
    identity_scene,
    replica,
    scene_from_name,
)
from matcher import CoveredRegion
from react_sg_client.errors import SceneSpecError

#: A small identity scene (12 objects in session 1), and one whose session 3 maps part of the room only.
SMALL = GeneratorSpec(objects=12, sessions=3, seed=1, family="identity")
PARTIAL = next(
    GeneratorSpec(objects=12, sessions=3, seed=s, family="identity")
    for s in range(50)
    if identity_plan(GeneratorSpec(objects=12, sessions=3, seed=s, family="identity")).partial_session == 2
)


@pytest.fixture(scope="module")
def small() -> tuple[SceneSpec, IdentityPlan]:
    """The small identity scene and its plan."""
    return identity_scene(SMALL), identity_plan(SMALL)


def _at(spec: SceneSpec, session: int) -> dict[str, Placement]:
    return {p.instance: p for p in spec.sessions[session]}


def test_identity_scene_three_sessions_seeded(small: tuple[SceneSpec, IdentityPlan]) -> None:
    """Three sessions of 12..30 objects, the same for the same seed, each session walked its own way."""
    spec, _ = small
    assert len(spec.sessions) == 3 and all(12 <= len(s) <= 30 for s in spec.sessions)
    assert spec == identity_scene(SMALL)
    assert spec != identity_scene(GeneratorSpec(objects=12, sessions=3, seed=2, family="identity"))
    assert len({spec.walk(i) for i in range(3)}) == 3


def test_identity_scene_variant_appears_only_in_later_session(small: tuple[SceneSpec, IdentityPlan]) -> None:
    """The main type's variants (a part, a colour detail) share its label and first appear in sessions 2 and 3."""
    spec, plan = small
    first = {p.type_name for p in spec.sessions[0]}
    label = object_type(plan.main_type).semantic_label
    assert len(plan.variants) == 2
    for session, variant in zip((1, 2), plan.variants, strict=True):
        kind = _at(spec, session)[variant].type_name
        assert kind.startswith(plan.main_type + "_") and kind not in first
        assert object_type(kind).semantic_label == label
        assert variant not in _at(spec, session - 1)


def test_identity_scene_twin_removed_and_added_elsewhere(small: tuple[SceneSpec, IdentityPlan]) -> None:
    """One main chair leaves in session 2 and a new identical one stands at least 2.5 m from where it was."""
    spec, plan = small
    before, after = _at(spec, 0), _at(spec, 1)
    assert plan.twin_removed in before and plan.twin_removed not in after
    assert plan.twin_added in after and plan.twin_added not in before
    gone, added = before[plan.twin_removed], after[plan.twin_added]
    assert gone.type_name == added.type_name == plan.main_type
    assert math.hypot(gone.x - added.x, gone.y - added.y) >= 2.5 - 0.31  # jitter moved it before it went


def test_identity_scene_swap_exchanges_identical_objects(small: tuple[SceneSpec, IdentityPlan]) -> None:
    """Each swapped pair is of one type and each takes (about) the other's place."""
    spec, plan = small
    assert plan.swapped
    for session, (a, b) in enumerate(plan.swapped, start=1):
        before, after = _at(spec, session - 1), _at(spec, session)
        assert before[a].type_name == before[b].type_name
        near = math.hypot(after[a].x - before[b].x, after[a].y - before[b].y)
        far = math.hypot(after[a].x - before[a].x, after[a].y - before[a].y)
        assert near < 0.31 < far


def test_identity_scene_object_leaves_and_returns_elsewhere(small: tuple[SceneSpec, IdentityPlan]) -> None:
    """The unique object is in session 1, gone in session 2, back in session 3 well away from where it was."""
    spec, plan = small
    s1, s2, s3 = (_at(spec, i) for i in range(3))
    assert plan.leaver in s1 and plan.leaver not in s2 and plan.leaver in s3
    assert sum(p.type_name == s1[plan.leaver].type_name for p in s1.values()) == 1
    assert math.hypot(s3[plan.leaver].x - s1[plan.leaver].x, s3[plan.leaver].y - s1[plan.leaver].y) > 1.0


def test_identity_scene_small_object_moves_between_tables(small: tuple[SceneSpec, IdentityPlan]) -> None:
    """The moved small object stands on another table in the next session, and so moves in the world."""
    spec, plan = small
    moved = plan.moved_between_tables[0]
    before, after = _at(spec, 0)[moved], _at(spec, 1)[moved]
    assert object_type(before.type_name).mount == "top"
    assert before.on is not None and after.on is not None and before.on != after.on
    assert math.hypot(before.x - after.x, before.y - after.y) > 0.5


def test_identity_family_varies_assets_rooms_and_walks() -> None:
    """Across seeds the main chair type, room size, colours and the third walk differ."""
    specs = [identity_scene(GeneratorSpec(objects=20, seed=s, family="identity")) for s in range(8)]
    plans = [identity_plan(GeneratorSpec(objects=20, seed=s, family="identity")) for s in range(8)]
    assert len({p.main_type for p in plans}) > 3
    assert len({(s.room.width, s.room.depth) for s in specs}) == len(specs)
    assert len({s.room.floor_rgba for s in specs}) > 1
    assert len({s.walk(2) for s in specs}) == len(specs)
    assert {p.partial_session for p in plans} == {None, 2}


def test_identity_scene_room_too_small_for_two_tables_grows() -> None:
    """Seed 1047 of the held-out set draws an 8.5 × 6.7 m room that holds one table: the room grows by 1 m a
    side and is furnished with at least two; a room the caller sized (4 × 4 m) is refused naming the seed."""
    spec = identity_scene(GeneratorSpec(objects=20, sessions=3, seed=1047, family="identity"))
    assert (spec.room.width, spec.room.depth) == (9.5, 7.7)
    tables = {p.instance for p in spec.sessions[0] if object_type(p.type_name).semantic_label == "table"}
    assert len(tables) >= 2
    with pytest.raises(SceneSpecError, match=r"seed 1047: room 4\.0×4\.0 m holds fewer than 2 tables"):
        identity_scene(GeneratorSpec(objects=20, sessions=3, seed=1047, family="identity", width=4.0, depth=4.0))


def test_identity_scene_from_spec_string() -> None:
    """``generated:family=identity,...`` names the family; other generated specs are unchanged."""
    spec = scene_from_name("generated:family=identity,objects=12,seed=1", sessions=3)
    assert spec.sessions == identity_scene(SMALL).sessions and spec.name == "identity_001"
    assert not scene_from_name("generated:objects=25,size=9x7,seed=3").walks


def test_cache_key_scenes_without_walks_unchanged() -> None:
    """Per-session walks leave the render keys of replicas and furnished scenes as they were (their caches)."""
    settings = RobotSettings()
    # Digest prefixes of the keys before walks existed (commit 54b419f), taken again when RENDER_VERSION became 2
    # (boxes with their oriented sides): the version is the only input that changed.
    assert cache_key(replica("flat", sessions=3), settings).startswith("8295ce42bdbb08ab")
    assert cache_key(scene_from_name("generated:objects=25,size=9x7,seed=3", sessions=3), settings).startswith(
        "4d2a74d867755b40"
    )


def test_render_partial_walk_maps_only_its_region() -> None:
    """A partial session's covered region is its walk's region; nodes lie inside it, objects outside are unmapped."""
    spec = identity_scene(PARTIAL)
    walk = spec.walk(2)
    assert walk.region is not None and not walk.closed
    rendered = render_session(spec, 2, RobotSettings(stop_spacing=1.5))
    session = rendered.session
    assert session.covered_region is not None
    np.testing.assert_allclose(session.covered_region.polygon, np.asarray(walk.region))
    region = CoveredRegion(polygons=(session.covered_region.polygon,))
    assert region.contains(np.array([o.position for o in session.objects])).all()
    assert rendered.outside and not set(rendered.outside) & set(rendered.identities.values())
    assert set(rendered.outside) <= {p.instance for p in spec.sessions[2]}


def test_own_size_mug_handle_lengthens_footprint_cup_round() -> None:
    """A mug's own box is 0.165 m long with its handle and a cup's 0.12 m; turned, only the world box changes."""
    mug, cup = object_type("mug_red"), object_type("cup_red")
    np.testing.assert_allclose(mug.own_size(), [0.165, 0.12, 0.12], atol=1e-9)
    np.testing.assert_allclose(cup.own_size(), [0.12, 0.12, 0.12], atol=1e-9)
    low, high = mug.world_box(0.0, 0.0, 0.0, math.pi / 2)
    np.testing.assert_allclose(high - low, [0.12, 0.165, 0.12], atol=1e-9)

"""react-sg's cues (Absent/New cost, size) against the paper's method: exactness of paper mode, each phenomenon.

Paper mode is checked against ``paper_golden.json``, written from ``match_session`` before the cues existed.
The phenomena of issue #13 are each one small hand-built scene: a variant appearing later, a twin removed and
another added far away, an object that leaves and comes back, a region not covered.
"""

from __future__ import annotations

import dataclasses
import itertools
import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from matcher_scenes import obs
from paper_golden import (
    GOLDEN,
    PINNED_FIELDS,
    GoldenScene,
    decisions_digest,
    digest,
    golden_scenes,
)

from matcher import (
    BoundingBox,
    ChangeSet,
    CoveredRegion,
    DecisionKind,
    InvalidInputError,
    MapState,
    MatchMethod,
    MatchParameters,
    ObjectState,
    Observation,
    apply_to_map_state,
    build_map_state,
    match_session,
)
from matcher.geometry import extent_row, size_differences, size_groups

PAPER = MatchMethod.PAPER
CHAIR = np.array([0.45, 0.45, 0.9])


def _boxed(o: Observation, extent: np.ndarray = CHAIR) -> Observation:
    """``o`` with an axis-aligned box of ``extent`` centred on its position."""
    half = np.asarray(extent, dtype=np.float64) / 2.0
    return dataclasses.replace(o, bbox=BoundingBox(o.position - half, o.position + half))


def _run(scene: GoldenScene, **kwargs: object) -> ChangeSet:
    params = MatchParameters(
        visual_threshold=scene.visual_threshold,
        max_travel_distance=scene.max_travel_distance,
        **kwargs,  # type: ignore[arg-type]
    )
    return match_session(scene.session, scene.map_state, params, covered_region=scene.covered_region)


def _with_sizes(scene: GoldenScene, rng: np.random.Generator) -> GoldenScene:
    """The scene with random boxes (and views) on every observation and random extents on every map object."""
    session = tuple(
        dataclasses.replace(
            _boxed(o, rng.uniform(0.2, 2.0, 3)),
            view_embeddings=None if o.embedding is None else o.embedding + rng.normal(size=(3, o.embedding.size)),
        )
        for o in scene.session
    )
    objects = tuple(dataclasses.replace(o, extent=rng.uniform(0.2, 2.0, 3)) for o in scene.map_state.objects)
    return dataclasses.replace(scene, session=session, map_state=MapState(objects, scene.map_state.clusters))


GOLDEN_SCENES = list(golden_scenes())
PINNED = json.loads(GOLDEN.read_text())


def test_golden_file_covers_every_scene() -> None:
    """The golden file pins exactly the scenes the builder makes (none silently dropped)."""
    assert sorted(PINNED) == sorted(s.name for s in GOLDEN_SCENES) and len(PINNED) == 38


@pytest.mark.parametrize("scene", GOLDEN_SCENES, ids=lambda s: s.name)
def test_match_session_paper_mode_reproduces_pinned_paper_method(scene: GoldenScene) -> None:
    """Paper mode gives today's paper method bit for bit, boxes or not, and leaves the new audit fields empty."""
    cs = _run(scene, method=PAPER)
    assert digest(cs, PINNED_FIELDS) == PINNED[scene.name]["change_set"]
    assert decisions_digest(cs) == PINNED[scene.name]["decisions"]
    sized = _run(_with_sizes(scene, np.random.default_rng(3)), method=PAPER)
    assert digest(sized, PINNED_FIELDS) == PINNED[scene.name]["change_set"]
    audit = {(d.size_difference, d.unmatched_cost, d.nearest_travel_distance, d.novelty) for d in sized.decisions}
    assert audit <= {(None, None, None, None)}


@pytest.mark.parametrize("scene", GOLDEN_SCENES, ids=lambda s: s.name)
def test_match_session_react_sg_cues_off_equals_paper(scene: GoldenScene) -> None:
    """With both cues switched off, react-sg is the paper's method."""
    cs = _run(
        _with_sizes(scene, np.random.default_rng(5)), unmatched_cost=None, size_tolerance=None, novelty_ratio=None
    )
    assert digest(cs, PINNED_FIELDS) == PINNED[scene.name]["change_set"]


def test_match_session_default_equals_paper_without_boxes() -> None:
    """The default's only cue is size: on scenes without boxes it is the paper's method exactly."""
    for scene in GOLDEN_SCENES:
        assert digest(_run(scene), PINNED_FIELDS) == PINNED[scene.name]["change_set"], scene.name


def test_match_session_unmatched_cost_differs_from_paper_only_beyond_it() -> None:
    """With an Absent/New cost u, the result is the paper's wherever paper matched nothing as far as 2u."""
    cost = 1.5
    same = differ = 0
    for scene in GOLDEN_SCENES:
        paper = _run(scene, method=PAPER)
        costed = _run(scene, unmatched_cost=cost)
        if all(m.travel_distance < 2 * cost for m in paper.matched):
            assert digest(costed, PINNED_FIELDS) == digest(paper, PINNED_FIELDS), scene.name
            same += 1
        else:
            assert all(m.travel_distance < 2 * cost for m in costed.matched)
            differ += digest(costed, PINNED_FIELDS) != digest(paper, PINNED_FIELDS)
    assert same >= 5 and differ >= 5


def _brute_force_with_costs(cost: np.ndarray, unmatched: float) -> float:
    """Least ΣD + unmatched × (rows left + columns left) over every partial one-to-one assignment."""
    n, m = cost.shape
    best = float(unmatched * (n + m))
    for size in range(1, min(n, m) + 1):
        for rows in itertools.combinations(range(n), size):
            for cols in itertools.permutations(range(m), size):
                total = float(sum(cost[r, c] for r, c in zip(rows, cols, strict=True)))
                best = min(best, float(total + unmatched * (n + m - 2 * size)))
    return best


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(0, 5), m=st.integers(0, 5), u=st.floats(0.2, 6.0))
def test_match_session_unmatched_cost_is_brute_force_optimum(seed: int, n: int, m: int, u: float) -> None:
    """Among identical objects, react-sg minimises ΣD plus the cost of every Absent object and New observation."""
    rng = np.random.default_rng(seed)
    old = [obs(f"m{k}", "chair", [*rng.uniform(0, 10, 2), 0], [1, 0]) for k in range(m)]
    new = [obs(f"o{k}", "chair", [*rng.uniform(0, 10, 2), 0], [1, 0]) for k in range(n)]
    params = MatchParameters(visual_threshold=0.5, unmatched_cost=u)
    cs = match_session(new, build_map_state(old, params), params)
    cost = np.array([[np.linalg.norm(a.position - b.position) for b in old] for a in new]).reshape(n, m)
    achieved = cs.total_travel_distance + u * (len(cs.new) + len(cs.absent))
    assert achieved == pytest.approx(_brute_force_with_costs(cost, u))
    # Every decision of an assignment records its cost; against an empty map nothing was assigned.
    assert all(d.unmatched_cost == u for d in cs.decisions if m > 0 or d.kind == DecisionKind.ABSENT)


def test_match_session_twin_removed_and_added_far_is_absent_and_new() -> None:
    """One of three identical chairs removed and a twin added 5 m away: Absent + New, not a 5 m move."""
    look = [1.0, 0.0]
    map_state = build_map_state([obs(f"c{k}", "chair", [k * 1.0, 0, 0], look) for k in range(3)])
    session = [obs("s0", "chair", [0.1, 0, 0], look), obs("s1", "chair", [1.1, 0, 0], look)]
    session.append(obs("far", "chair", [2.0, 5.0, 0], look))
    cs = match_session(session, map_state, MatchParameters(unmatched_cost=1.5))
    assert sorted((m.observation_id, m.object_id) for m in cs.matched) == [("s0", "c0"), ("s1", "c1")]
    assert cs.absent == ("c2",) and [n.observation_id for n in cs.new] == ["far"]
    (new_decision,) = [d for d in cs.decisions if d.kind == DecisionKind.NEW]
    assert new_decision.nearest_travel_distance == pytest.approx(5.0)
    assert new_decision.unmatched_cost == 1.5 and "Absent" in new_decision.reason
    paper = match_session(session, map_state, MatchParameters(method=PAPER))
    assert ("far", "c2") in {(m.observation_id, m.object_id) for m in paper.matched}


def test_match_session_unmatched_cost_by_class_overrides_default() -> None:
    """A class allowed to travel far (journals between tables) keeps its long move."""
    map_state = build_map_state([obs("j", "journal", [0, 0, 0.8], [0, 1])])
    session = [obs("x", "journal", [6, 0, 0.8], [0, 1])]
    assert match_session(session, map_state, MatchParameters(unmatched_cost=1.5)).matched == ()
    params = MatchParameters(unmatched_cost=1.5, unmatched_cost_by_class=(("journal", 4.0),))
    assert [m.object_id for m in match_session(session, map_state, params).matched] == ["j"]


def test_match_session_larger_variant_appearing_later_is_new() -> None:
    """With the size cue on, a chair like the map's identical ones but 30 % taller is New, in a cluster of its own."""
    look = [1.0, 0.0]
    first = [_boxed(obs(f"c{k}", "chair", [k * 1.0, 0, 0], look)) for k in range(4)]
    map_state = apply_to_map_state(MapState(), first, match_session(first, MapState()))
    taller = _boxed(obs("v", "chair", [4.0, 0, 0], [1.02, 0.0]), CHAIR * [1.0, 1.0, 1.3])
    session = [_boxed(obs(f"s{k}", "chair", [k * 1.0, 0.05, 0], look)) for k in range(4)] + [taller]
    cs = match_session(session, map_state, MatchParameters(visual_threshold=0.5, size_tolerance=0.2))
    assert len(cs.matched) == 4 and [n.observation_id for n in cs.new] == ["v"]
    assert cs.new[0].cluster_key.startswith("new:")
    (decision,) = [d for d in cs.decisions if d.kind == DecisionKind.NEW]
    assert "size" in decision.reason
    paper = match_session(session, map_state, MatchParameters(visual_threshold=0.5, method=PAPER))
    assert not paper.new[0].cluster_key.startswith("new:")  # the paper absorbs it into the chairs


def test_match_session_turned_twin_same_size() -> None:
    """An identical chair turned by 45° has a wider axis-aligned box but is still the same object."""
    look = [1.0, 0.0]
    first = [_boxed(obs("c", "chair", [0, 0, 0], look))]
    map_state = apply_to_map_state(MapState(), first, match_session(first, MapState()))
    turned = _boxed(obs("s", "chair", [0.2, 0, 0], look), np.array([0.636, 0.636, 0.9]))
    cs = match_session([turned], map_state, MatchParameters(size_tolerance=0.2))
    assert [m.object_id for m in cs.matched] == ["object-0"]
    assert cs.decisions[0].size_difference == 0.0


def test_match_session_returning_object_gets_identity_back() -> None:
    """An object absent in session 2 that comes back in session 3 is matched to its old identity."""
    look_a, look_b = [1.0, 0.0], [0.0, 1.0]
    first = [obs("a", "chair", [0, 0, 0], look_a), obs("b", "chair", [3, 0, 0], look_a)]
    first.append(obs("t", "table", [5, 5, 0], look_b))
    state = build_map_state(first)
    second = [obs("a2", "chair", [0.1, 0, 0], look_a), obs("t2", "table", [5, 5, 0], look_b)]
    cs2 = match_session(second, state)
    assert cs2.absent == ("b",)
    state = apply_to_map_state(state, second, cs2)
    third = [*second, obs("b3", "chair", [3.8, 0.5, 0], look_a)]
    third = [dataclasses.replace(o, id=o.id.replace("2", "3")) for o in third]
    cs3 = match_session(third, state)
    assert ("b3", "b") in {(m.observation_id, m.object_id) for m in cs3.matched} and cs3.new == ()


def test_match_session_unobserved_is_not_absent_and_comes_back() -> None:
    """Objects outside the covered region become unobserved, not absent, and match again when seen."""
    look = [1.0, 0.0]
    state = build_map_state([obs("in", "chair", [1, 1, 0], look), obs("out", "chair", [9, 9, 0], look)])
    region = CoveredRegion(polygons=(np.array([[0.0, 0.0], [5.0, 0.0], [5.0, 5.0], [0.0, 5.0]]),))
    second = [obs("in2", "chair", [1.2, 1, 0], look)]
    cs = match_session(second, state, covered_region=region)
    assert cs.absent == () and cs.unobserved == ("out",)
    state = apply_to_map_state(state, second, cs, new_object_id=_own_id)
    third = [obs("in3", "chair", [1.2, 1, 0], look), obs("out3", "chair", [9, 9.2, 0], look)]
    assert {m.object_id for m in match_session(third, state).matched} == {"in", "out"}


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(0, 10), m=st.integers(0, 10))
def test_match_session_react_sg_with_sizes_order_independent(seed: int, n: int, m: int) -> None:
    """With boxes of two sizes, views, the Absent/New cost, the size cue and the rematch, shuffling the input never
    changes the change set."""
    rng = np.random.default_rng(seed)

    def chair(ident: str) -> Observation:
        look = np.array([float(rng.integers(0, 2)), 1.0])
        views = look + rng.normal(size=(int(rng.integers(1, 4)), 2)) * float(rng.choice([0.01, 0.3]))
        plain = obs(ident, "chair", [*rng.uniform(0, 6, 2), 0], np.median(views, axis=0))
        sized = _boxed(plain, CHAIR * [1, 1, float(rng.choice([1.0, 1.4]))] * rng.uniform(0.97, 1.03))
        return dataclasses.replace(sized, view_embeddings=views)

    def chairs(prefix: str, count: int) -> list[Observation]:
        return [chair(f"{prefix}{k}") for k in range(count)]

    first = chairs("m", m)
    state = apply_to_map_state(MapState(), first, match_session(first, MapState()))
    session = chairs("o", n)
    params = MatchParameters(unmatched_cost=1.5, novelty_ratio=1.6, size_tolerance=0.2, rematch_factor=1.5)
    expected = match_session(session, state, params)
    shuffled = MapState(
        objects=tuple(state.objects[k] for k in rng.permutation(len(state.objects))),
        clusters=tuple(state.clusters[k] for k in rng.permutation(len(state.clusters))),
    )
    again = match_session([session[k] for k in rng.permutation(n)], shuffled, params)
    assert digest(again, (*PINNED_FIELDS, "decisions")) == digest(expected, (*PINNED_FIELDS, "decisions"))


def test_size_differences_yaw_invariant_and_height_sensitive() -> None:
    """A turned box differs by nothing; a 30 % taller one by about 23 %; unknown extents by nothing."""
    square = np.array([[0.45, 0.45, 0.9]])
    turned = np.array([[0.636, 0.636, 0.9]])
    taller = np.array([[0.45, 0.45, 1.17]])
    assert size_differences(square, turned)[0, 0] == 0.0
    assert size_differences(square, taller)[0, 0] == pytest.approx(0.27 / 1.17)
    assert size_differences(square, np.full((1, 3), np.nan))[0, 0] == 0.0
    assert size_differences(square, np.zeros((0, 3))).shape == (1, 0)


def test_size_groups_split_by_height_whatever_the_order() -> None:
    """Heights are cut where neighbours differ by more than the tolerance; row order does not matter."""
    extents = np.array([[0.4, 0.4, 0.9], [0.4, 0.4, 1.3], [0.4, 0.4, 0.92], [np.nan] * 3, [0.4, 0.4, 1.28]])
    assert size_groups(extents, 0.1) == [[0, 2], [1, 4], [3]]
    order = [4, 3, 2, 1, 0]
    regrouped = [sorted(order[i] for i in g) for g in size_groups(extents[order], 0.1)]
    assert sorted(regrouped) == sorted([[0, 2], [1, 4], [3]])


def test_match_session_bad_bbox_raises_naming_field() -> None:
    """A box whose min exceeds its max is refused with the observation's index and id."""
    bad = dataclasses.replace(obs("a", "chair", [0, 0, 0]), bbox=BoundingBox(np.ones(3), np.zeros(3)))
    with pytest.raises(InvalidInputError, match=r"observations\[0\]\.bbox \(id 'a'\): min .* exceeds max"):
        match_session([bad], MapState())


def test_match_session_negative_extent_raises_naming_field() -> None:
    """A map object with a negative extent is refused naming the field."""
    state = build_map_state([obs("a", "chair", [0, 0, 0])])
    broken = MapState((dataclasses.replace(state.objects[0], extent=np.array([-1.0, 1, 1])),), state.clusters)
    with pytest.raises(InvalidInputError, match=r"map_state\.objects\[0\]\.extent \(id 'a'\) must be >= 0"):
        match_session([], broken)


def _viewed(ident: str, x: float, sides: tuple[int, ...], rng: np.random.Generator, offset: float = 0.0) -> Observation:
    """A chair seen from ``sides`` (each side its own look, 1.41 apart); ``offset`` adds a part seen from all sides."""
    views = np.array([np.eye(8)[side] + offset * np.eye(8)[6] + rng.normal(size=8) * 0.01 for side in sides])
    return dataclasses.replace(
        obs(ident, "chair", [x, 0, 0], np.median(views, axis=0), len(sides)), view_embeddings=views
    )


CHAIR_SIDES = ((0, 1), (2, 3), (1, 2), (0, 3), (0, 2))


def test_match_session_same_size_variant_appearing_later_is_new() -> None:
    """Identical chairs seen from different sides are farther apart by medians than a variant is; views tell."""
    rng = np.random.default_rng(0)
    first = [_viewed(f"c{k}", 2.0 * k, sides, rng) for k, sides in enumerate(CHAIR_SIDES)]
    params = MatchParameters(visual_threshold=1.2, novelty_ratio=1.6)
    map_state = build_map_state(first, params)
    assert len(map_state.clusters) == 1
    second = [_viewed(f"s{k}", 2.0 * k + 0.1, sides[::-1], rng) for k, sides in enumerate(CHAIR_SIDES)]
    second.append(_viewed("v", 11.0, (1, 3), rng, offset=0.3))
    cs = match_session(second, map_state, params)
    assert sorted(m.observation_id for m in cs.matched) == [f"s{k}" for k in range(5)]
    (new,) = cs.new
    assert new.observation_id == "v" and new.cluster_key.startswith("new:")
    (decision,) = [d for d in cs.decisions if d.kind == DecisionKind.NEW]
    assert decision.novelty is not None and decision.novelty > 1.6 and "variant" in decision.reason
    assert all(d.novelty is not None and d.novelty < 1.6 for d in cs.decisions if d.kind == DecisionKind.MATCHED)
    paper = match_session(second, map_state, dataclasses.replace(params, method=PAPER))
    (paper_new,) = paper.new
    assert paper_new.cluster_key == map_state.clusters[0].id  # the paper absorbs the variant into the chairs


def test_match_session_view_embeddings_wrong_shape_raise_naming_field() -> None:
    """View embeddings of another dimension than the node embedding are refused naming the field and id."""
    bad = dataclasses.replace(obs("a", "chair", [0, 0, 0], [1.0, 0.0]), view_embeddings=np.ones((2, 3)))
    with pytest.raises(InvalidInputError, match=r"observations\[0\]\.view_embeddings \(id 'a'\) must have shape"):
        match_session([bad], MapState())


def _own_id(o: Observation) -> str:
    return o.id


def test_match_session_unmatched_cost_large_only_for_large_classes() -> None:
    """The large objects' cost splits a chair's 5 m 'move' among twins but lets a mug travel between tables."""
    look = [1.0, 0.0]
    mug = np.array([0.1, 0.1, 0.15])
    chairs = [_boxed(obs(f"c{k}", "chair", [k * 1.0, 0, 0], look)) for k in range(3)]
    mugs = [_boxed(obs(f"m{k}", "mug", [k * 1.0, 3, 0.8], [0, 1]), mug) for k in range(2)]
    map_state = build_map_state(chairs + mugs)
    session = [_boxed(obs("s0", "chair", [0.1, 0, 0], look)), _boxed(obs("s1", "chair", [1.1, 0, 0], look))]
    session += [_boxed(obs("far", "chair", [2.0, 5.0, 0], look))]
    session += [
        _boxed(obs("n0", "mug", [0.0, 3, 0.8], [0, 1]), mug),
        _boxed(obs("n1", "mug", [5.0, 6, 0.8], [0, 1]), mug),
    ]
    params = MatchParameters(unmatched_cost_large=0.5, large_extent=0.5)
    cs = match_session(session, map_state, params)
    pairs = {m.observation_id: m.object_id for m in cs.matched}
    assert "far" not in pairs and [n.observation_id for n in cs.new] == ["far"]
    assert pairs["n1"] == "m1"  # 5.8 m, but mugs are small: a move, not Absent + New
    (absent,) = [d for d in cs.decisions if d.kind == DecisionKind.ABSENT]
    assert absent.object_id == "c2" and absent.unmatched_cost == 0.5
    # A cost named for the class wins over the size rule.
    named = dataclasses.replace(params, unmatched_cost_by_class=(("chair", 4.0),))
    assert ("far", "c2") in {(m.observation_id, m.object_id) for m in match_session(session, map_state, named).matched}


def test_match_session_absent_only_object_of_its_kind_returns_far_matched() -> None:
    """An object that left (absent) and comes back 4 m away, the only one of its kind, keeps its identity."""
    params = MatchParameters(unmatched_cost_large=0.5)
    lamp = np.array([0.4, 0.4, 1.6])
    first = [_boxed(obs("lamp", "lamp", [0, 0, 0], [0, 1]), lamp), _boxed(obs("c", "chair", [3, 0, 0], [1, 0]))]
    state = apply_to_map_state(MapState(), first, match_session(first, MapState(), params), new_object_id=_own_id)
    second = [_boxed(obs("c2", "chair", [3, 0.1, 0], [1, 0]))]
    cs = match_session(second, state, params)
    assert cs.absent == ("lamp",)
    state = apply_to_map_state(state, second, cs, new_object_id=_own_id)
    third = [*second, _boxed(obs("back", "lamp", [4, 0, 0], [0, 1]), lamp)]
    cs = match_session(third, state, params)
    assert {m.observation_id: m.object_id for m in cs.matched}["back"] == "lamp"
    # Had it been present, the same 4 m jump would be Absent + New: the cost is waived for returns only.
    present = apply_to_map_state(MapState(), first, match_session(first, MapState(), params), new_object_id=_own_id)
    jumped = match_session(third, present, params)
    assert jumped.absent == ("lamp",) and "back" in [n.observation_id for n in jumped.new]


def test_match_session_unmoved_object_looking_beyond_gamma_matched_in_place() -> None:
    """A table that did not move but looks V = 0.6 from its map self (γ 0.5: seen from other sides) keeps its
    identity in place; 1 m away, or at V beyond 1.5 γ, it is Absent + New; paper mode never rematches."""
    params = MatchParameters(visual_threshold=0.5, in_place_radius=0.3, in_place_factor=1.5)
    table = np.array([1.2, 0.7, 0.75])
    map_state = build_map_state(
        [_boxed(obs("t", "table", [0, 0, 0], [1.0, 0.0]), table), _boxed(obs("c", "chair", [3, 0, 0], [0, 1.0]))]
    )
    chair = _boxed(obs("c'", "chair", [3, 0.05, 0], [0, 1.0]))
    seen_again = [_boxed(obs("t'", "table", [0.1, 0, 0], [1.0, 0.6]), table), chair]
    cs = match_session(seen_again, map_state, params)
    assert {m.observation_id: m.object_id for m in cs.matched} == {"t'": "t", "c'": "c"}
    (decision,) = [d for d in cs.decisions if d.observation_id == "t'"]
    assert decision.visual_distance == pytest.approx(0.6) and "stands where" in (decision.reason or "")
    assert "its box within 20% of that object's" in (decision.reason or "")
    (update,) = [u for u in cs.clusters if "t'" in u.observation_ids]
    assert update.map_cluster_id == map_state.objects[1].cluster_id  # it joins the table's own cluster
    for moved in (obs("t'", "table", [1.0, 0, 0], [1.0, 0.6]), obs("t'", "table", [0.1, 0, 0], [1.0, 0.8])):
        other = match_session([_boxed(moved, table), chair], map_state, params)
        assert other.absent == ("t",) and [n.observation_id for n in other.new] == ["t'"]
    assert match_session(seen_again, map_state, dataclasses.replace(params, method=PAPER)).absent == ("t",)


def test_match_session_replaced_in_place_by_another_size_not_matched_in_place() -> None:
    """A bed replaced where it stood by a lower bed (0.95 m → 0.7 m high) that looks alike within the in-place
    factor is Absent + New; with the size check off, or boxes of the same size, it is taken for the old one;
    without boxes the in-place rematch does not run."""
    params = MatchParameters(visual_threshold=0.5, in_place_radius=0.3, in_place_factor=1.5)
    high, low = np.array([2.05, 1.45, 0.95]), np.array([2.05, 1.5, 0.7])
    map_state = build_map_state([_boxed(obs("b", "bed", [0, 0, 0], [1.0, 0.0]), high)])
    replaced = obs("b'", "bed", [0.05, 0, 0], [1.0, 0.6])
    cs = match_session([_boxed(replaced, low)], map_state, params)
    assert cs.absent == ("b",) and [n.observation_id for n in cs.new] == ["b'"]
    for same, p in (
        (_boxed(replaced, low), dataclasses.replace(params, in_place_size_tolerance=None)),
        (_boxed(replaced, high), params),
    ):
        assert [(m.observation_id, m.object_id) for m in match_session([same], map_state, p).matched] == [("b'", "b")]
    assert match_session([replaced], map_state, params).absent == ("b",)


MUG, CUP = np.array([0.165, 0.12, 0.12]), np.array([0.12, 0.12, 0.12])


def _mug_like(o: Observation, own: np.ndarray, yaw: float) -> Observation:
    """``o`` with the axis-aligned box of a footprint ``own`` turned by ``yaw``, and ``own`` as its oriented sides."""
    c, s = abs(np.cos(yaw)), abs(np.sin(yaw))
    half = np.array([own[0] * c + own[1] * s, own[0] * s + own[1] * c, own[2]]) / 2.0
    return dataclasses.replace(o, bbox=BoundingBox(o.position - half, o.position + half, oriented_size=own))


def test_size_differences_oriented_sides_see_a_handle_at_any_yaw() -> None:
    """Oriented sides: a handle's 27 % shows whatever the yaw or side order; axis-aligned boxes absorb it."""
    mug = extent_row(np.array([0.141, 0.141, 0.12]), MUG)  # turned by 45°: its axis-aligned box is square
    cup = extent_row(np.array([0.12, 0.12, 0.12]), CUP)
    mug_named_the_other_way = extent_row(np.array([0.12, 0.165, 0.12]), MUG[[1, 0, 2]])
    rows = np.stack([mug, cup, mug_named_the_other_way])
    differences = size_differences(rows, rows)
    assert differences[0, 1] == pytest.approx(0.045 / 0.165)
    assert differences[0, 2] == 0.0
    # Without oriented sides on one side, the axis-aligned rule: W + H of 0.282 and 0.24 are within √2.
    assert size_differences(rows[:1, :3], rows[1:2])[0, 0] == 0.0
    assert size_differences(rows[:1], np.vstack([cup[:3], np.full(3, np.nan)]).reshape(1, 6))[0, 0] == 0.0


def test_match_session_cup_where_mug_stood_is_new_moved_mug_keeps_identity() -> None:
    """A cup (a mug without its handle) appears where one of two mugs stood, and that mug moves to another table.

    With oriented sides the cup cannot be the mug (its footprint is 27 % shorter), so the cup is New and the
    mug keeps its identity 3 m away. The paper's method, and boxes without oriented sides, take the cup for the
    mug that stood there and leave the moved mug New.
    """
    look = [1.0, 0.0]
    first = [
        _mug_like(obs("a", "mug", [1.0, 0.0, 0.8], look), MUG, 0.3),
        _mug_like(obs("b", "mug", [4.0, 0.0, 0.8], look), MUG, 1.2),
    ]
    map_state = build_map_state(first)
    session = [
        _mug_like(obs("cup", "mug", [1.02, 0.0, 0.8], look), CUP, 0.0),
        _mug_like(obs("a2", "mug", [1.0, 3.0, 0.8], look), MUG, 2.0),
        _mug_like(obs("b2", "mug", [4.0, 0.05, 0.8], look), MUG, 1.25),
    ]
    params = MatchParameters(size_tolerance=0.2)
    cs = match_session(session, map_state, params)
    assert sorted((m.observation_id, m.object_id) for m in cs.matched) == [("a2", "a"), ("b2", "b")]
    assert [n.observation_id for n in cs.new] == ["cup"] and cs.absent == ()
    (decision,) = [d for d in cs.decisions if d.kind == DecisionKind.NEW]
    assert decision.size_difference == pytest.approx(0.045 / 0.165) and "size" in decision.reason
    axis_only = [dataclasses.replace(o, bbox=BoundingBox(o.bbox.min, o.bbox.max)) for o in session if o.bbox]
    paper = match_session(session, map_state, MatchParameters(method=PAPER))
    for taken in (paper, match_session(axis_only, map_state, params)):
        assert ("cup", "a") in {(m.observation_id, m.object_id) for m in taken.matched}


def test_match_session_rematch_mug_whose_old_object_another_cluster_holds() -> None:
    """Two identical mugs that session 1 clustered apart (seen from different sides): one stays, the other moves
    3 m. Cluster matching is one-to-one, so the session's mugs meet only the staying mug's cluster and the
    moved one is left over; the rematch gives it its old object, which looks like it within 1.5 γ."""
    params = MatchParameters(visual_threshold=0.5, rematch_factor=1.5)
    first = [obs("a", "mug", [0, 0, 0.8], [1.0, 0.0]), obs("b", "mug", [5, 0, 0.8], [1.0, 0.6])]
    map_state = build_map_state(first, params)
    assert len(map_state.clusters) == 2
    session = [obs("a2", "mug", [3, 0, 0.8], [1.0, 0.5]), obs("b2", "mug", [5.05, 0, 0.8], [1.0, 0.5])]
    cs = match_session(session, map_state, params)
    assert sorted((m.observation_id, m.object_id) for m in cs.matched) == [("a2", "a"), ("b2", "b")]
    (decision,) = [d for d in cs.decisions if d.observation_id == "a2"]
    assert decision.visual_distance == pytest.approx(0.5) and "left over by its cluster" in (decision.reason or "")
    for off in (dataclasses.replace(params, rematch_factor=None), dataclasses.replace(params, method=PAPER)):
        other = match_session(session, map_state, off)
        assert other.absent == ("a",) and [n.observation_id for n in other.new] == ["a2"]


def test_match_session_rematch_absent_object_back_far_when_its_nearest_look_alike() -> None:
    """Under an Absent/New cost of 0.5 m: an absent lamp back 3 m away, looking 1.2 γ from its old self, is itself
    again although its cluster holds another lamp (its nearest look-alike is its old self); a chair variant 3 m
    from an absent chair that has twins stays New, since it looks more like a twin still in place."""
    params = MatchParameters(visual_threshold=0.5, unmatched_cost=0.5, rematch_factor=1.5)
    first = [
        obs("lamp", "lamp", [0, 0, 0], [0.0, 1.0]),
        obs("other_lamp", "lamp", [5, 0, 0], [0.2, 1.0]),
        *(obs(f"c{k}", "chair", [k, 4, 0], [1.0, 0.1]) for k in range(2)),
        obs("c2", "chair", [2, 4, 0], [1.0, 0.0]),
    ]
    built = build_map_state(first, params)
    assert len({o.cluster_id for o in built.objects if o.semantic_label == "lamp"}) == 1
    gone = {"lamp", "c2"}
    objects = tuple(dataclasses.replace(o, state=ObjectState.ABSENT) if o.id in gone else o for o in built.objects)
    map_state = MapState(objects, built.clusters)
    session = [
        obs("lamp3", "lamp", [3, 0, 0], [0.0, 1.6]),
        obs("other3", "lamp", [5, 0.05, 0], [0.2, 1.0]),
        *(obs(f"s{k}", "chair", [k, 4.05, 0], [1.0, 0.1]) for k in range(2)),
        obs("variant", "chair", [2, 7, 0], [1.0, 0.6]),
    ]
    cs = match_session(session, map_state, params)
    assert ("lamp3", "lamp") in {(m.observation_id, m.object_id) for m in cs.matched}
    (decision,) = [d for d in cs.decisions if d.observation_id == "lamp3"]
    assert decision.travel_distance == pytest.approx(3.0) and "left over by its cluster" in (decision.reason or "")
    assert [n.observation_id for n in cs.new] == ["variant"]
    off = match_session(session, map_state, dataclasses.replace(params, rematch_factor=None))
    assert sorted(n.observation_id for n in off.new) == ["lamp3", "variant"]

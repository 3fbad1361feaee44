"""The identity benchmark's scoring on hand-made change sets, its scene loop, and its fixed seed sets."""

from __future__ import annotations

from datetime import UTC, datetime

import numpy as np
import pytest

from lab.identity import (
    HELDOUT_SEEDS,
    TUNING_SEEDS,
    MapSoFar,
    PreparedScene,
    SceneTruth,
    SessionInput,
    paper_method,
    react_sg_method,
    run_scene,
    scene_spec,
    score_session,
    seeds_of,
    session_input,
)
from lab.sim.scenes import REPLICAS
from matcher import ChangeSet, MapObject, MapState, Match, NewObject
from react_sg_client.session import BoundingBox, ObjectNode, SessionData
from react_sg_client.session import CoveredRegion as SessionRegion

STARTED = datetime(2026, 1, 5, 9, 0, tzinfo=UTC)


def _session(index: int, nodes: list[tuple[str, str, tuple[float, float]]], region: list | None = None) -> SessionInput:
    """A session of image-less, chair-sized nodes ``(symbol, label, (x, y))``; ``region`` a floor polygon, if
    partial."""
    objects = tuple(
        ObjectNode(
            symbol,
            label,
            np.array([x, y, 0.4]),
            BoundingBox(np.array([x - 0.25, y - 0.25, 0.0]), np.array([x + 0.25, y + 0.25, 0.9])),
        )
        for symbol, label, (x, y) in nodes
    )
    covered = None if region is None else SessionRegion(np.asarray(region, dtype=np.float64))
    data = SessionData("m", "r", f"s{index + 1}", STARTED, objects=objects, covered_region=covered)
    return session_input(index, data, {})


def _map(objects: list[tuple[str, str, tuple[float, float]]]) -> MapState:
    """A map of present objects ``(id, label, (x, y))``, one cluster per label."""
    return MapState(
        objects=tuple(MapObject(i, f"c-{label}", label, np.array([x, y, 0.4])) for i, label, (x, y) in objects)
    )


def _change_set(
    matched: list[tuple[str, str]], new: list[str] = (), absent: list[str] = (), unobserved: list[str] = ()
) -> ChangeSet:
    return ChangeSet(
        matched=tuple(Match(o, t, 1.0, None) for o, t in matched),
        absent=tuple(absent),
        new=tuple(NewObject(o, "new:0") for o in new),
        unobserved=tuple(unobserved),
        clusters=(),
        visual_threshold=0.38,
    )


def _truth(seen: dict[str, str], present: set[str], types: dict[str, str]) -> SceneTruth:
    """Truth of a two-session scene whose second session saw ``seen`` with ``present`` in the room."""
    return SceneTruth("toy", ({}, seen), (frozenset(), frozenset(present)), types)


CHAIRS = {"chair_1#01": "chair_1", "chair_1#02": "chair_1", "chair_3#01": "chair_3", "lamp_1#01": "lamp_1"}


def test_score_session_identical_swap_not_counted_wrong() -> None:
    """Two identical chairs both in the room, matched crosswise: swaps, left out of pair accuracy, none wrong."""
    map_state = _map([("a", "chair", (1.0, 1.0)), ("b", "chair", (3.0, 1.0))])
    identity = {"a": "chair_1#01", "b": "chair_1#02"}
    session = _session(1, [("O(0)", "chair", (3.0, 1.0)), ("O(1)", "chair", (1.0, 1.0))])
    truth = _truth({"O(0)": "chair_1#01", "O(1)": "chair_1#02"}, {"chair_1#01", "chair_1#02"}, CHAIRS)
    result = score_session(
        _change_set([("O(0)", "b"), ("O(1)", "a")]), map_state, identity, session, truth, last_seen={}
    )
    assert result.identical_swaps == 2 and not result.wrong and result.pairs_counted == 0
    assert result.instance.matched.fp == 0 and result.instance.matched.fn == 0
    right = score_session(
        _change_set([("O(0)", "a"), ("O(1)", "b")]), map_state, identity, session, truth, last_seen={}
    )
    assert (right.pairs_right, right.pairs_counted, right.identical_swaps) == (2, 2, 0)


def test_score_session_cross_type_pair_wrong() -> None:
    """A variant (armrests) matched to the plain chair it looks like is a wrong pair, and the chair goes unmatched."""
    map_state = _map([("a", "chair", (1.0, 1.0))])
    identity = {"a": "chair_1#01"}
    session = _session(1, [("O(0)", "chair", (1.1, 1.0)), ("O(1)", "chair", (2.0, 2.0))])
    truth = _truth({"O(0)": "chair_3#01", "O(1)": "chair_1#01"}, {"chair_3#01", "chair_1#01"}, CHAIRS)
    result = score_session(
        _change_set([("O(0)", "a")], new=["O(1)"]), map_state, identity, session, truth, last_seen={}
    )
    kinds = sorted(w.kind for w in result.wrong)
    assert kinds == ["across types", "true pair left unmatched"]
    assert (result.pairs_right, result.pairs_counted) == (0, 2)
    assert result.reference.matched.fp == 1 and result.instance.new.fp == 1 and result.instance.new.fn == 1


def test_score_session_twin_replaced_by_long_move_wrong() -> None:
    """A twin removed and an identical one added far away, reported as one move: wrong pair, missed Absent + New."""
    map_state = _map([("a", "chair", (1.0, 1.0))])
    identity = {"a": "chair_1#01"}
    session = _session(1, [("O(0)", "chair", (6.0, 4.0))])
    truth = _truth({"O(0)": "chair_1#02"}, {"chair_1#02"}, CHAIRS)
    result = score_session(_change_set([("O(0)", "a")]), map_state, identity, session, truth, last_seen={})
    assert [w.kind for w in result.wrong] == ["new object matched to a removed twin"]
    assert result.instance.absent.fn == 1 and result.instance.new.fn == 1
    assert result.reference.overall.f1 == 1.0  # type-level counting cannot see it: why pair accuracy exists
    fixed = score_session(
        _change_set([], new=["O(0)"], absent=["a"]), map_state, identity, session, truth, last_seen={}
    )
    assert not fixed.wrong and fixed.instance.absent.f1 == 1.0 and fixed.instance.new.f1 == 1.0


def test_score_session_unmapped_object_marked_absent_wrong() -> None:
    """Partial session: an object left in the room outside the region is not absent; a removed one there is unscored."""
    map_state = _map([("a", "chair", (1.0, 1.0)), ("b", "chair", (8.0, 1.0)), ("l", "lamp", (8.0, 3.0))])
    identity = {"a": "chair_1#01", "b": "chair_1#02", "l": "lamp_1#01"}
    west = [(0.0, 0.0), (5.0, 0.0), (5.0, 5.0), (0.0, 5.0)]
    session = _session(1, [("O(0)", "chair", (1.0, 1.1))], region=west)
    truth = _truth({"O(0)": "chair_1#01"}, {"chair_1#01", "chair_1#02"}, CHAIRS)  # the lamp left, unseen
    claims = _change_set([("O(0)", "a")], absent=["b", "l"])
    wrong = score_session(claims, map_state, identity, session, truth, last_seen={})
    assert (wrong.instance.absent.tp, wrong.instance.absent.fp, wrong.instance.absent.fn) == (0, 1, 0)
    assert wrong.reference.absent.fp == 1
    right = score_session(
        _change_set([("O(0)", "a")], unobserved=["b", "l"]), map_state, identity, session, truth, last_seen={}
    )
    assert right.instance.absent.f1 == 1.0 and right.reference.overall.f1 == 1.0


def test_score_session_true_travel_from_last_sighting() -> None:
    """True ΣD sums each true pair's distance from its instance's last sighting; the method's is its own."""
    map_state = _map([("a", "chair", (1.0, 1.0))])
    session = _session(1, [("O(0)", "chair", (4.0, 5.0))])
    truth = _truth({"O(0)": "chair_1#01"}, {"chair_1#01"}, CHAIRS)
    result = score_session(
        _change_set([("O(0)", "a")]),
        map_state,
        {"a": "chair_1#01"},
        session,
        truth,
        last_seen={"chair_1#01": np.array([1.0, 1.0, 0.4])},
    )
    assert result.true_travel == 5.0 and result.travel == 1.0


def test_run_scene_three_sessions_object_returns_with_identity() -> None:
    """The scene loop chains three sessions through the map update: a lamp gone in 2 comes back in 3 as itself."""
    s1 = _session(0, [("O(0)", "chair", (1.0, 1.0)), ("O(1)", "lamp", (5.0, 5.0))])
    s2 = _session(1, [("O(0)", "chair", (1.1, 1.0))])
    s3 = _session(2, [("O(0)", "lamp", (5.5, 4.0)), ("O(1)", "chair", (1.0, 1.2))])
    truth = SceneTruth(
        "toy",
        (
            {"O(0)": "chair_1#01", "O(1)": "lamp_1#01"},
            {"O(0)": "chair_1#01"},
            {"O(0)": "lamp_1#01", "O(1)": "chair_1#01"},
        ),
        (
            frozenset(CHAIRS) - {"chair_1#02", "chair_3#01"},
            frozenset({"chair_1#01"}),
            frozenset(CHAIRS) - {"chair_1#02", "chair_3#01"},
        ),
        CHAIRS,
    )
    seen: list[MapSoFar] = []

    def match(session: SessionInput, so_far: MapSoFar) -> ChangeSet:
        seen.append(so_far)
        return paper_method().match(session, so_far)

    scene = PreparedScene(0, "toy", (s1, s2, s3), truth, views_embedded=0, embed_seconds=0.0)
    results = run_scene(scene, match)
    assert [r.session for r in results] == [2, 3]
    assert results[0].instance.absent.f1 == 1.0 and results[1].pairs_right == 2 and not results[1].wrong
    assert seen[2].sightings["s1:O(1)"] == ((0, "O(1)"),) and len(seen[2].sessions) == 2


def test_run_scene_default_method_twin_replaced_far_is_absent_and_new() -> None:
    """react-sg at the service's defaults (large objects' Absent/New cost) calls a chair removed and a twin added
    3 m away Absent + New, where the paper's method matches them as one long move."""
    s1 = _session(0, [("O(0)", "chair", (1.0, 1.0)), ("O(1)", "chair", (2.0, 1.0))])
    s2 = _session(1, [("O(0)", "chair", (1.1, 1.0)), ("O(1)", "chair", (5.0, 1.0))])
    truth = SceneTruth(
        "toy",
        ({"O(0)": "chair_1#01", "O(1)": "chair_1#02"}, {"O(0)": "chair_1#01", "O(1)": "chair_1#03"}),
        (frozenset({"chair_1#01", "chair_1#02"}), frozenset({"chair_1#01", "chair_1#03"})),
        {"chair_1#01": "chair_1", "chair_1#02": "chair_1", "chair_1#03": "chair_1"},
    )
    scene = PreparedScene(0, "toy", (s1, s2), truth, views_embedded=0, embed_seconds=0.0)
    (paper,) = run_scene(scene, paper_method().match)
    assert [w.kind for w in paper.wrong] == ["new object matched to a removed twin"]
    (default,) = run_scene(scene, react_sg_method().match)
    assert not default.wrong and default.pairs_right == 1
    assert default.instance.new.f1 == 1.0 and default.instance.absent.f1 == 1.0
    # The reference counting takes the right Absent + New for a missed move: the true change set, which the
    # default gave, scores below 1 there, and the paper's long move scores 1.
    assert default.reference_ceiling == default.reference and default.f1_all < 1.0 and paper.f1_all == 1.0


def _mugs(index: int, nodes: list[tuple[str, float, bool]]) -> SessionInput:
    """A session of image-less mugs ``(symbol, x, handle)`` on a table row at y = 1: with a handle, the oriented
    box is 0.165 m long, without (a cup) 0.12 m; every axis-aligned box is a 0.14 m square."""
    objects = tuple(
        ObjectNode(
            symbol,
            "mug",
            np.array([x, 1.0, 0.8]),
            BoundingBox(
                np.array([x - 0.07, 0.93, 0.74]),
                np.array([x + 0.07, 1.07, 0.86]),
                oriented_size=np.array([0.165 if handle else 0.12, 0.12, 0.12]),
            ),
        )
        for symbol, x, handle in nodes
    )
    return session_input(index, SessionData("m", "r", f"s{index + 1}", STARTED, objects=objects), {})


def test_run_scene_default_method_cup_where_mug_stood_is_new() -> None:
    """react-sg at the service's defaults (the size cue on oriented boxes) calls a cup put where a mug stood New
    and keeps the mug that moved 2 m; the paper's method takes the cup for that mug."""
    s1 = _mugs(0, [("O(0)", 1.0, True), ("O(1)", 4.0, True)])
    s2 = _mugs(1, [("O(0)", 1.02, False), ("O(1)", 4.0, True), ("O(2)", 3.0, True)])
    truth = SceneTruth(
        "toy",
        (
            {"O(0)": "mug_red#01", "O(1)": "mug_red#02"},
            {"O(0)": "cup_red#01", "O(1)": "mug_red#02", "O(2)": "mug_red#01"},
        ),
        (frozenset({"mug_red#01", "mug_red#02"}), frozenset({"mug_red#01", "mug_red#02", "cup_red#01"})),
        {"mug_red#01": "mug_red", "mug_red#02": "mug_red", "cup_red#01": "cup_red"},
    )
    scene = PreparedScene(0, "toy", (s1, s2), truth, views_embedded=0, embed_seconds=0.0)
    (paper,) = run_scene(scene, paper_method().match)
    assert "across types" in {w.kind for w in paper.wrong}
    (default,) = run_scene(scene, react_sg_method().match)
    assert not default.wrong and default.pairs_right == 2 and default.instance.new.f1 == 1.0


def test_seed_sets_disjoint_and_fixed() -> None:
    """Tuning and held-out seeds never overlap, and each holds at least the 20 scenes the benchmark needs."""
    assert not set(TUNING_SEEDS) & set(HELDOUT_SEEDS)
    assert len(HELDOUT_SEEDS) >= 20 and len(TUNING_SEEDS) >= 20


def test_seeds_of_replicas_are_the_four_paper_scenes() -> None:
    """``--set replicas`` names the paper's four replicas, whose specs are their two Table I sessions."""
    scenes = seeds_of("replicas", 20)
    assert scenes == list(REPLICAS)
    assert all(len(scene_spec(name).sessions) == 2 for name in scenes)
    with pytest.raises(ValueError, match="one of"):
        scene_spec("kitchen")

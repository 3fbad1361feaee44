"""The paper's metrics: reference-style counting, instance-level scores, the γ sweep table and plot."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from matcher_scenes import obs

from matcher import (
    SWEEP_THRESHOLDS,
    ChangeSet,
    Match,
    MatchParameters,
    NewObject,
    SetScore,
    build_map_state,
    format_sweep_table,
    match_session,
    parse_reference_ground_truth,
    plot_sweep,
    scene_from_reference_ground_truth,
    score_instances,
    score_reference,
    sweep_visual_threshold,
)

# Two chairs (kept, one absent), one table kept, one lamp only in scan 0, one laptop only in scan 1.
TRUTH = parse_reference_ground_truth(
    {"matches": {0: {0: [1, 2], 1: [11]}, 1: {0: [3], 1: [13]}}, "num_nodes": {0: 4, 1: 3}}
)


def _change_set(matched: list[tuple[str, str]], absent: list[str], new: list[str]) -> ChangeSet:
    return ChangeSet(
        matched=tuple(Match(o, m, 1.0, None) for m, o in matched),
        absent=tuple(absent),
        new=tuple(NewObject(n, "k") for n in new),
        unobserved=(),
        clusters=(),
        visual_threshold=1.0,
    )


def test_score_reference_perfect_answer_all_ones() -> None:
    """Matching either chair of the cluster is right; the leftovers are counted by number."""
    for chair in ("1", "2"):
        other = "2" if chair == "1" else "1"
        score = score_reference(_change_set([(chair, "11"), ("3", "13")], [other, "4"], ["12"]), TRUTH)
        assert (score.matched, score.absent, score.new) == (SetScore(2, 0, 0), SetScore(2, 0, 0), SetScore(1, 0, 0))


def test_score_reference_cross_cluster_match_counts_like_reference() -> None:
    """A chair matched to the table is a false match, and leaves a surplus chair and table behind."""
    score = score_reference(_change_set([("1", "13")], ["2", "3", "4"], ["11", "12"]), TRUTH)
    assert score.matched == SetScore(0, 1, 2)
    # Lamp and laptop are right. Chairs left: old {2}, new {11} -> nothing expected, one false absent and one
    # false new. Tables left: old {3}, new {} -> one expected absent, found.
    assert score.absent == SetScore(2, 1, 0)
    assert score.new == SetScore(1, 1, 0)


def test_score_reference_matching_truly_new_node_is_missed_new() -> None:
    """Matching the laptop (a new kind) to the lamp costs a match, an absent and a new."""
    score = score_reference(_change_set([("1", "11"), ("3", "13"), ("4", "12")], ["2"], []), TRUTH)
    assert score.matched == SetScore(2, 1, 0)
    assert score.absent.fn == 1 and score.new.fn == 1


def test_set_score_nothing_to_find_is_perfect() -> None:
    """No items and no predictions: F1 = 1 (the reference would say 0)."""
    assert SetScore(0, 0, 0).f1 == 1.0 and SetScore(0, 1, 0).f1 == 0.0


def test_score_instances_wrong_identical_chair_is_wrong() -> None:
    """At instance level, swapping two identical chairs is two wrong matches."""
    chair = [1.0, 0.0]
    map_state = build_map_state([obs("A", "chair", [0, 0, 0], chair), obs("B", "chair", [5, 0, 0], chair)])
    session = [obs("x", "chair", [2.6, 0, 0], chair), obs("y", "chair", [4.9, 0, 0], chair)]
    cs = match_session(session, map_state)
    right = score_instances(cs, map_state, observation_truth={"x": "a", "y": "b"}, object_truth={"A": "a", "B": "b"})
    wrong = score_instances(cs, map_state, observation_truth={"x": "b", "y": "a"}, object_truth={"A": "a", "B": "b"})
    assert right.matched == SetScore(2, 0, 0)
    assert wrong.matched == SetScore(0, 2, 2)


def test_score_instances_absent_and_new_sets() -> None:
    """Truly gone objects and truly new observations are scored as sets."""
    map_state = build_map_state([obs("A", "chair", [0, 0, 0], [1, 0]), obs("B", "lamp", [5, 0, 0], [0, 1])])
    cs = match_session([obs("x", "chair", [0, 0, 0], [1, 0]), obs("z", "bed", [1, 1, 0], [3, 3])], map_state)
    score = score_instances(cs, map_state, observation_truth={"x": "a", "z": "z"}, object_truth={"A": "a", "B": "b"})
    assert (score.matched, score.absent, score.new) == (SetScore(1, 0, 0), SetScore(1, 0, 0), SetScore(1, 0, 0))


def test_sweep_visual_threshold_table_and_png(tmp_path: Path) -> None:
    """The sweep runs both methods over the paper's γ grid and writes a table and a PNG."""
    scene = scene_from_reference_ground_truth(TRUTH, rng=np.random.default_rng(3))
    points = sweep_visual_threshold(
        scene.reference_observations,
        scene.session_observations,
        TRUTH,
        instance_truth=(scene.reference_truth, scene.session_truth),
        params=MatchParameters(max_travel_distance=100.0),
    )
    assert len(SWEEP_THRESHOLDS) == 26 and SWEEP_THRESHOLDS[-1] == 5.0
    assert len(points) == 2 * 26 and {p.method for p in points} == {"react", "greedy"}
    table = format_sweep_table(points)
    assert table.count("\n") == 2 + 52 and "| react | 1.4 |" in table and "inst. F1 M" in table
    best = max(points, key=lambda p: p.reference.overall.f1)
    assert best.reference.overall.f1 == 1.0
    plot_sweep(points, tmp_path / "sweep.png", title="tiny")
    assert (tmp_path / "sweep.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_sweep_visual_threshold_unknown_method_raises() -> None:
    """Only 'react' and 'greedy' exist."""
    from matcher import InvalidInputError

    with pytest.raises(InvalidInputError, match="method must be"):
        sweep_visual_threshold([], [], TRUTH, thresholds=[1.0], methods=["magic"])  # type: ignore[list-item]

"""Re-identification scores (paper Table III protocol) on hand-made embeddings, degenerate sizes included."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pytest

from matcher.embedding import View, best_threshold, evaluate_reid, reid_scores


def _points() -> tuple[np.ndarray, list[str]]:
    # Two tight pairs 10 apart plus one loner of "a" at distance 3 from the first "a".
    emb = np.array([[0.0, 0.0], [1.0, 0.0], [10.0, 0.0], [11.0, 0.0], [0.0, 3.0]])
    return emb, ["a", "a", "b", "b", "a"]


def test_reid_scores_hand_example_counts_pairs() -> None:
    """At gamma=1.5 the two close pairs are found, the loner's two same-kind pairs are missed."""
    emb, labels = _points()
    s = reid_scores(emb, labels, 1.5)
    assert (s.true_positives, s.false_positives, s.false_negatives) == (2, 0, 2)
    assert (s.precision, s.recall) == (1.0, 0.5)
    assert s.f1 == pytest.approx(2 / 3)
    assert (s.n_nodes, s.n_pairs) == (5, 10)


def test_best_threshold_hand_example_finds_gap() -> None:
    """The F1-best gamma lies between the largest same-kind distance (sqrt 10) and the next (9)."""
    emb, labels = _points()
    s = best_threshold(emb, labels)
    assert s.f1 == 1.0
    assert np.sqrt(10) < s.threshold < 9.0


@pytest.mark.parametrize("n", [0, 1])
def test_reid_scores_fewer_than_two_nodes_has_no_pairs(n: int) -> None:
    """With 0 or 1 nodes there is no pair: nothing claimed, nothing missed, precision and recall 1."""
    s = reid_scores(np.zeros((n, 4)), ["a"] * n, 0.5)
    assert (s.n_pairs, s.precision, s.recall) == (0, 1.0, 1.0)
    assert best_threshold(np.zeros((n, 4)), ["a"] * n).n_pairs == 0


def test_reid_scores_label_count_mismatch_raises() -> None:
    """Embeddings and labels of different lengths are refused with both sizes named."""
    with pytest.raises(ValueError, match=r"shape \(2, d\)"):
        reid_scores(np.zeros((3, 4)), ["a", "b"], 0.5)


def test_reid_scores_groups_count_only_pairs_within_a_group() -> None:
    """With groups, the cross-group false positive and the cross-group pairs drop out of the counts."""
    emb = np.array([[0.0, 0.0], [0.2, 0.0], [0.1, 0.0], [5.0, 0.0]])
    labels, groups = ["a", "a", "b", "c"], ["chair", "chair", "couch", "chair"]
    everything = reid_scores(emb, labels, 0.5)
    within = reid_scores(emb, labels, 0.5, groups=groups)
    assert (everything.true_positives, everything.false_positives, everything.n_pairs) == (1, 2, 6)
    assert (within.true_positives, within.false_positives, within.false_negatives, within.n_pairs) == (1, 0, 0, 3)
    with pytest.raises(ValueError, match="groups"):
        reid_scores(emb, labels, 0.5, groups=["chair"])


class _Lookup:
    """A stand-in embedder: each view's rgb[0, 0, 0] picks a fixed vector."""

    def embed_nodes(self, nodes: Sequence[Sequence[View]]) -> np.ndarray:
        table = {0: [0.0, 0.0], 1: [0.1, 0.0], 2: [5.0, 5.0]}
        return np.array([np.median([table[int(v[0][0, 0, 0])] for v in node], axis=0) for node in nodes])


def test_evaluate_reid_groups_nodes_by_identity() -> None:
    """evaluate_reid labels nodes by identity, scores them and reports a positive embedding rate."""

    def view(code: int) -> View:
        return np.full((2, 2, 3), code, dtype=np.uint8), np.ones((2, 2), dtype=bool)

    report = evaluate_reid(_Lookup(), {"chair": [[view(0)], [view(1), view(1)]], "table": [[view(2)]]}, 1.0)
    assert report.scores.f1 == 1.0 and report.scores.n_nodes == 3
    assert report.n_views == 4 and report.embeddings_per_second > 0

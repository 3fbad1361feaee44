"""Label proposals' pair search: the blocked, vectorised scan agrees with a brute-force oracle."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from graph_store import labels


@pytest.mark.parametrize("block", [1, 3, 1024])
def test_close_pairs_blocked_scan_matches_brute_force_oracle(block: int, monkeypatch: pytest.MonkeyPatch) -> None:
    """Every block size finds the pairs under the distance, across groups, not separated, closest first."""
    monkeypatch.setattr(labels, "BLOCK", block)
    rng = np.random.default_rng(7)
    vectors = rng.normal(size=(9, 4))
    groups = np.array([0, 0, 1, 2, 3, 4, 5, 6, 7])
    separated = np.array([labels._pair_key(1, 2, 8)], dtype=np.int64)
    found = labels._close_pairs(vectors, groups, separated, 8, max_distance=2.5, limit=1000)

    expected = sorted(
        (float(np.linalg.norm(vectors[i] - vectors[j])), i, j)
        for i, j in itertools.combinations(range(9), 2)
        if np.linalg.norm(vectors[i] - vectors[j]) <= 2.5
        and groups[i] != groups[j]
        and {groups[i], groups[j]} != {1, 2}
    )
    assert expected  # the fixture has close pairs at all
    ordered = sorted((d, i, j) for i, j, d in found)
    assert [(i, j) for _, i, j in ordered] == [(i, j) for _, i, j in expected]
    assert [d for d, _, _ in ordered] == pytest.approx([d for d, _, _ in expected])
    assert (0, 1) not in {(i, j) for i, j, _ in found}  # same group: already confirmed


def test_close_pairs_no_vectors_or_one_vector_finds_nothing() -> None:
    """Degenerate inputs (0 or 1 object of a class) give no pairs."""
    empty = np.zeros((0, 3))
    assert labels._close_pairs(empty, np.zeros(0, np.int64), np.zeros(0, np.int64), 0, 1.0, 10) == []
    one = np.ones((1, 3))
    assert labels._close_pairs(one, np.zeros(1, np.int64), np.zeros(0, np.int64), 1, 1.0, 10) == []

"""Gated linear sum assignment: optimal against brute force, one-to-one, gates respected, degenerate shapes."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from matcher_scenes import brute_force_assignment

from matcher import InvalidInputError, assign_pairs


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(0, 5),
    m=st.integers(0, 5),
    forbid=st.floats(0.0, 0.8),
)
def test_assign_pairs_random_gated_costs_match_brute_force(seed: int, n: int, m: int, forbid: float) -> None:
    """Most allowed pairs, then least total cost, exactly as exhaustive search finds."""
    rng = np.random.default_rng(seed)
    cost = rng.uniform(0, 10, size=(n, m))
    allowed = rng.random((n, m)) >= forbid
    rows, cols = assign_pairs(cost, allowed)
    size, total = brute_force_assignment(cost, allowed)
    assert len(rows) == size
    assert float(cost[rows, cols].sum()) == pytest.approx(total)
    assert len(set(rows.tolist())) == len(rows) and len(set(cols.tolist())) == len(cols)
    assert allowed[rows, cols].all()


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 5), m=st.integers(1, 5))
def test_assign_pairs_infinite_entries_never_chosen(seed: int, n: int, m: int) -> None:
    """An inf cost (an unreachable place) is a forbidden pair."""
    rng = np.random.default_rng(seed)
    cost = rng.uniform(0, 10, size=(n, m))
    cost[rng.random((n, m)) < 0.4] = np.inf
    rows, cols = assign_pairs(cost)
    assert np.isfinite(cost[rows, cols]).all()
    assert len(rows) == brute_force_assignment(cost, np.isfinite(cost))[0]


@pytest.mark.parametrize("shape", [(0, 0), (2, 0), (0, 3)])
def test_assign_pairs_empty_shapes_return_no_pairs(shape: tuple[int, int]) -> None:
    """Degenerate shapes give empty answers instead of errors."""
    rows, cols = assign_pairs(np.zeros(shape))
    assert rows.shape == (0,) and cols.shape == (0,)


def test_assign_pairs_rectangular_takes_cheapest_columns() -> None:
    """Two rows, three columns: the two cheapest compatible columns are used."""
    rows, cols = assign_pairs(np.array([[1.0, 0.0, 5.0], [0.0, 9.0, 5.0]]))
    assert dict(zip(rows.tolist(), cols.tolist(), strict=True)) == {0: 1, 1: 0}


def test_assign_pairs_nothing_allowed_returns_no_pairs() -> None:
    """A fully forbidden matrix assigns nothing."""
    rows, _ = assign_pairs(np.ones((2, 2)), np.zeros((2, 2), dtype=bool))
    assert rows.size == 0


def test_assign_pairs_wrong_mask_shape_raises() -> None:
    """A mask of another shape is refused with both shapes in the message."""
    with pytest.raises(InvalidInputError, match=r"allowed must have shape \(2, 2\)"):
        assign_pairs(np.ones((2, 2)), np.ones((2, 3), dtype=bool))


def test_assign_pairs_negative_cost_raises() -> None:
    """Costs are distances; a negative one is a caller bug."""
    with pytest.raises(InvalidInputError, match="cost must be >= 0"):
        assign_pairs(np.array([[-1.0]]))

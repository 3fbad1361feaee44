"""Assignment from candidate pairs: the dense solver's optimum from a fraction of its matrix.

``assign_sparse`` and ``nearby_assignment`` are what the matcher runs for large classes (a lecture hall of one
chair type); these tests hold them to ``assign_pairs`` on the dense matrix, and to exhaustive search.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from matcher_scenes import brute_force_assignment, obs
from scipy.spatial.distance import cdist

import matcher.assignment
import matcher.matching
from matcher import (
    InvalidInputError,
    MatchMethod,
    MatchParameters,
    assign_pairs,
    assign_sparse,
    build_map_state,
    match_session,
)
from matcher.assignment import nearby_assignment

# The fixtures only set a module constant for the whole test; nothing needs resetting between examples.
_FIXTURE_OK = [HealthCheck.function_scoped_fixture]


def _dense_with_limit(cost: np.ndarray, allowed: np.ndarray, limit: float) -> tuple[np.ndarray, np.ndarray]:
    """The matcher's dense unmatched-cost assignment: ``min(cost, limit)``, pairs at the limit dropped."""
    ok = allowed & (cost < limit)
    rows, cols = assign_pairs(np.where(ok, cost, limit))
    keep = ok[rows, cols]
    return rows[keep], cols[keep]


def _check_one_to_one(rows: np.ndarray, cols: np.ndarray) -> None:
    assert len(set(rows.tolist())) == rows.size and len(set(cols.tolist())) == cols.size
    assert np.all(np.diff(rows) > 0)


@pytest.fixture(params=["dense components", "sparse components"])
def component_solver(request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch) -> str:
    """Run each test once with components solved densely and once with LAPJVsp (every component large)."""
    if request.param == "sparse components":
        monkeypatch.setattr(matcher.assignment, "_DENSE_COMPONENT", 0)
    return str(request.param)


@settings(max_examples=80, deadline=None, suppress_health_check=_FIXTURE_OK)
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(0, 9),
    m=st.integers(0, 9),
    density=st.floats(0.05, 1.0),
    with_limit=st.booleans(),
)
def test_assign_sparse_random_candidates_match_dense_solver(
    component_solver: str, seed: int, n: int, m: int, density: float, with_limit: bool
) -> None:
    """Same number of pairs and same total cost as the dense solver given the same forbidden pairs."""
    rng = np.random.default_rng(seed)
    cost = rng.uniform(0, 10, size=(n, m))
    allowed = rng.random((n, m)) < density
    rows, cols = np.nonzero(allowed)
    limit = 6.0 if with_limit else None
    got_r, got_c = assign_sparse((n, m), rows, cols, cost[rows, cols], limit=limit)
    want_r, want_c = assign_pairs(cost, allowed) if limit is None else _dense_with_limit(cost, allowed, limit)
    _check_one_to_one(got_r, got_c)
    assert allowed[got_r, got_c].all()
    assert got_r.size == want_r.size
    assert float(cost[got_r, got_c].sum()) == pytest.approx(float(cost[want_r, want_c].sum()), abs=1e-9)


@settings(max_examples=40, deadline=None, suppress_health_check=_FIXTURE_OK)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 5), m=st.integers(1, 5), density=st.floats(0.1, 0.9))
def test_assign_sparse_small_problems_match_brute_force(
    component_solver: str, seed: int, n: int, m: int, density: float
) -> None:
    """Most pairs, then least total cost, as exhaustive search finds."""
    rng = np.random.default_rng(seed)
    cost = rng.uniform(0, 10, size=(n, m))
    allowed = rng.random((n, m)) < density
    rows, cols = np.nonzero(allowed)
    got_r, got_c = assign_sparse((n, m), rows, cols, cost[rows, cols])
    size, total = brute_force_assignment(cost, allowed)
    assert got_r.size == size
    assert float(cost[got_r, got_c].sum()) == pytest.approx(total)


def test_assign_sparse_repeated_pair_takes_cheaper_cost() -> None:
    """A pair listed twice counts at its cheaper cost, so the other row takes the other column."""
    rows, cols = assign_sparse((2, 2), [0, 0, 0, 1], [0, 0, 1, 0], [5.0, 1.0, 2.5, 2.0])
    assert dict(zip(rows.tolist(), cols.tolist(), strict=True)) == {0: 1, 1: 0}


def test_assign_sparse_no_candidates_returns_no_pairs() -> None:
    """No candidate pairs: nothing to assign, whatever the shape."""
    rows, cols = assign_sparse((3, 4), [], [], [])
    assert rows.shape == (0,) and cols.shape == (0,)


def test_assign_sparse_pair_outside_shape_raises() -> None:
    """A candidate that indexes beyond the problem is refused, naming the shape."""
    with pytest.raises(InvalidInputError, match=r"candidate pairs must index a \(2, 2\) problem"):
        assign_sparse((2, 2), [0, 2], [0, 0], [1.0, 1.0])


def test_assign_sparse_negative_cost_raises() -> None:
    """Candidate costs are distances; a negative one is a caller bug."""
    with pytest.raises(InvalidInputError, match="cost of candidate pairs must be finite and >= 0"):
        assign_sparse((1, 1), [0], [0], [-1.0])


def _scene(seed: int, n: int, m: int, spread: float) -> tuple[np.ndarray, np.ndarray]:
    """Targets on a plane and origins near some of them (moved by ``spread``), plus a few anywhere."""
    rng = np.random.default_rng(seed)
    side = np.sqrt(max(n, m)) * 2.0
    targets = rng.uniform(0, side, size=(m, 2))
    near = rng.integers(0, m, size=n)
    origins = targets[near] + rng.normal(size=(n, 2)) * spread
    stray = rng.random(n) < 0.1
    origins[stray] = rng.uniform(0, side, size=(int(stray.sum()), 2))
    return origins, targets


@settings(max_examples=40, deadline=None, suppress_health_check=_FIXTURE_OK)
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(1, 60),
    m=st.integers(1, 60),
    gate=st.floats(0.2, 4.0),
    with_limit=st.booleans(),
)
def test_nearby_assignment_within_gate_matches_dense_solver(
    component_solver: str, seed: int, n: int, m: int, gate: float, with_limit: bool
) -> None:
    """With a travel gate every allowed pair is a candidate: the dense gated optimum, cardinality and total."""
    origins, targets = _scene(seed, n, m, spread=0.5)
    distances = cdist(origins, targets)
    limit = 1.5 if with_limit else None
    rows, cols, travelled = nearby_assignment(origins, targets, gate, limit=limit)
    allowed = distances <= gate
    want_r, want_c = assign_pairs(distances, allowed) if limit is None else _dense_with_limit(distances, allowed, limit)
    _check_one_to_one(rows, cols)
    assert (travelled <= gate).all()
    assert np.allclose(travelled, distances[rows, cols])
    assert rows.size == want_r.size
    assert float(travelled.sum()) == pytest.approx(float(distances[want_r, want_c].sum()), abs=1e-9)


@settings(max_examples=60, deadline=None, suppress_health_check=_FIXTURE_OK)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 60), m=st.integers(1, 60), spread=st.floats(0.01, 1.0))
def test_nearby_assignment_optimum_inside_first_ring_matches_dense_solver(
    monkeypatch: pytest.MonkeyPatch, seed: int, n: int, m: int, spread: float
) -> None:
    """Without a gate: wherever the dense optimum's pairs all lie in the first ring, the same optimum."""
    # The rings, not the dense rest, must do the work even for these small problems.
    monkeypatch.setattr(matcher.assignment, "_DENSE_REST", 0)
    origins, targets = _scene(seed, n, m, spread)
    distances = cdist(origins, targets)
    want_r, want_c = assign_pairs(distances)
    # The first ring: each origin's nearest targets (at most _RING_NEIGHBOURS) within twice the nearest.
    order = np.sort(distances, axis=1)
    reach = matcher.assignment._FIRST_REACH * order[:, :1]
    rank = np.argsort(np.argsort(distances, axis=1, kind="stable"), axis=1, kind="stable")
    first_ring = (distances <= reach * (1 + 1e-9)) & (rank < matcher.assignment._RING_NEIGHBOURS)
    assume(bool(first_ring[want_r, want_c].all()))
    rows, cols, travelled = nearby_assignment(origins, targets, None)
    _check_one_to_one(rows, cols)
    assert rows.size == want_r.size == min(n, m)
    assert float(travelled.sum()) == pytest.approx(float(distances[want_r, want_c].sum()), abs=1e-9)


@settings(max_examples=30, deadline=None, suppress_health_check=_FIXTURE_OK)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 80), m=st.integers(1, 80))
def test_nearby_assignment_no_gate_pairs_everything_possible(
    monkeypatch: pytest.MonkeyPatch, seed: int, n: int, m: int
) -> None:
    """Without a gate, as the dense solver, every origin or every target ends up paired."""
    monkeypatch.setattr(matcher.assignment, "_DENSE_REST", 0)
    origins, targets = _scene(seed, n, m, spread=2.0)
    rows, cols, _ = nearby_assignment(origins, targets, None)
    _check_one_to_one(rows, cols)
    assert rows.size == min(n, m)


def test_nearby_assignment_keep_turns_down_pairs() -> None:
    """Pairs that ``keep`` refuses are never taken, even the nearest ones."""
    origins = np.array([[0.0, 0.0], [10.0, 0.0]])
    targets = np.array([[0.1, 0.0], [10.1, 0.0], [0.2, 0.0]])
    rows, cols, _ = nearby_assignment(origins, targets, 1.0, keep=lambda r, c: c != 0)
    assert dict(zip(rows.tolist(), cols.tolist(), strict=True)) == {0: 2, 1: 1}


@settings(max_examples=30, deadline=None, suppress_health_check=_FIXTURE_OK)
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(1, 40),
    m=st.integers(1, 40),
    gate=st.floats(0.5, 6.0),
    method=st.sampled_from([MatchMethod.PAPER, MatchMethod.REACT_SG]),
    unmatched=st.one_of(st.none(), st.floats(0.5, 3.0)),
)
def test_match_session_candidate_pairs_same_change_set_totals_as_dense(
    monkeypatch: pytest.MonkeyPatch,
    seed: int,
    n: int,
    m: int,
    gate: float,
    method: MatchMethod,
    unmatched: float | None,
) -> None:
    """A gated session through the candidate-pair path: as many matches and the same ΣD as the dense path."""
    rng = np.random.default_rng(seed)
    look = [1.0, 0.0]
    old = [obs(f"m{k}", "chair", [*rng.uniform(0, 12, 2), 0], look) for k in range(m)]
    new = [obs(f"o{k}", "chair", [*rng.uniform(0, 12, 2), 0], look) for k in range(n)]
    params = MatchParameters(visual_threshold=0.5, max_travel_distance=gate, method=method, unmatched_cost=unmatched)
    state = build_map_state(old, params)
    dense = match_session(new, state, params)
    monkeypatch.setattr(matcher.matching, "_SPARSE_ABOVE", 0)
    sparse = match_session(new, state, params)
    assert len(sparse.matched) == len(dense.matched)
    assert len(sparse.absent) == len(dense.absent) and len(sparse.new) == len(dense.new)
    assert sparse.total_travel_distance == pytest.approx(dense.total_travel_distance, abs=1e-9)
    assert all(match.travel_distance <= gate for match in sparse.matched)

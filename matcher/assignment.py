"""One-to-one assignment with forbidden pairs: as many pairs as possible, then the least total cost.

``scipy.optimize.linear_sum_assignment`` solves the rectangular problem but needs every row or column to be
assignable. Gates (γ, the maximum travel distance, an unreachable place) forbid pairs, so forbidden entries
get a cost larger than any full set of allowed ones: the solver then never trades an allowed pair for a
forbidden one, which makes the result a maximum-cardinality assignment of minimum total cost over the
allowed pairs. Forbidden pairs are dropped from the answer.

``assign_sparse`` solves the same problem given only its candidate pairs (those within a travel gate, say),
in time and memory that grow with their number instead of with n x m.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import linear_sum_assignment
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components, min_weight_full_bipartite_matching
from scipy.spatial import cKDTree

from matcher.errors import InvalidInputError
from matcher.types import FloatArray
from matcher.validation import IntArray


def assign_pairs(cost: ArrayLike, allowed: ArrayLike | None = None) -> tuple[IntArray, IntArray]:
    """Assign rows to columns one-to-one; returns ``(rows, cols)``, each of shape (k,), rows ascending.

    ``cost`` has shape (n, m) with entries >= 0; inf or NaN entries, and entries where ``allowed`` (n, m) is
    False, are forbidden. k is the largest number of allowed pairs that can be taken together; among those
    assignments the one of least total cost is returned.
    """
    c = np.asarray(cost, dtype=np.float64)
    if c.ndim != 2:
        raise InvalidInputError(f"cost must have shape (n, m), got {c.shape}")
    ok: NDArray[np.bool_] = np.isfinite(c)
    if allowed is not None:
        mask = np.asarray(allowed, dtype=bool)
        if mask.shape != c.shape:
            raise InvalidInputError(f"allowed must have shape {c.shape}, got {mask.shape}")
        ok &= mask
    empty = np.zeros(0, dtype=np.intp)
    if c.size == 0:
        return empty, empty
    if ok.all():
        # The common case (no gate bites): a plain rectangular assignment, no bookkeeping.
        if c.min() < 0:
            raise InvalidInputError("cost must be >= 0 where allowed")
        full_rows, full_cols = linear_sum_assignment(c)
        return full_rows.astype(np.intp), full_cols.astype(np.intp)
    if not ok.any():
        return empty, empty
    if np.any(c[ok] < 0):
        raise InvalidInputError("cost must be >= 0 where allowed")
    # Rows and columns without any allowed pair cannot take part; dropping them keeps the solve small.
    live_rows = np.flatnonzero(ok.any(axis=1))
    live_cols = np.flatnonzero(ok.any(axis=0))
    sub = c[np.ix_(live_rows, live_cols)]
    sub_ok = ok[np.ix_(live_rows, live_cols)]
    if not sub_ok.all():
        # Any assignment has at most min(n, m) pairs, each allowed one costing at most max_cost, so this
        # penalty outweighs every possible saving from giving up an allowed pair.
        penalty = float(min(sub.shape)) * float(sub[sub_ok].max()) + 1.0
        sub = np.where(sub_ok, sub, penalty)
    r, k = linear_sum_assignment(sub)
    keep = sub_ok[r, k]
    rows: IntArray = live_rows[r[keep]]
    cols: IntArray = live_cols[k[keep]]
    return rows, cols


def assign_sparse(
    shape: tuple[int, int],
    rows: ArrayLike,
    cols: ArrayLike,
    cost: ArrayLike,
    *,
    limit: float | None = None,
) -> tuple[IntArray, IntArray]:
    """``assign_pairs`` over candidate pairs only: the problem of shape ``shape`` = (n, m) where every pair
    not listed is forbidden; returns ``(rows, cols)`` as ``assign_pairs`` does.

    ``rows``, ``cols`` and ``cost`` have shape (e,): candidate pair k joins row ``rows[k]`` to column
    ``cols[k]`` at ``cost[k]`` (finite, >= 0; of a pair listed twice the cheaper counts). Without ``limit``
    the answer has the most pairs, then the least total cost, as ``assign_pairs(cost, allowed)`` on the dense
    matrix. With ``limit`` the answer is that of the rectangular assignment of ``min(cost, limit)`` with pairs
    at ``limit`` dropped (each pair not formed costs ``limit``): a pair is kept only where it costs less.

    Work and memory grow with the number of candidate pairs, not with n x m: the candidate graph is split
    into its connected components (no pair joins two of them, so their assignments are independent and the
    optimum is the union of theirs), small components are solved densely, large ones with scipy's sparse
    ``min_weight_full_bipartite_matching`` (LAPJVsp). Equal-cost optima may be chosen differently from the
    dense solver; their cardinality and total cost are the same.
    """
    n, m = int(shape[0]), int(shape[1])
    r = np.asarray(rows, dtype=np.intp).ravel()
    c = np.asarray(cols, dtype=np.intp).ravel()
    w = np.asarray(cost, dtype=np.float64).ravel()
    if not (r.shape == c.shape == w.shape):
        raise InvalidInputError(f"rows, cols and cost must have one shape, got {r.shape}, {c.shape}, {w.shape}")
    if r.size and (r.min() < 0 or r.max() >= n or c.min() < 0 or c.max() >= m):
        raise InvalidInputError(f"candidate pairs must index a ({n}, {m}) problem")
    if not np.all(np.isfinite(w)) or np.any(w < 0):
        raise InvalidInputError("cost of candidate pairs must be finite and >= 0")
    if limit is not None:
        if not np.isfinite(limit) or limit <= 0:
            raise InvalidInputError(f"limit must be a finite number > 0 or None, got {limit!r}")
        below = w < limit
        r, c, w = r[below], c[below], w[below]
    empty = np.zeros(0, dtype=np.intp)
    if r.size == 0:
        return empty, empty
    # Pairs once each, the cheapest of repeats, in (row, col) order so every later step is deterministic.
    order = np.lexsort((w, c, r))
    r, c, w = r[order], c[order], w[order]
    first = np.ones(r.size, dtype=bool)
    first[1:] = (r[1:] != r[:-1]) | (c[1:] != c[:-1])
    r, c, w = r[first], c[first], w[first]

    graph = csr_matrix((np.ones(r.size), (r, n + c)), shape=(n + m, n + m))
    _, component = connected_components(graph, directed=False)
    label = component[r]
    count = component.max() + 1
    row_count = np.bincount(component[np.unique(r)], minlength=count)
    col_count = np.bincount(component[n + np.unique(c)], minlength=count)
    # A component with one row or one column (most of them in a sparse scene) holds one pair at most: its
    # cheapest, whatever the mode (a candidate under the limit beats none). Taken for all of them at once.
    star = (row_count[label] == 1) | (col_count[label] == 1)
    picked = np.flatnonzero(star)
    picked = picked[np.lexsort((w[picked], label[picked]))]
    head = np.ones(picked.size, dtype=bool)
    head[1:] = label[picked][1:] != label[picked][:-1]
    out_rows: list[IntArray] = [r[picked[head]]]
    out_cols: list[IntArray] = [c[picked[head]]]
    rest = np.flatnonzero(~star)
    if rest.size:
        # Local indices of every row and column inside its component, for all components at once.
        rest_rows, row_local, row_bounds = _local_indices(r[rest], component[r[rest]])
        rest_cols, col_local, col_bounds = _local_indices(c[rest], component[n + c[rest]])
        by_label = rest[np.argsort(label[rest], kind="stable")]
        edge_bounds = np.flatnonzero(np.diff(label[by_label])) + 1
        row_groups = np.split(rest_rows, row_bounds)
        col_groups = np.split(rest_cols, col_bounds)
        edge_groups = np.split(by_label, edge_bounds)
        sizes = np.array([[g.size for g in row_groups], [g.size for g in col_groups]])
        tiny = np.flatnonzero(sizes.max(axis=0) <= _TINY)
        if tiny.size:
            kr, kc = _assign_tiny(
                [edge_groups[t] for t in tiny],
                r,
                c,
                w,
                row_local,
                col_local,
                [row_groups[t] for t in tiny],
                [col_groups[t] for t in tiny],
                limit,
            )
            out_rows.append(kr)
            out_cols.append(kc)
        large = np.flatnonzero(sizes.max(axis=0) > _TINY).tolist()
        for pick, sub_rows, sub_cols in zip(
            [edge_groups[t] for t in large],
            [row_groups[t] for t in large],
            [col_groups[t] for t in large],
            strict=True,
        ):
            kr, kc = _assign_component(
                sub_rows.size, sub_cols.size, row_local[r[pick]], col_local[c[pick]], w[pick], limit
            )
            out_rows.append(sub_rows[kr])
            out_cols.append(sub_cols[kc])
    all_rows = np.concatenate(out_rows)
    all_cols = np.concatenate(out_cols)
    ascending = np.argsort(all_rows, kind="stable")
    result_rows: IntArray = all_rows[ascending]
    result_cols: IntArray = all_cols[ascending]
    return result_rows, result_cols


def _local_indices(items: IntArray, labels: IntArray) -> tuple[IntArray, IntArray, IntArray]:
    """The distinct ``items`` grouped by their component ``labels`` (both (e,)): returns the items sorted by
    (label, item), a lookup from item to its index inside its group, and the group boundaries (for np.split)."""
    order = np.lexsort((items, labels))
    items, labels = items[order], labels[order]
    first = np.ones(items.size, dtype=bool)
    first[1:] = (items[1:] != items[:-1]) | (labels[1:] != labels[:-1])
    items, labels = items[first], labels[first]
    bounds = np.flatnonzero(np.diff(labels)) + 1
    starts = np.concatenate([[0], bounds])
    group_start = np.repeat(starts, np.diff(np.concatenate([starts, [items.size]])))
    local = np.zeros(int(items.max()) + 1, dtype=np.intp)
    local[items] = np.arange(items.size) - group_start
    return items, local, bounds


#: Components of at most this many rows and columns are solved all at once, by trying every permutation.
_TINY = 5
_PERMUTATIONS = np.array(list(itertools.permutations(range(_TINY))), dtype=np.intp)
#: The cost of a padding entry no permutation may use (far above any sum of real ones).
_CLOSED = 1e300


def _assign_tiny(
    edge_groups: list[IntArray],
    r: IntArray,
    c: IntArray,
    w: NDArray[np.float64],
    row_local: IntArray,
    col_local: IntArray,
    row_groups: list[IntArray],
    col_groups: list[IntArray],
    limit: float | None,
) -> tuple[IntArray, IntArray]:
    """Many components of at most ``_TINY`` rows and columns, solved together; returns global (rows, cols).

    Each is padded to ``_TINY`` x ``_TINY`` so that its permutations are exactly the rectangular problem's
    assignments, and a missing pair of a real row and column costs what the dense solver charges it
    (``limit``, or more than any set of real pairs): the cheapest permutation is the dense optimum.
    """
    count = len(edge_groups)
    lengths = np.array([g.size for g in edge_groups])
    component = np.repeat(np.arange(count), lengths)
    edges = np.concatenate(edge_groups)
    n_rows = np.array([g.size for g in row_groups])
    n_cols = np.array([g.size for g in col_groups])
    missing = limit if limit is not None else _TINY * float(w.max()) + 1.0
    # Inside the k x k corner (k = the larger side) dummies of the shorter side cost 0, as a rectangular
    # assignment leaves those rows or columns over; outside it only the padding's own diagonal block is open,
    # so a real row is never sent to padding it does not need.
    side = np.maximum(n_rows, n_cols)[:, None, None]
    i = np.arange(_TINY)[None, :, None]
    j = np.arange(_TINY)[None, None, :]
    block = np.where((i < side) == (j < side), 0.0, _CLOSED)
    block[(i < n_rows[:, None, None]) & (j < n_cols[:, None, None])] = missing
    is_edge = np.zeros((count, _TINY, _TINY), dtype=bool)
    lr, lc = row_local[r[edges]], col_local[c[edges]]
    block[component, lr, lc] = w[edges]
    is_edge[component, lr, lc] = True
    totals = block[:, np.arange(_TINY), _PERMUTATIONS].sum(axis=2)  # (count, permutations)
    best = _PERMUTATIONS[np.argmin(totals, axis=1)]  # (count, _TINY): column of each local row
    which, local_row = np.nonzero(is_edge[np.arange(count)[:, None], np.arange(_TINY)[None, :], best])
    local_col = best[which, local_row]
    first_row = np.cumsum(np.concatenate([[0], n_rows[:-1]]))
    first_col = np.cumsum(np.concatenate([[0], n_cols[:-1]]))
    all_rows = np.concatenate(row_groups)[first_row[which] + local_row]
    all_cols = np.concatenate(col_groups)[first_col[which] + local_col]
    return all_rows.astype(np.intp), all_cols.astype(np.intp)


#: Components with at most this many (rows x columns) entries are solved as a dense matrix.
_DENSE_COMPONENT = 1 << 18


def _assign_component(
    n: int, m: int, r: IntArray, c: IntArray, w: NDArray[np.float64], limit: float | None
) -> tuple[IntArray, IntArray]:
    """One connected component of candidate pairs (deduplicated), as local indices."""
    if n * m <= _DENSE_COMPONENT:
        dense = np.full((n, m), np.inf)
        dense[r, c] = w
        if limit is None:
            return assign_pairs(dense)
        ok = np.isfinite(dense)
        kr, kc = assign_pairs(np.where(ok, dense, limit))
        keep = ok[kr, kc]
        return kr[keep], kc[keep]
    if n > m:
        kc, kr = _assign_component(m, n, c, r, w, limit)
        ascending = np.argsort(kr, kind="stable")
        return kr[ascending], kc[ascending]
    # Rows <= columns: every row gets a column of its own, a real one or its private dummy. A dummy costs
    # ``limit`` (a pair not formed), or without one more than any set of real pairs (at most n of them, each
    # at most max(w)), so that the most real pairs come first as in ``assign_pairs``. Every full matching has
    # n pairs, so the constant 1 added to every edge (LAPJVsp reads a stored zero as no edge) changes no
    # optimum.
    dummy = limit if limit is not None else float(n) * float(w.max()) + 1.0
    edge_rows = np.concatenate([r, np.arange(n)])
    edge_cols = np.concatenate([c, m + np.arange(n)])
    weights = np.concatenate([w, np.full(n, dummy)]) + 1.0
    graph = csr_matrix((weights, (edge_rows, edge_cols)), shape=(n, m + n))
    matched_rows, matched_cols = min_weight_full_bipartite_matching(graph)
    real = matched_cols < m
    return matched_rows[real].astype(np.intp), matched_cols[real].astype(np.intp)


def nearby_assignment(
    origins: FloatArray,
    targets: FloatArray,
    radius: float | None,
    *,
    keep: Callable[[IntArray, IntArray], NDArray[np.bool_]] | None = None,
    limit: float | None = None,
) -> tuple[IntArray, IntArray, FloatArray]:
    """Assign ``origins`` (n, k) to ``targets`` (m, k) by least total Euclidean distance, from nearby pairs only;
    returns ``(rows, cols, distances)``, each of shape (p,), rows ascending.

    The dense problem it stands for is ``assign_pairs`` on the (n, m) distance matrix where pairs farther
    than ``radius`` (None: no bound), pairs that ``keep(rows, cols)`` turns down, and with ``limit`` pairs not
    below it are forbidden; with ``limit`` pairs are kept only where they cost less than ``limit`` (as in
    ``assign_sparse``).

    - With a ``radius`` under which the pairs number at most ``_PAIRS_PER_ROW`` per origin on average, every
      pair within it is a candidate: the answer is the dense problem's optimum (cardinality and total; ties
      may be broken differently).
    - Otherwise (no radius, or one that admits too many pairs) assignment runs in rings: first each origin
      among its ``_RING_NEIGHBOURS`` nearest targets within twice its distance to the nearest one, then
      what is left among what is left within four times that, and so on, until the rest is small enough
      for the dense solver. Where the dense optimum pairs every origin within the first ring's candidates,
      this is that optimum; where it does not, pairs found in an earlier ring are kept (a local optimum:
      no far-fetched chain of moves is traded for a long pair elsewhere).
    """
    a = np.asarray(origins, dtype=np.float64)
    b = np.asarray(targets, dtype=np.float64)
    n, m = a.shape[0], b.shape[0]
    empty = np.zeros(0, dtype=np.intp)
    if n == 0 or m == 0:
        return empty, empty, np.zeros(0)
    tree_b = cKDTree(b)
    if radius is not None and cKDTree(a).count_neighbors(tree_b, radius) <= _PAIRS_PER_ROW * n:
        found = cKDTree(a).sparse_distance_matrix(tree_b, radius * (1.0 + 1e-9), output_type="ndarray")
        r = found["i"].astype(np.intp)
        c = found["j"].astype(np.intp)
        return _solve_candidates(a, b, r, c, radius, keep, limit, (n, m))

    free_rows = np.arange(n)
    free_cols = np.arange(m)
    out: list[tuple[IntArray, IntArray]] = []
    factor = _FIRST_REACH
    wider = _RING_NEIGHBOURS
    while free_rows.size and free_cols.size:
        sub_a, sub_b = a[free_rows], b[free_cols]
        if free_rows.size * free_cols.size <= _DENSE_REST:
            grid_r, grid_c = (x.ravel() for x in np.indices((free_rows.size, free_cols.size)))
            kr, kc, _ = _solve_candidates(
                sub_a,
                sub_b,
                grid_r,
                grid_c,
                radius,
                _within(keep, free_rows, free_cols),
                limit,
                (free_rows.size, free_cols.size),
            )
            out.append((free_rows[kr], free_cols[kc]))
            break
        neighbours = min(wider, free_cols.size)
        d, j = cKDTree(sub_b).query(sub_a, k=neighbours)
        d = np.asarray(d).reshape(free_rows.size, neighbours)
        j = np.asarray(j).reshape(free_rows.size, neighbours)
        # Each origin's reach is a multiple of the distance to its nearest free target: an origin whose
        # partner is plainly nearest sees that partner alone, one among near-equal candidates sees them all.
        reach = factor * d[:, :1]
        if radius is not None:
            reach = np.minimum(reach, radius)
        found_pair = d <= reach * (1.0 + 1e-9)
        r = np.repeat(np.arange(free_rows.size), neighbours)[found_pair.ravel()]
        c = j[found_pair]
        if r.size == 0:
            break  # nothing left within the radius
        kr, kc, _ = _solve_candidates(
            sub_a, sub_b, r, c, radius, _within(keep, free_rows, free_cols), limit, (free_rows.size, free_cols.size)
        )
        if kr.size == 0:
            beyond = d > (np.inf if radius is None else radius)
            if neighbours == free_cols.size and bool(np.all(found_pair | beyond)):
                break  # every pair left within the radius was a candidate, and none is allowed
            # Every candidate was turned down (``keep``): look farther and among more targets.
            wider = min(2 * wider, free_cols.size)
            factor *= 2.0
            continue
        out.append((free_rows[kr], free_cols[kc]))
        row_free = np.ones(free_rows.size, dtype=bool)
        row_free[kr] = False
        col_free = np.ones(free_cols.size, dtype=bool)
        col_free[kc] = False
        free_rows, free_cols = free_rows[row_free], free_cols[col_free]
        factor *= 2.0
    rows = np.concatenate([x for x, _ in out]) if out else empty
    cols = np.concatenate([y for _, y in out]) if out else empty
    order = np.argsort(rows, kind="stable")
    rows, cols = rows[order], cols[order]
    distances: FloatArray = np.sqrt(np.sum((a[rows] - b[cols]) ** 2, axis=1))
    return rows, cols, distances


#: A radius admitting at most this many pairs per origin on average is solved with all of them.
_PAIRS_PER_ROW = 256
#: The first ring reaches this many times each origin's distance to its nearest target; each next ring twice
#: as far.
_FIRST_REACH = 2.0
#: Candidates per origin and ring when assignment runs in rings.
_RING_NEIGHBOURS = 16
#: The rest of a ring assignment is solved densely once it has at most this many entries.
_DENSE_REST = 1 << 20


def _within(
    keep: Callable[[IntArray, IntArray], NDArray[np.bool_]] | None, rows: IntArray, cols: IntArray
) -> Callable[[IntArray, IntArray], NDArray[np.bool_]] | None:
    """``keep`` for a sub-problem of ``rows`` and ``cols``, in its local indices."""
    if keep is None:
        return None
    outer = keep
    return lambda r, c: outer(rows[r], cols[c])


def _solve_candidates(
    a: FloatArray,
    b: FloatArray,
    r: IntArray,
    c: IntArray,
    radius: float | None,
    keep: Callable[[IntArray, IntArray], NDArray[np.bool_]] | None,
    limit: float | None,
    shape: tuple[int, int],
) -> tuple[IntArray, IntArray, FloatArray]:
    """Candidate pairs (r, c) between ``a`` and ``b`` filtered by the exact distance, ``radius`` and ``keep``,
    then assigned by ``assign_sparse``."""
    # The distance of each pair as the dense path computes it (the tree's may differ in the last bit).
    d: FloatArray = np.sqrt(np.sum((a[r] - b[c]) ** 2, axis=1))
    ok = np.ones(r.size, dtype=bool) if radius is None else d <= radius
    if keep is not None:
        ok &= keep(r[ok], c[ok]) if ok.all() else _scatter(ok, keep(r[ok], c[ok]))
    r, c, d = r[ok], c[ok], d[ok]
    kr, kc = assign_sparse(shape, r, c, d, limit=limit)
    chosen: FloatArray = np.sqrt(np.sum((a[kr] - b[kc]) ** 2, axis=1))
    return kr, kc, chosen


def _scatter(mask: NDArray[np.bool_], values: NDArray[np.bool_]) -> NDArray[np.bool_]:
    """``mask`` with its True entries replaced by ``values`` in order."""
    out = mask.copy()
    out[mask] = values
    return out

"""One-to-one assignment with forbidden pairs: as many pairs as possible, then the least total cost.

``scipy.optimize.linear_sum_assignment`` solves the rectangular problem but needs every row or column to be
assignable. Gates (γ, the maximum travel distance, an unreachable place) forbid pairs, so forbidden entries
get a cost larger than any full set of allowed ones: the solver then never trades an allowed pair for a
forbidden one, which makes the result a maximum-cardinality assignment of minimum total cost over the
allowed pairs. Forbidden pairs are dropped from the answer.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import linear_sum_assignment

from matcher.errors import InvalidInputError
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

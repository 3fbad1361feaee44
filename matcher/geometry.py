"""Size as a second cue: how far two objects' bounding boxes are from being the same object's.

Identical objects have the same 3D extent; a variant with a part added usually does not. Hydra and the
simulator give *axis-aligned* world boxes, whose x and y sides change as an object turns (a 0.45 m square
seat is 0.64 m wide at 45°), so only the height can be compared directly. For the footprint, a rectangle of
sides a, b turned by any yaw has an axis-aligned box with sides W, H where a + b <= W + H <= √2 (a + b): the
size difference compares those intervals, not the sides, and is zero whenever some pair of yaws would explain
both boxes.

``size_difference`` is relative (0.1 = 10 %) so that one tolerance suits a cup and a couch, and it absorbs
segmentation noise of that order. Unknown extents (NaN rows) differ from nothing.
"""

from __future__ import annotations

import math

import numpy as np

from matcher.types import FloatArray

_SQRT2 = math.sqrt(2.0)


def size_differences(a: FloatArray, b: FloatArray) -> FloatArray:
    """Relative size mismatch between extents ``a`` (n, 3) and ``b`` (m, 3); shape (n, m), 0 where unknown.

    The larger of the relative height difference and the relative gap between the two footprints' possible
    ``W + H`` intervals (see the module docstring).
    """
    if a.shape[0] == 0 or b.shape[0] == 0:
        return np.zeros((a.shape[0], b.shape[0]))
    ha, hb = a[:, 2][:, None], b[:, 2][None, :]
    with np.errstate(invalid="ignore", divide="ignore"):
        height = np.abs(ha - hb) / np.maximum(np.maximum(ha, hb), 1e-9)
        # W + H is at most √2 times the yaw-free footprint sum and at least that sum.
        sa, sb = (a[:, 0] + a[:, 1])[:, None], (b[:, 0] + b[:, 1])[None, :]
        gap = np.maximum(np.maximum(sb / _SQRT2 - sa, sa / _SQRT2 - sb), 0.0)
        footprint = gap / np.maximum(np.maximum(sa, sb), 1e-9)
        difference: FloatArray = np.maximum(height, footprint)
    return np.nan_to_num(difference, nan=0.0)


def median_extent(extents: FloatArray) -> FloatArray:
    """The element-wise median of the known rows of ``extents`` (k, 3); NaN (3,) when none is known."""
    known = extents[np.isfinite(extents).all(axis=1)]
    if known.shape[0] == 0:
        return np.full(3, np.nan)
    median: FloatArray = np.median(known, axis=0)
    return median


def size_groups(extents: FloatArray, tolerance: float) -> list[list[int]]:
    """Split rows of ``extents`` (n, 3) into groups of compatible height; returns row indices, ascending.

    Heights are sorted and cut wherever two neighbours differ by more than ``tolerance`` (relative): a
    deterministic single-linkage split that depends on the values only, never on the order of the rows. Rows
    of unknown extent form a group of their own (last).
    """
    known = np.flatnonzero(np.isfinite(extents).all(axis=1))
    unknown = np.flatnonzero(~np.isfinite(extents).all(axis=1))
    groups: list[list[int]] = []
    if known.size:
        heights = extents[known, 2]
        order = np.lexsort((known, heights))
        sorted_heights = heights[order]
        rel = np.diff(sorted_heights) / np.maximum(sorted_heights[1:], 1e-9)
        cuts = np.flatnonzero(rel > tolerance) + 1
        for part in np.split(known[order], cuts):
            groups.append(sorted(part.tolist()))
    if unknown.size:
        groups.append(unknown.tolist())
    return groups

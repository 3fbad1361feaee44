"""Size as a second cue: how far two objects' bounding boxes are from being the same object's.

Identical objects have the same 3D extent; a variant with a part added usually does not. Hydra and the
simulator give *axis-aligned* world boxes, whose x and y sides change as an object turns (a 0.45 m square
seat is 0.64 m wide at 45°), so only the height can be compared directly. For the footprint, a rectangle of
sides a, b turned by any yaw has an axis-aligned box with sides W, H where a + b <= W + H <= √2 (a + b): the
size difference compares those intervals, not the sides, and is zero whenever some pair of yaws would explain
both boxes.

A mapper that fits *oriented* boxes (Hydra's OBB, the simulator's object boxes) measures the object's own
footprint rectangle, which does not change as the object turns. Where both boxes have one, the sides are
compared directly, longer with longer and shorter with shorter (a mapper may name either side first): a mug's
handle lengthens its footprint by a third, which the axis-aligned intervals above absorb at most yaws.

The matcher keeps each box as one extent row (``extent_row``): the three axis-aligned sides, then the oriented
footprint's longer and shorter side and its height (NaN when the mapper gave no oriented box).

``size_difference`` is relative (0.1 = 10 %) so that one tolerance suits a cup and a couch, and it absorbs
segmentation noise of that order. Unknown extents (NaN rows) differ from nothing.
"""

from __future__ import annotations

import math

import numpy as np

from matcher.types import FloatArray

_SQRT2 = math.sqrt(2.0)
#: Columns of an extent row: axis-aligned sides x, y, z, then the oriented footprint's long and short side and
#: its height.
EXTENT_COLUMNS = 6


def extent_row(sides: FloatArray, oriented: FloatArray | None = None) -> FloatArray:
    """One box's extent row (6,): axis-aligned ``sides`` (3,), then ``oriented`` (3,) footprint sides sorted
    longer first, and its height; NaN for the oriented part when there is none."""
    row = np.full(EXTENT_COLUMNS, np.nan)
    row[:3] = sides
    if oriented is not None:
        row[3:5] = sorted(oriented[:2], reverse=True)
        row[5] = oriented[2]
    return row


def _relative(a: FloatArray, b: FloatArray) -> FloatArray:
    return np.abs(a - b) / np.maximum(np.maximum(a, b), 1e-9)


def size_differences(a: FloatArray, b: FloatArray) -> FloatArray:
    """Relative size mismatch between extent rows ``a`` (n, 6) and ``b`` (m, 6); shape (n, m), 0 where unknown.

    Where both boxes have oriented sides, the largest relative difference of the longer, the shorter side and
    the height. Otherwise the larger of the relative height difference and the relative gap between the two
    footprints' possible ``W + H`` intervals (see the module docstring). Rows of 3 columns are axis-aligned only.
    """
    if a.shape[0] == 0 or b.shape[0] == 0:
        return np.zeros((a.shape[0], b.shape[0]))
    axis_aligned = _axis_aligned_differences(a, b)
    if a.shape[1] < EXTENT_COLUMNS or b.shape[1] < EXTENT_COLUMNS:
        return axis_aligned
    a_known = np.asarray(np.isfinite(a[:, 3:]).all(axis=1), dtype=bool)
    b_known = np.asarray(np.isfinite(b[:, 3:]).all(axis=1), dtype=bool)
    both = a_known[:, None] & b_known[None, :]
    if not both.any():
        return axis_aligned
    with np.errstate(invalid="ignore"):
        oriented = _relative(a[:, None, 3:], b[None, :, 3:]).max(axis=2)
    difference: FloatArray = np.where(both, np.nan_to_num(oriented, nan=0.0), axis_aligned)
    return difference


def _axis_aligned_differences(a: FloatArray, b: FloatArray) -> FloatArray:
    """The axis-aligned rule of ``size_differences`` on the first three columns."""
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
    """The element-wise median of the known rows of ``extents`` (k, 6): the axis-aligned sides over the rows
    that have them, the oriented ones over the rows that have those; NaN where none is known."""
    median = np.full(extents.shape[1], np.nan)
    for block in (slice(0, 3), slice(3, extents.shape[1])):
        part = extents[:, block]
        known = part[np.isfinite(part).all(axis=1)]
        if known.shape[0] and known.shape[1]:
            median[block] = np.median(known, axis=0)
    return median


def size_groups(extents: FloatArray, tolerance: float) -> list[list[int]]:
    """Split rows of ``extents`` (n, 3 or 6) into groups of compatible height; returns row indices, ascending.

    Heights are sorted and cut wherever two neighbours differ by more than ``tolerance`` (relative): a
    deterministic single-linkage split that depends on the values only, never on the order of the rows. Rows
    of unknown extent form a group of their own (last).
    """
    axis_known = np.isfinite(extents[:, :3]).all(axis=1)
    known = np.flatnonzero(axis_known)
    unknown = np.flatnonzero(~axis_known)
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

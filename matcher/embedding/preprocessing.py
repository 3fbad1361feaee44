"""Preprocessing of one view, as in the paper, shared by training and inference.

A view is an RGB frame (H, W, 3) uint8 and the object's boolean mask (H, W). The crop that gets embedded:

1. background masked out (set to black),
2. cropped to the mask's bounding box grown by ``margin`` (a fraction of the box's longer side, per side),
3. padded to a square with the object centred (black padding),
4. resized to ``size`` x ``size``,
5. normalised per channel with the backbone's statistics.

Steps 1-4 make a uint8 square (:func:`crop_view`); step 5 (:func:`normalize`) is separate so training can cache
the small uint8 squares and augment them in pixel space before normalising, exactly as inference sees them.
Steps 2-3 are done as one "square window centred on the box" so that a box touching the frame border still
ends up centred: the part of the window outside the frame is black, like the masked-out background.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from PIL import Image

from matcher.embedding.backbones import Normalization
from matcher.embedding.errors import InvalidViewError

RGB = NDArray[np.uint8]
Mask = NDArray[np.bool_]
View = tuple[RGB, Mask]

DEFAULT_MARGIN = 0.1


def _check_view(rgb: RGB, mask: Mask) -> None:
    if not isinstance(rgb, np.ndarray) or rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        shape = getattr(rgb, "shape", None)
        dtype = getattr(rgb, "dtype", None)
        raise InvalidViewError(f"rgb must be a (H, W, 3) uint8 array, got shape={shape} dtype={dtype}")
    if not isinstance(mask, np.ndarray) or mask.shape != rgb.shape[:2]:
        raise InvalidViewError(
            f"mask must have shape {rgb.shape[:2]} like rgb, got shape={getattr(mask, 'shape', None)}"
        )


def crop_view(rgb: RGB, mask: Mask, size: int, margin: float = DEFAULT_MARGIN) -> RGB:
    """The masked, square, centred, resized crop of one view: (size, size, 3) uint8.

    ``mask`` is any array truthy on the object (bool or 0/1). Raises InvalidViewError on a wrong shape or dtype
    and on an empty mask (nothing to embed).
    """
    _check_view(rgb, mask)
    if size < 1:
        raise InvalidViewError(f"size must be >= 1, got size={size}")
    if margin < 0:
        raise InvalidViewError(f"margin must be >= 0, got margin={margin}")
    m = mask.astype(bool, copy=False)
    rows = np.flatnonzero(m.any(axis=1))
    if rows.size == 0:
        raise InvalidViewError("mask is empty: the view shows no pixel of the object")
    cols = np.flatnonzero(m.any(axis=0))
    top, bottom, left, right = int(rows[0]), int(rows[-1]) + 1, int(cols[0]), int(cols[-1]) + 1
    h, w = bottom - top, right - left
    side = max(h, w) + 2 * round(margin * max(h, w))
    # Window origin so the box sits in the middle; floor division puts an odd leftover on the bottom/right.
    y0 = top - (side - h) // 2
    x0 = left - (side - w) // 2
    square = np.zeros((side, side, 3), dtype=np.uint8)
    # Overlap of the window with the frame, in frame and in window coordinates.
    fy0, fy1 = max(y0, 0), min(y0 + side, rgb.shape[0])
    fx0, fx1 = max(x0, 0), min(x0 + side, rgb.shape[1])
    patch = rgb[fy0:fy1, fx0:fx1] * m[fy0:fy1, fx0:fx1, None]
    square[fy0 - y0 : fy1 - y0, fx0 - x0 : fx1 - x0] = patch
    if side == size:
        return square
    # Bilinear with PIL's antialiasing on downscale: small objects far away and big close ones both end up
    # as smooth crops rather than aliased ones.
    resized = Image.fromarray(square).resize((size, size), Image.Resampling.BILINEAR)
    return np.asarray(resized, dtype=np.uint8)


def normalize(crops: NDArray[np.uint8], norm: Normalization) -> NDArray[np.float32]:
    """uint8 crops (n, s, s, 3) to normalised float32 network input (n, 3, s, s)."""
    x = crops.astype(np.float32) / 255.0
    x -= np.asarray(norm.mean, dtype=np.float32)
    x /= np.asarray(norm.std, dtype=np.float32)
    return np.ascontiguousarray(x.transpose(0, 3, 1, 2))


def preprocess(
    rgb: RGB, mask: Mask, *, size: int, norm: Normalization, margin: float = DEFAULT_MARGIN
) -> NDArray[np.float32]:
    """One view to normalised network input (3, size, size) float32: :func:`crop_view` then :func:`normalize`."""
    out: NDArray[np.float32] = normalize(crop_view(rgb, mask, size, margin)[None], norm)[0]
    return out

"""The compact mask encoding shared by the wire, the store and the viewer.

A mask travels and is stored as its bounding box ``(x0, y0, x1, y1)`` (pixels, end exclusive) and the
bit-packed, row-major pixels inside that box: a 60×80 object mask costs 600 bytes instead of a 76,800-byte
frame-sized array.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from react_sg_client.errors import InvalidSessionError

Box = tuple[int, int, int, int]


def encode_mask(mask: NDArray[np.bool_]) -> tuple[Box, bytes]:
    """``(box, packed bits)`` of a non-empty (H, W) bool mask."""
    rows = np.flatnonzero(mask.any(axis=1))
    cols = np.flatnonzero(mask.any(axis=0))
    if rows.size == 0:
        raise InvalidSessionError("mask is empty")
    y0, y1, x0, x1 = int(rows[0]), int(rows[-1]) + 1, int(cols[0]), int(cols[-1]) + 1
    return (x0, y0, x1, y1), np.packbits(mask[y0:y1, x0:x1], axis=None).tobytes()


def decode_mask(box: Box | Any, packed: bytes, *, width: int, height: int) -> NDArray[np.bool_]:
    """The (height, width) bool mask that ``encode_mask`` turned into ``box`` and ``packed``.

    Raises ``InvalidSessionError`` when the box does not fit the frame or the bits do not fill the box.
    """
    x0, y0, x1, y1 = (int(v) for v in box)
    if not (0 <= x0 < x1 <= width and 0 <= y0 < y1 <= height):
        raise InvalidSessionError(f"mask box {[x0, y0, x1, y1]} does not fit a {width}×{height} frame")
    count = (x1 - x0) * (y1 - y0)
    if len(packed) != (count + 7) // 8:
        raise InvalidSessionError(
            f"mask bits: expected {(count + 7) // 8} bytes for box {[x0, y0, x1, y1]}, got {len(packed)}"
        )
    inside = np.unpackbits(np.frombuffer(packed, dtype=np.uint8), count=count).astype(bool)
    mask = np.zeros((height, width), dtype=bool)
    mask[y0:y1, x0:x1] = inside.reshape(y1 - y0, x1 - x0)
    return mask

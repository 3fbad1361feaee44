"""Synthetic views for the embedding tests: textured discs on noise, generated with numpy from a seed."""

from __future__ import annotations

import numpy as np

from matcher.embedding import View


def shape_view(kind: str, rng: np.random.Generator, frame: int = 80) -> View:
    """One synthetic view of a textured disc: ``kind`` "h" has horizontal stripes, "v" vertical ones.

    Same colours and shape for both kinds so that only the texture tells them apart; position and radius
    vary per view, and the background is random noise the mask must remove.
    """
    rgb = rng.integers(0, 256, size=(frame, frame, 3), dtype=np.uint8)
    r = int(rng.integers(frame // 5, frame // 3))
    cy, cx = (int(v) for v in rng.integers(r + 1, frame - r - 1, size=2))
    yy, xx = np.mgrid[:frame, :frame]
    mask = (yy - cy) ** 2 + (xx - cx) ** 2 <= r * r
    coord = yy if kind == "h" else xx
    stripes = ((coord // 4) % 2).astype(bool)
    colour = np.where(stripes[..., None], np.array([230, 120, 30]), np.array([40, 60, 200])).astype(np.uint8)
    rgb[mask] = colour[mask]
    return rgb, mask

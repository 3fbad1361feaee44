"""Training augmentation as in the paper: horizontal flip, then a random rotation in +-max_degrees.

Torch ops only (no torchvision, which would pull a newer torch). Works on pixel-space crops in [0, 1] before
normalisation, so the corners a rotation uncovers are black, the same as the masked-out background.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F


def augment(
    x: torch.Tensor, generator: torch.Generator, *, flip_probability: float = 0.5, max_degrees: float = 10.0
) -> torch.Tensor:
    """Flip each crop of (n, 3, s, s) left-right with ``flip_probability``, then rotate it by U(-max, max) deg.

    All randomness comes from ``generator`` so a seeded run is reproducible.
    """
    n = x.shape[0]
    if n == 0:
        return x
    flip = torch.rand(n, generator=generator) < flip_probability
    x = torch.where(flip[:, None, None, None], x.flip(-1), x)
    if max_degrees <= 0:
        return x
    angles = (torch.rand(n, generator=generator) * 2 - 1) * math.radians(max_degrees)
    cos, sin = torch.cos(angles), torch.sin(angles)
    zeros = torch.zeros_like(cos)
    # Rotation about the crop centre in normalised coordinates (square crops, so no aspect correction).
    theta = torch.stack([torch.stack([cos, -sin, zeros], 1), torch.stack([sin, cos, zeros], 1)], 1)
    grid = F.affine_grid(theta.to(x.dtype), list(x.shape), align_corners=False)
    return F.grid_sample(x, grid, mode="bilinear", padding_mode="zeros", align_corners=False)

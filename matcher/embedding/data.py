"""Training data: views grouped into identities, from folders of crops or from memory, and the 80/20 split.

An *identity* is one group of views that must embed close together: one object kind (all views of the 25
identical chairs), or one physical object, whichever the caller wants the model to separate. The service
builds these from a map's confirmed clusters; tests and offline users from folders.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from PIL import Image

from matcher.embedding.errors import TrainingDataError
from matcher.embedding.preprocessing import View

logger = logging.getLogger(__name__)

IdentityViews = Mapping[str, Sequence[View]]

_IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".webp")
MASK_SUFFIX = "_mask"


def _read_view(path: Path) -> View:
    with Image.open(path) as img:
        if img.mode in ("RGBA", "LA") or "transparency" in img.info:
            rgba = np.asarray(img.convert("RGBA"))
            return np.ascontiguousarray(rgba[..., :3]), rgba[..., 3] > 0
        rgb = np.asarray(img.convert("RGB"))
    mask_path = path.with_name(path.stem + MASK_SUFFIX + ".png")
    if mask_path.exists():
        with Image.open(mask_path) as m:
            mask = np.asarray(m.convert("L")) > 0
        if mask.shape != rgb.shape[:2]:
            raise TrainingDataError(f"mask {str(mask_path)!r} has shape {mask.shape}, image {rgb.shape[:2]}")
        return rgb, mask
    # An already-cut crop with no mask: the whole image is the object.
    return rgb, np.ones(rgb.shape[:2], dtype=bool)


def load_crop_folders(root: Path | str) -> dict[str, list[View]]:
    """Views from ``root/<identity>/<view>.png``: one sub-folder per identity, files in name order.

    The mask of a view is, in this order: the image's alpha channel (alpha > 0), a sibling
    ``<view>_mask.png`` (non-zero = object), or the whole image. Raises TrainingDataError when ``root`` has no
    identity folder with images.
    """
    root = Path(root)
    if not root.is_dir():
        raise TrainingDataError(f"data={str(root)!r} is not a directory")
    data: dict[str, list[View]] = {}
    for folder in sorted(p for p in root.iterdir() if p.is_dir()):
        files = sorted(
            p for p in folder.iterdir() if p.suffix.lower() in _IMAGE_SUFFIXES and not p.stem.endswith(MASK_SUFFIX)
        )
        if files:
            data[folder.name] = [_read_view(p) for p in files]
    if not data:
        raise TrainingDataError(f"data={str(root)!r} has no identity sub-folder with images")
    logger.info("loaded %d views of %d identities from %s", sum(map(len, data.values())), len(data), root)
    return data


def split_identities(
    data: IdentityViews, val_fraction: float, rng: np.random.Generator
) -> tuple[dict[str, list[View]], dict[str, list[View]]]:
    """Split every identity's views into train and validation, ``val_fraction`` of each (rounded).

    At least two views of each identity stay in train so every identity can be an anchor-positive pair;
    identities with fewer than three views therefore contribute nothing to validation.
    """
    if not 0 <= val_fraction < 1:
        raise TrainingDataError(f"val_fraction must be in [0, 1), got val_fraction={val_fraction}")
    train: dict[str, list[View]] = {}
    val: dict[str, list[View]] = {}
    for name in sorted(data):
        views = list(data[name])
        order = rng.permutation(len(views))
        n_val = max(0, min(round(len(views) * val_fraction), len(views) - 2))
        train[name] = [views[i] for i in order[n_val:]]
        if n_val:
            val[name] = [views[i] for i in order[:n_val]]
    return train, val

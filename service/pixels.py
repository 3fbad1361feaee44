"""A stored view's pixels, from its whole frame or, once retention dropped the frame's image, from its crop.

The crop is the frame over the mask's box with every pixel outside the mask black: the view's PNG
(``GET /maps/{map}/views/{id}.png``) is exactly that image, and the embedding's preprocessing
(``matcher.embedding.preprocessing.crop_view``) reads nothing else of the frame, since it blacks out the
background and pads with black. Embedding the box-sized crop with its box-sized mask therefore gives the same
square, pixel for pixel, as embedding the whole frame with its whole mask (``tests/service/test_retention.py``).
"""

from __future__ import annotations

import io
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray
from PIL import Image

from graph_store.errors import GoneError
from graph_store.records import ViewPixels
from react_sg_client.masks import decode_mask
from service.convert import decode_image, view_mask


def masked_crop(rgb: NDArray[np.uint8], box: Sequence[int], packed: bytes) -> NDArray[np.uint8]:
    """(h, w, 3) pixels of the frame ``rgb`` over the mask's box, black outside the mask."""
    height, width = rgb.shape[:2]
    mask = view_mask(box, packed, width, height)
    x0, y0, x1, y1 = box
    crop: NDArray[np.uint8] = np.where(mask[y0:y1, x0:x1, None], rgb[y0:y1, x0:x1], 0).astype(np.uint8)
    return crop


def encode_crop(crop: NDArray[np.uint8]) -> bytes:
    """The PNG of a crop, as the view's image route serves it."""
    buffer = io.BytesIO()
    Image.fromarray(crop).save(buffer, format="PNG")
    return buffer.getvalue()


def box_mask(box: Sequence[int], packed: bytes) -> NDArray[np.bool_]:
    """The (h, w) mask over its own box."""
    x0, y0, x1, y1 = (int(v) for v in box)
    return decode_mask((0, 0, x1 - x0, y1 - y0), packed, width=x1 - x0, height=y1 - y0)


def view_png(pixels: ViewPixels) -> bytes:
    """The view's image: its kept crop as stored, or the crop cut from its frame (the same bytes)."""
    if pixels.frame_image is None:
        return _kept_crop(pixels)
    return encode_crop(masked_crop(decode_image(pixels.frame_image), pixels.mask_box, pixels.mask))


def view_input(pixels: ViewPixels) -> tuple[NDArray[np.uint8], NDArray[np.bool_]]:
    """``(rgb, mask)`` to embed or train on: the whole frame and mask, or the crop and the mask over its box.

    Both give ``crop_view`` the same square (see the module docstring).
    """
    if pixels.frame_image is None:
        return decode_image(_kept_crop(pixels)), box_mask(pixels.mask_box, pixels.mask)
    return decode_image(pixels.frame_image), view_mask(pixels.mask_box, pixels.mask, pixels.width, pixels.height)


def frame_image(pixels: ViewPixels) -> bytes:
    """The view's whole frame (raises GoneError once retention dropped it)."""
    if pixels.frame_image is None:
        raise GoneError(f"view {pixels.view_id}: its frame's image was dropped by the map's retention policy")
    return pixels.frame_image


def _kept_crop(pixels: ViewPixels) -> bytes:
    if pixels.crop is None:  # the migration's check and retention's single batch statement rule this out
        raise GoneError(f"view {pixels.view_id}: neither its frame's image nor its crop is stored")
    return pixels.crop

"""A stored view's pixels: its crop, its frame, and a frame reduced by retention to its views' masked pixels.

Everything that reads a view's pixels — its PNG (``GET /maps/{map}/views/{id}.png``), the galleries, the
embedding's preprocessing (``matcher.embedding.preprocessing.crop_view``, which blacks out the background and
pads with black), training and re-embedding — reads only the pixels under that view's mask. A frame with every
pixel outside the union of its views' masks set to black therefore gives each of them exactly what the whole
frame gave (``tests/service/test_retention.py`` checks it); only the whole frame itself is gone.
"""

from __future__ import annotations

import io
from collections.abc import Iterable, Sequence

import numpy as np
from numpy.typing import NDArray
from PIL import Image

from graph_store.errors import GoneError
from graph_store.records import ViewPixels
from service.convert import decode_image, view_mask


def masked_crop(rgb: NDArray[np.uint8], box: Sequence[int], packed: bytes) -> NDArray[np.uint8]:
    """(h, w, 3) pixels of the frame ``rgb`` over the mask's box, black outside the mask."""
    height, width = rgb.shape[:2]
    mask = view_mask(box, packed, width, height)
    x0, y0, x1, y1 = box
    crop: NDArray[np.uint8] = np.where(mask[y0:y1, x0:x1, None], rgb[y0:y1, x0:x1], 0).astype(np.uint8)
    return crop


def encode_png(pixels: NDArray[np.uint8]) -> bytes:
    """PNG bytes of an (h, w, 3) image, as the image routes serve them."""
    buffer = io.BytesIO()
    Image.fromarray(pixels).save(buffer, format="PNG")
    return buffer.getvalue()


def view_png(pixels: ViewPixels) -> bytes:
    """The view's image: its frame over the mask's box, black outside the mask (the same from a reduced frame)."""
    return encode_png(masked_crop(decode_image(pixels.image), pixels.mask_box, pixels.mask))


def whole_frame(pixels: ViewPixels) -> bytes:
    """The view's whole frame (raises GoneError once retention reduced it to its views' masked pixels)."""
    if pixels.frame_reduced:
        raise GoneError(
            f"view {pixels.view_id}: its whole frame was dropped by the map's retention policy "
            "(only the pixels under its views' masks are kept: the view's image is)"
        )
    return pixels.image


def reduced_frame(image: bytes, views: Iterable[tuple[Sequence[int], bytes]]) -> bytes:
    """The frame ``image`` as a PNG with every pixel outside the views' masks (``(box, packed)`` each) black."""
    rgb = decode_image(image)
    height, width = rgb.shape[:2]
    keep = np.zeros((height, width), dtype=bool)
    for box, packed in views:
        keep |= view_mask(box, packed, width, height)
    return encode_png(np.where(keep[..., None], rgb, 0).astype(np.uint8))

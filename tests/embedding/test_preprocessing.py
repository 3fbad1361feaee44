"""Preprocessing of one view: mask out, crop to the mask with a margin, centred square pad, resize, normalise."""

from __future__ import annotations

import numpy as np
import pytest

from matcher.embedding import IMAGENET, InvalidViewError, crop_view, normalize, preprocess


def _frame() -> np.ndarray:
    # Every pixel distinct so a misplaced crop cannot pass by accident.
    return (np.arange(10 * 12 * 3).reshape(10, 12, 3) % 251 + 1).astype(np.uint8)


def test_crop_view_rectangle_mask_gives_centred_square_crop() -> None:
    """A 4x6 box with no margin becomes a 6x6 square: one black row above, one below, object unchanged."""
    rgb = _frame()
    mask = np.zeros((10, 12), dtype=bool)
    mask[2:6, 3:9] = True
    crop = crop_view(rgb, mask, size=6, margin=0.0)
    expected = np.zeros((6, 6, 3), dtype=np.uint8)
    expected[1:5] = rgb[2:6, 3:9]
    np.testing.assert_array_equal(crop, expected)


def test_crop_view_background_pixels_are_black() -> None:
    """Pixels inside the box but outside the mask are masked out (zero)."""
    rgb = _frame()
    mask = np.zeros((10, 12), dtype=bool)
    mask[2:6, 3:9] = True
    mask[2, 3] = False
    crop = crop_view(rgb, mask, size=6, margin=0.0)
    np.testing.assert_array_equal(crop[1, 0], [0, 0, 0])
    np.testing.assert_array_equal(crop[1, 1], rgb[2, 4])


def test_crop_view_margin_adds_black_border_each_side() -> None:
    """margin=0.25 of a 4-px square box adds one black pixel on every side (6x6)."""
    rgb = _frame()
    mask = np.zeros((10, 12), dtype=bool)
    mask[3:7, 4:8] = True
    crop = crop_view(rgb, mask, size=6, margin=0.25)
    expected = np.zeros((6, 6, 3), dtype=np.uint8)
    expected[1:5, 1:5] = rgb[3:7, 4:8]
    np.testing.assert_array_equal(crop, expected)


def test_crop_view_box_at_frame_border_stays_centred() -> None:
    """An object touching the top-left corner is still centred in its square (outside the frame is black)."""
    rgb = _frame()
    mask = np.zeros((10, 12), dtype=bool)
    mask[0:2, 0:2] = True
    crop = crop_view(rgb, mask, size=4, margin=0.5)
    expected = np.zeros((4, 4, 3), dtype=np.uint8)
    expected[1:3, 1:3] = rgb[0:2, 0:2]
    np.testing.assert_array_equal(crop, expected)


def test_crop_view_resize_gives_requested_size() -> None:
    """A large mask is resized to the requested square side; a uniform object stays uniform."""
    rgb = np.full((100, 80, 3), 200, dtype=np.uint8)
    mask = np.zeros((100, 80), dtype=bool)
    mask[10:90, 0:80] = True
    crop = crop_view(rgb, mask, size=32, margin=0.0)
    assert crop.shape == (32, 32, 3) and crop.dtype == np.uint8
    assert np.all(crop[16, 4:28] == 200)


def test_crop_view_empty_mask_raises() -> None:
    """An all-false mask is refused with a message saying so."""
    with pytest.raises(InvalidViewError, match="mask is empty"):
        crop_view(_frame(), np.zeros((10, 12), dtype=bool), size=8)


@pytest.mark.parametrize(
    ("rgb", "mask", "field"),
    [
        (np.zeros((10, 12), dtype=np.uint8), np.ones((10, 12), dtype=bool), "rgb"),
        (np.zeros((10, 12, 3), dtype=np.float32), np.ones((10, 12), dtype=bool), "rgb"),
        (np.zeros((10, 12, 3), dtype=np.uint8), np.ones((10, 11), dtype=bool), "mask"),
    ],
)
def test_crop_view_bad_shapes_raise_naming_field(rgb: np.ndarray, mask: np.ndarray, field: str) -> None:
    """Wrong shape or dtype is refused with the offending field named."""
    with pytest.raises(InvalidViewError, match=field):
        crop_view(rgb, mask, size=8)


def test_normalize_uses_channel_statistics_and_chw_layout() -> None:
    """normalize turns (n, s, s, 3) uint8 into (n, 3, s, s) float32 with (x/255 - mean) / std per channel."""
    crops = np.zeros((2, 4, 4, 3), dtype=np.uint8)
    crops[..., 0] = 255
    x = normalize(crops, IMAGENET)
    assert x.shape == (2, 3, 4, 4) and x.dtype == np.float32
    np.testing.assert_allclose(x[0, 0, 0, 0], (1 - 0.485) / 0.229, rtol=1e-6)
    np.testing.assert_allclose(x[0, 2, 0, 0], (0 - 0.406) / 0.225, rtol=1e-6)


def test_preprocess_equals_crop_then_normalize() -> None:
    """preprocess is exactly crop_view followed by normalize (the path training caches in two steps)."""
    rgb = _frame()
    mask = np.zeros((10, 12), dtype=bool)
    mask[1:9, 2:7] = True
    expected = normalize(crop_view(rgb, mask, 16)[None], IMAGENET)[0]
    np.testing.assert_array_equal(preprocess(rgb, mask, size=16, norm=IMAGENET), expected)

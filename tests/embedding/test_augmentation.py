"""Training augmentation: horizontal flip then rotation in +-max degrees, torch only, seeded."""

from __future__ import annotations

import torch

from matcher.embedding.augmentation import augment


def test_augment_flip_only_mirrors_columns() -> None:
    """With flip probability 1 and no rotation the crop is mirrored left-right exactly."""
    x = torch.arange(2 * 3 * 4 * 4, dtype=torch.float32).reshape(2, 3, 4, 4)
    out = augment(x, torch.Generator().manual_seed(0), flip_probability=1.0, max_degrees=0.0)
    torch.testing.assert_close(out, x.flip(-1))


def test_augment_same_seed_gives_same_output() -> None:
    """Two runs with equally seeded generators give identical crops; another seed differs."""
    x = torch.rand(4, 3, 16, 16, generator=torch.Generator().manual_seed(1))
    a = augment(x, torch.Generator().manual_seed(5))
    b = augment(x, torch.Generator().manual_seed(5))
    c = augment(x, torch.Generator().manual_seed(6))
    torch.testing.assert_close(a, b)
    assert not torch.equal(a, c)


def test_augment_rotation_keeps_centre_and_blackens_corners() -> None:
    """Rotations keep the centre of a white crop white and on average uncover black (zero) corners."""
    x = torch.ones(8, 3, 33, 33)
    out = augment(x, torch.Generator().manual_seed(0), flip_probability=0.0, max_degrees=10.0)
    assert torch.all(out[:, :, 16, 16] > 0.99)
    assert float(out[:, :, 0, 0].mean()) < 0.9

"""Triplet training on a two-identity toy set: identities separate, runs are reproducible, bad data refused."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from PIL import Image

from matcher.embedding import (
    Checkpoint,
    Embedder,
    TrainConfig,
    TrainingDataError,
    View,
    load_crop_folders,
    reid_scores,
    train_model,
)

from .synthetic import shape_view

TINY = TrainConfig(
    input_size=64,
    embedding_dim=32,
    epochs=3,
    identities_per_batch=2,
    views_per_identity=4,
    seed=0,
    num_threads=1,
)


def _run(checkpoint: Checkpoint) -> dict[str, Any]:
    """The training summary of a trained checkpoint's model card."""
    assert checkpoint.card.training is not None
    return checkpoint.card.training


@pytest.fixture(scope="module")
def trained(toy_identities: dict[str, list[View]]) -> Checkpoint:
    """One tiny training run shared by the tests of this module."""
    return train_model(TINY, toy_identities, progress=False)


def test_train_model_toy_identities_separate(trained: Checkpoint) -> None:
    """Against the untrained epoch 0, within-identity distance shrinks and between-identity distance grows."""
    history = _run(trained)["history"]
    before = history[0]
    after = next(h for h in history if h["epoch"] == _run(trained)["selected_epoch"])
    assert after["epoch"] > 0
    assert after["val_within"] < before["val_within"]
    assert after["val_between"] > before["val_between"]


def test_train_model_toy_identities_reidentify_fresh_views(trained: Checkpoint) -> None:
    """On views never seen in training, the suggested threshold re-identifies both identities perfectly."""
    rng = np.random.default_rng(99)
    views = [shape_view(k, rng) for k in ("h", "v") for _ in range(4)]
    labels = ["h"] * 4 + ["v"] * 4
    emb = Embedder(trained).embed_views(views)
    scores = reid_scores(emb, labels, _run(trained)["suggested_threshold"])
    assert scores.f1 == 1.0


def test_train_model_model_card_describes_run(trained: Checkpoint) -> None:
    """The model card names backbone, size, dim, normalisation, data summary, seed and date."""
    card = trained.card
    assert (card.backbone, card.input_size, card.embedding_dim) == ("efficientnet-lite0", 64, 32)
    assert card.weights_origin.startswith("imagenet:") and card.seed == 0 and card.triplet_margin == 0.2
    assert _run(trained)["identities"] == 2
    assert _run(trained)["train_views"] + _run(trained)["val_views"] == 20
    assert _run(trained)["views_per_identity"] == {"h": [8, 2], "v": [8, 2]}
    assert card.created_at.endswith("+00:00")


def test_train_model_same_seed_gives_identical_weights(toy_identities: dict[str, list[View]]) -> None:
    """Two runs with the same config and seed give bit-identical weights; torch's global RNG is untouched."""
    config = TrainConfig(**{**TINY.__dict__, "epochs": 1})
    torch.manual_seed(123)
    expected_next = torch.rand(1)
    torch.manual_seed(123)
    a = train_model(config, toy_identities, progress=False)
    assert torch.equal(torch.rand(1), expected_next)
    b = train_model(config, toy_identities, progress=False)
    assert a.state_dict.keys() == b.state_dict.keys()
    assert all(torch.equal(a.state_dict[k], b.state_dict[k]) for k in a.state_dict)


def test_train_model_one_identity_raises(toy_identities: dict[str, list[View]]) -> None:
    """One identity has no negatives: training is refused with the counts in the message."""
    with pytest.raises(TrainingDataError, match="got 1 of 1 identities"):
        train_model(TINY, {"h": toy_identities["h"]}, progress=False)


def test_load_crop_folders_reads_alpha_sidecar_and_plain(tmp_path: Path) -> None:
    """Masks come from alpha, from a sibling _mask.png, or cover the whole image; identities sorted."""
    rgb = np.full((6, 5, 3), 100, dtype=np.uint8)
    mask = np.zeros((6, 5), dtype=bool)
    mask[1:3, 1:4] = True
    (tmp_path / "b").mkdir()
    (tmp_path / "a").mkdir()
    Image.fromarray(np.dstack([rgb, mask.astype(np.uint8) * 255])).save(tmp_path / "a" / "0.png")
    Image.fromarray(rgb).save(tmp_path / "a" / "1.png")
    Image.fromarray(mask.astype(np.uint8) * 255).save(tmp_path / "a" / "1_mask.png")
    Image.fromarray(rgb).save(tmp_path / "b" / "0.png")
    data = load_crop_folders(tmp_path)
    assert list(data) == ["a", "b"]
    assert len(data["a"]) == 2
    np.testing.assert_array_equal(data["a"][0][1], mask)
    np.testing.assert_array_equal(data["a"][1][1], mask)
    assert data["b"][0][1].all()


def test_train_config_bad_value_raises_naming_field() -> None:
    """A non-positive margin is refused with the field and value in the message."""
    with pytest.raises(ValueError, match="margin=0"):
        TrainConfig(margin=0)


def test_train_config_from_dict_unknown_key_raises_naming_it() -> None:
    """A config file with a misspelt option is refused with that option named; known keys build a config."""
    assert TrainConfig.from_dict({"epochs": 2, "margin": 0.3}) == TrainConfig(epochs=2, margin=0.3)
    with pytest.raises(ValueError, match="'epoch'"):
        TrainConfig.from_dict({"epoch": 2})


def test_train_model_one_validation_view_per_identity_scores_against_train(
    toy_identities: dict[str, list[View]],
) -> None:
    """With 5 views per identity (4 train / 1 val) validation still yields F1 and finite distances."""
    small = {k: v[:5] for k, v in toy_identities.items()}
    checkpoint = train_model(TrainConfig(**{**TINY.__dict__, "epochs": 1}), small, progress=False)
    run = _run(checkpoint)
    assert run["views_per_identity"] == {"h": [4, 1], "v": [4, 1]}
    for epoch in run["history"]:
        assert epoch["val_f1"] is not None
        assert np.isfinite(epoch["val_within"]) and np.isfinite(epoch["val_between"])
    json.dumps(checkpoint.card.to_dict(), allow_nan=False)

"""Checkpoints: save and load give identical embeddings; the model card is JSON; foreign files are refused."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from matcher.embedding import (
    Checkpoint,
    CheckpointError,
    Embedder,
    ModelCard,
    View,
    load_checkpoint,
    load_embedder,
    pretrained_checkpoint,
)


@pytest.fixture(scope="module")
def small_checkpoint() -> Checkpoint:
    """A lite0 checkpoint with a random 16-d head at 64 px (no training needed for a round trip)."""
    from matcher.embedding.backbones import build_backbone
    from matcher.embedding.model import EmbeddingNet

    torch.manual_seed(0)
    base = pretrained_checkpoint("efficientnet-lite0", input_size=64)
    model = EmbeddingNet(build_backbone("efficientnet-lite0"), 16)
    card = ModelCard(**{**base.card.__dict__, "embedding_dim": 16, "projection_head": True})
    return Checkpoint(card=card, state_dict=model.state_dict())


def test_checkpoint_round_trip_gives_identical_embeddings(
    small_checkpoint: Checkpoint, toy_identities: dict[str, list[View]], tmp_path: Path
) -> None:
    """Embeddings from the saved-and-loaded checkpoint equal the original's bit for bit."""
    views = toy_identities["h"][:3] + toy_identities["v"][:3]
    before = Embedder(small_checkpoint).embed_views(views)
    path = small_checkpoint.save(tmp_path / "model.pt")
    loaded = load_checkpoint(path)
    after = load_embedder(path).embed_views(views)
    np.testing.assert_array_equal(before, after)
    assert loaded.card == small_checkpoint.card
    assert loaded.model_id == small_checkpoint.model_id


def test_checkpoint_save_writes_json_model_card(small_checkpoint: Checkpoint, tmp_path: Path) -> None:
    """A <file>.json sidecar holds the model card, readable without torch."""
    path = small_checkpoint.save(tmp_path / "m.pt")
    card = json.loads((tmp_path / "m.pt.json").read_text())
    assert card["backbone"] == "efficientnet-lite0" and card["embedding_dim"] == 16
    assert card["normalization"]["std"] == pytest.approx([128 / 255] * 3)
    assert ModelCard.from_dict(card) == load_checkpoint(path).card


def test_load_checkpoint_foreign_file_raises(tmp_path: Path) -> None:
    """A plain state dict file is not a checkpoint: refused with the path in the message."""
    path = tmp_path / "other.pt"
    torch.save({"weight": torch.zeros(2)}, path)
    with pytest.raises(CheckpointError, match="not a react-sg embedding checkpoint"):
        load_checkpoint(path)


def test_load_checkpoint_missing_file_raises(tmp_path: Path) -> None:
    """A path that does not exist is refused with the path in the message."""
    with pytest.raises(CheckpointError, match="does not exist"):
        load_checkpoint(tmp_path / "nope.pt")

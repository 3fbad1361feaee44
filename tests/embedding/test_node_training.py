"""Node-level training on toy nodes: node medians separate, the backbone stays as shipped, runs reproduce."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
import torch

from matcher.embedding import (
    Checkpoint,
    Embedder,
    TrainConfig,
    TrainingDataError,
    View,
    node_training,
    pairwise_distances,
    pretrained_checkpoint,
    train_node_head,
)

from .synthetic import shape_view

TINY = TrainConfig(input_size=64, embedding_dim=32, epochs=3, seed=0, num_threads=1)


@pytest.fixture(scope="module")
def toy_nodes() -> dict[str, list[list[View]]]:
    """Two identities ("h", "v"), each three nodes of six views, seeded."""
    rng = np.random.default_rng(11)
    return {kind: [[shape_view(kind, rng) for _ in range(6)] for _ in range(3)] for kind in ("h", "v")}


@pytest.fixture(scope="module")
def trained(toy_nodes: dict[str, list[list[View]]]) -> Checkpoint:
    """One tiny node-level run shared by the tests of this module."""
    return train_node_head(TINY, toy_nodes, progress=False)


def _run(checkpoint: Checkpoint) -> dict[str, Any]:
    assert checkpoint.card.training is not None
    return checkpoint.card.training


def _fresh_margin(checkpoint: Checkpoint) -> float:
    """On nodes never seen in training: the closest pair of kinds minus the farthest pair of one kind."""
    rng = np.random.default_rng(99)
    nodes = [[shape_view(kind, rng) for _ in range(5)] for kind in ("h", "v") for _ in range(3)]
    kinds = np.array(["h"] * 3 + ["v"] * 3)
    d = pairwise_distances(Embedder(checkpoint).embed_nodes(nodes))
    same = kinds[:, None] == kinds[None, :]
    return float(d[~same].min() - d[same & ~np.eye(len(nodes), dtype=bool)].max())


def test_node_training_separates_fresh_nodes_further_than_the_initial_head(
    trained: Checkpoint, toy_nodes: dict[str, list[list[View]]]
) -> None:
    """Node medians of unseen nodes: kinds apart (margin > 0), and further apart than before training.

    The initial head is the same seeded run with learning switched off.
    """
    initial = train_node_head(TrainConfig(**{**TINY.__dict__, "learning_rate": 1e-12}), toy_nodes, progress=False)
    assert _fresh_margin(trained) > 0
    assert _fresh_margin(trained) > _fresh_margin(initial) + 0.1


def test_node_training_validation_beats_the_untrained_head(trained: Checkpoint) -> None:
    """Against epoch 0 (a random head), the gap between kinds and within a kind widens on held-out views."""
    history = _run(trained)["history"]
    selected = next(h for h in history if h["epoch"] == _run(trained)["selected_epoch"])
    assert selected["epoch"] > 0 and selected["val_f1"] == 1.0
    assert selected["val_between"] - selected["val_within"] > history[0]["val_between"] - history[0]["val_within"]


def test_node_training_keeps_the_backbone_and_describes_the_run(trained: Checkpoint) -> None:
    """Only the head trains: backbone weights equal the shipped ones; the card says node-level and counts."""
    shipped = pretrained_checkpoint("efficientnet-lite0", input_size=64).state_dict
    backbone = [k for k in trained.state_dict if k.startswith("backbone.")]
    assert backbone and all(torch.equal(trained.state_dict[k], shipped[k]) for k in backbone)
    run = _run(trained)
    assert run["objective"] == "node" and run["identities"] == 2 and run["nodes"] == 6
    assert run["train_views"] + run["val_views"] == 36 and run["val_views"] == 6  # one of six per node
    assert run["config"]["freeze_backbone"] is True
    assert trained.card.embedding_dim == 32 and trained.card.projection_head


def test_node_training_same_seed_gives_identical_heads(toy_nodes: dict[str, list[list[View]]]) -> None:
    """Two runs with one seed give bit-identical weights, and torch's global RNG is left as it was."""
    config = TrainConfig(**{**TINY.__dict__, "epochs": 1})
    torch.manual_seed(5)
    expected_next = torch.rand(1)
    torch.manual_seed(5)
    a = train_node_head(config, toy_nodes, progress=False)
    assert torch.equal(torch.rand(1), expected_next)
    b = train_node_head(config, toy_nodes, progress=False)
    assert all(torch.equal(a.state_dict[k], b.state_dict[k]) for k in a.state_dict)


def test_node_training_one_identity_raises(toy_nodes: dict[str, list[list[View]]]) -> None:
    """One identity has no negatives; nodes of a single view cannot be sampled as sets: both refused."""
    with pytest.raises(TrainingDataError, match="got 1 of 1"):
        train_node_head(TINY, {"h": toy_nodes["h"]}, progress=False)
    with pytest.raises(TrainingDataError, match="got 1 of 2"):
        train_node_head(TINY, {"h": toy_nodes["h"], "v": [[view] for view in toy_nodes["v"][0]]}, progress=False)


def test_node_training_samples_steps_when_there_are_more_nodes_than_a_step_holds(
    trained: Checkpoint, toy_nodes: dict[str, list[list[View]]], monkeypatch: pytest.MonkeyPatch
) -> None:
    """With fewer nodes a step than the data has, steps are weighted samples (another head than with every
    node a step), and training still separates the kinds."""
    monkeypatch.setattr(node_training, "NODES_PER_STEP", 3)
    sampled = train_node_head(TINY, toy_nodes, progress=False)
    assert not torch.equal(sampled.state_dict["head.weight"], trained.state_dict["head.weight"])
    assert _fresh_margin(sampled) > 0

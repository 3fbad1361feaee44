"""The miner and loss training uses agree with a brute-force semi-hard triplet reference."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import torch

from matcher.embedding.training import triplet_objectives


def _brute_force(emb: np.ndarray, labels: np.ndarray, margin: float) -> tuple[set[tuple[int, int, int]], float]:
    """Semi-hard triplets (0 < d_an - d_ap <= margin on unit vectors) and their mean non-zero hinge loss."""
    unit = emb / np.linalg.norm(emb, axis=1, keepdims=True)
    d = np.linalg.norm(unit[:, None] - unit[None, :], axis=2)
    triplets = set()
    for a, p, n in itertools.permutations(range(len(labels)), 3):
        if labels[a] == labels[p] and labels[a] != labels[n] and 0 < d[a, n] - d[a, p] <= margin:
            triplets.add((a, p, n))
    hinge = [max(d[a, p] - d[a, n] + margin, 0.0) for a, p, n in triplets]
    nonzero = [h for h in hinge if h > 0]
    return triplets, float(np.mean(nonzero)) if nonzero else 0.0


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_miner_and_loss_random_embeddings_match_brute_force(seed: int) -> None:
    """On seeded random embeddings the mined triplets and the loss equal the hand computation."""
    rng = np.random.default_rng(seed)
    emb = rng.normal(size=(9, 4))
    labels = np.array([0, 0, 0, 1, 1, 1, 2, 2, 2])
    margin = 0.3
    miner, loss_fn = triplet_objectives(margin)
    t_emb = torch.from_numpy(emb)
    t_lab = torch.from_numpy(labels)
    mined = miner(t_emb, t_lab)
    got = set(zip(*(t.tolist() for t in mined), strict=True))
    expected, expected_loss = _brute_force(emb, labels, margin)
    assert got == expected
    assert len(expected) > 0, "seed gives no semi-hard triplet: the test would prove nothing"
    assert float(loss_fn(t_emb, t_lab, mined)) == pytest.approx(expected_loss, rel=1e-6, abs=1e-9)


def test_miner_separated_identities_mines_nothing() -> None:
    """Identities further apart than the margin give no semi-hard triplet and zero loss."""
    emb = torch.tensor([[1.0, 0.0], [0.99, 0.01], [0.0, 1.0], [0.01, 0.99]], dtype=torch.float64)
    labels = torch.tensor([0, 0, 1, 1])
    miner, loss_fn = triplet_objectives(0.2)
    mined = miner(emb, labels)
    assert len(mined[0]) == 0
    assert float(loss_fn(emb, labels, mined)) == 0.0

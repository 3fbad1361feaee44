"""Node-level triplet training: a projection head on a frozen backbone, taught on node embeddings.

Matching compares *nodes*, each the element-wise median of its views' embeddings, not single views. Views of
two kinds that differ only in a detail (a chair with and without armrests) look alike from most angles, so a
view-level loss spends itself on views it cannot tell apart, and identical objects seen from different places
end up further apart than the two kinds. Here the loss is on what matching uses: every step draws a random
subset of each node's views (a node seen briefly or at length), embeds them, takes the median, and mines
semi-hard triplets among those node embeddings, labelled by identity (object kind).

Identities -> nodes -> each node's views split 80/20 -> frozen backbone features of every view, once, plain
and ``augmented_copies`` times flipped and rotated (the paper's augmentation) -> per step: every node (or a
sample of NODES_PER_STEP, each identity equally likely) x 2 view subsets -> head -> L2 -> median -> semi-hard
miner + triplet loss (pytorch-metric-learning, both margins ``config.margin``) -> Adam. Validation each epoch
on the held-out views' node medians; the best epoch is kept and its threshold is the suggested γ.
Deterministic with ``config.seed``.

Only the head trains, so the backbone runs once per view: minutes on a CPU where full training takes hours.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from dataclasses import asdict, replace

import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from matcher.embedding.augmentation import augment
from matcher.embedding.backbones import build_backbone, get_backbone_spec
from matcher.embedding.checkpoint import Checkpoint
from matcher.embedding.errors import TrainingDataError
from matcher.embedding.evaluation import best_pair_threshold, pairwise_distances
from matcher.embedding.model import EmbeddingNet
from matcher.embedding.preprocessing import View, crop_view
from matcher.embedding.training import (
    EpochStats,
    TrainConfig,
    log_epoch,
    normalize_input,
    selection_key,
    to_input,
    torch_state,
    train_epoch,
    trained_card,
    triplet_objectives,
)

logger = logging.getLogger(__name__)

IdentityNodes = Mapping[str, Sequence[Sequence[View]]]
"""Identity name -> its nodes (physical objects seen in a session) -> each node's views."""

# Steps per epoch: an epoch is a fixed number of batches, since nodes (not views) are the samples.
STEPS_PER_EPOCH = 50
# Nodes per step. Semi-hard mining finds the pairs that matter (two kinds that differ in a detail) only when
# both are in the batch: on the replicas, steps of every node met the bar where 8 kinds x 4 nodes did not.
NODES_PER_STEP = 128
_MAX_VAL_LOSS_NODES = 192


def _features(
    model: EmbeddingNet, views: Sequence[View], config: TrainConfig, gen: torch.Generator, progress: bool
) -> torch.Tensor:
    """Backbone features (n, 1 + augmented_copies, f) of ``views``: copy 0 plain, the others augmented."""
    spec = get_backbone_spec(config.backbone)
    mean = torch.tensor(spec.normalization.mean).reshape(1, 3, 1, 1)
    std = torch.tensor(spec.normalization.std).reshape(1, 3, 1, 1)
    copies = 1 + config.augmented_copies
    out = torch.empty(len(views), copies, spec.feature_dim)
    model.backbone.eval()
    with (
        torch.inference_mode(),
        tqdm(
            total=len(views) * copies, desc="backbone features", unit="view", disable=not progress, leave=False
        ) as bar,
    ):
        for start in range(0, len(views), 32):
            chunk = views[start : start + 32]
            crops = np.stack([crop_view(rgb, mask, config.input_size, config.crop_margin) for rgb, mask in chunk])
            x = to_input(torch.from_numpy(crops))
            for copy in range(copies):
                shown = (
                    x
                    if copy == 0
                    else augment(
                        x, gen, flip_probability=config.flip_probability, max_degrees=config.max_rotation_degrees
                    )
                )
                out[start : start + len(chunk), copy] = model.backbone(normalize_input(shown, mean, std))
                bar.update(len(chunk))
    return out


def _node_embedding(head: nn.Module, features: torch.Tensor) -> torch.Tensor:
    """The node embedding inference computes: median of the L2-normalised view embeddings."""
    return nn.functional.normalize(head(features), dim=1).median(dim=0).values


def train_node_head(config: TrainConfig, data: IdentityNodes, *, progress: bool = True) -> Checkpoint:
    """Train a projection head on node embeddings (see the module docstring); the backbone stays frozen.

    Uses ``config``'s backbone, sizes, margin, epochs (of :data:`STEPS_PER_EPOCH` steps), learning rate,
    ``val_fraction`` (of each node's views), augmentation and seed; not its batch shape (see
    :data:`NODES_PER_STEP`). Raises TrainingDataError with fewer than two identities that have a
    node of at least two views.
    """
    config = replace(config, freeze_backbone=True)
    nodes: list[tuple[int, list[View]]] = []
    names = sorted(name for name, groups in data.items() if any(len(views) >= 2 for views in groups))
    if len(names) < 2:
        raise TrainingDataError(
            f"node-level training needs >= 2 identities with a node of >= 2 views, got {len(names)} of {len(data)}"
        )
    for label, name in enumerate(names):
        nodes += [(label, list(views)) for views in data[name] if len(views) >= 2]
    rng = np.random.default_rng(config.seed)
    # 80/20 of each node's views; at least two stay in train so each node can be sampled as a set.
    split: list[tuple[np.ndarray, np.ndarray]] = []
    for _, views in nodes:
        order = rng.permutation(len(views))
        n_val = max(0, min(round(len(views) * config.val_fraction), len(views) - 2))
        split.append((order[n_val:], order[:n_val]))
    labels = np.array([label for label, _ in nodes])

    with torch_state(config.seed, config.num_threads):
        gen = torch.Generator().manual_seed(config.seed)
        backbone = build_backbone(config.backbone, weights=config.backbone_weights, pretrained=config.pretrained)
        model = EmbeddingNet(backbone, config.embedding_dim)
        for p in model.backbone.parameters():
            p.requires_grad_(False)
        all_views = [view for _, views in nodes for view in views]
        logger.info(
            "node-level training of a %d-d head on %s at %d px: %d identities, %d nodes, %d views",
            config.embedding_dim,
            config.backbone,
            config.input_size,
            len(names),
            len(nodes),
            len(all_views),
        )
        features = _features(model, all_views, config, gen, progress)
        bounds = np.cumsum([0, *(len(views) for _, views in nodes)])
        per_node = [features[bounds[i] : bounds[i + 1]] for i in range(len(nodes))]
        device = torch.device(config.device)
        head = model.head.to(device)
        optimizer = torch.optim.Adam(head.parameters(), lr=config.learning_rate)
        miner, loss_fn = triplet_objectives(config.margin)
        val_nodes = [i for i, (_, val) in enumerate(split) if len(val)]

        def validated(stats: EpochStats) -> EpochStats:
            if len(val_nodes) < 2:
                return stats
            with torch.inference_mode():
                emb = torch.stack([_node_embedding(head, per_node[i][split[i][1], 0].to(device)) for i in val_nodes])
            val_labels = labels[val_nodes]
            d = pairwise_distances(emb.cpu().numpy())
            iu = np.triu_indices(len(val_nodes), k=1)
            dist, same = d[iu], val_labels[iu[0]] == val_labels[iu[1]]
            within = float(dist[same].mean()) if same.any() else None
            between = float(dist[~same].mean()) if (~same).any() else None
            # The all-triplet loss builds an n^3 index set: over a fixed sample beyond _MAX_VAL_LOSS_NODES nodes.
            keep = np.arange(len(val_nodes))
            if len(keep) > _MAX_VAL_LOSS_NODES:
                keep = np.sort(np.random.default_rng(0).choice(len(keep), _MAX_VAL_LOSS_NODES, replace=False))
            v_loss = float(loss_fn(emb.cpu()[torch.from_numpy(keep)], torch.from_numpy(val_labels[keep])))
            best = best_pair_threshold(dist, same, len(val_nodes)) if same.any() else None
            return replace(
                stats,
                val_loss=v_loss,
                val_within=within,
                val_between=between,
                val_f1=None if best is None else best.f1,
                val_threshold=None if best is None else best.threshold,
            )

        # A step holds every node while there are at most NODES_PER_STEP; beyond that, a sample weighted so
        # that each identity is as likely as any other (a kind seen once still meets the 25 copies of another).
        identity_size = np.bincount(labels)
        weights = 1.0 / identity_size[labels]
        weights /= weights.sum()

        def batch() -> tuple[torch.Tensor, torch.Tensor]:
            picked = (
                np.arange(len(nodes))
                if len(nodes) <= NODES_PER_STEP
                else rng.choice(len(nodes), size=NODES_PER_STEP, replace=False, p=weights)
            )
            embs, batch_labels = [], []
            for i in picked:
                train_idx = split[i][0]
                for _ in range(2):  # two subsets per node: a positive pair even for a kind seen once
                    size = int(rng.integers(max(1, len(train_idx) // 3), len(train_idx) + 1))
                    views = rng.choice(train_idx, size=size, replace=False)
                    copies = rng.integers(0, features.shape[1], size=size)
                    x = per_node[i][torch.from_numpy(views), torch.from_numpy(copies)].to(device)
                    embs.append(_node_embedding(head, x))
                    batch_labels.append(int(labels[i]))
            return torch.stack(embs), torch.tensor(batch_labels, device=device)

        selected = validated(EpochStats(0, 0.0, 0.0, None, None, None, None, None))
        history: list[EpochStats] = [selected]
        best_head = {k: v.detach().cpu().clone() for k, v in head.state_dict().items()}
        for epoch in range(1, config.epochs + 1):
            head.train()
            train_loss, mean_triplets = train_epoch(
                (batch() for _ in range(STEPS_PER_EPOCH)),
                STEPS_PER_EPOCH,
                miner,
                loss_fn,
                optimizer,
                desc=f"epoch {epoch}/{config.epochs}",
                progress=progress,
            )
            stats = validated(EpochStats(epoch, train_loss, mean_triplets, None, None, None, None, None))
            history.append(stats)
            log_epoch(stats, config.epochs)
            if selection_key(stats) > selection_key(selected):
                selected = stats
                best_head = {k: v.detach().cpu().clone() for k, v in head.state_dict().items()}

    state = {k: v.detach().cpu().clone() for k, v in model.state_dict().items()}
    state.update({f"head.{k}": v for k, v in best_head.items()})
    card = trained_card(
        config,
        {
            "objective": "node",
            "source": "memory",
            "identities": len(names),
            "nodes": len(nodes),
            "train_views": int(sum(len(t) for t, _ in split)),
            "val_views": int(sum(len(v) for _, v in split)),
            "nodes_per_identity": {name: int(np.count_nonzero(labels == i)) for i, name in enumerate(names)},
            "config": asdict(config),
            "selected_epoch": selected.epoch,
            "suggested_threshold": selected.val_threshold,
            "history": [asdict(s) for s in history],
        },
    )
    return Checkpoint(card=card, state_dict=state)

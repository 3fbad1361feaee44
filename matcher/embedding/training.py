"""Triplet training of the embedding model, as in the paper.

Identities -> 80/20 split per identity -> P identities x K views per batch -> horizontal flip + rotation in
+-10 deg -> network -> online semi-hard mining and triplet margin loss (pytorch-metric-learning, both margins
set explicitly) -> Adam, lr 1e-3. Validation after every epoch; the epoch with the best validation F1 is kept.

Distances in the miner and the loss are Euclidean between L2-normalised embeddings (the library's default,
made explicit here), which is why inference normalises too: the margin and the learned gamma are on the
[0, 2] scale of unit vectors.

Deterministic: the seed drives the split, batch order, augmentation and head initialisation; torch's global
RNG is restored afterwards. Bit-identical reruns need the same machine and the same thread count (float sums
are ordered per thread).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import asdict, dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray
from torch import nn
from tqdm import tqdm

from matcher.embedding.augmentation import augment
from matcher.embedding.backbones import (
    DEFAULT_BACKBONE,
    DEFAULT_INPUT_SIZE,
    build_backbone,
    get_backbone_spec,
)
from matcher.embedding.checkpoint import Checkpoint, ModelCard
from matcher.embedding.data import IdentityViews, load_crop_folders, split_identities
from matcher.embedding.errors import TrainingDataError
from matcher.embedding.evaluation import best_pair_threshold, pairwise_distances
from matcher.embedding.model import EmbeddingNet
from matcher.embedding.preprocessing import DEFAULT_MARGIN, View, crop_view

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class TrainConfig:
    """Everything that decides a training run. Defaults follow the paper where it says, else are explained.

    ``margin`` is used for both the semi-hard miner and the loss, on unit-vector distances. A batch holds
    ``identities_per_batch`` identities x ``views_per_identity`` views so every anchor has positives and
    negatives to mine. ``freeze_bn_stats`` keeps the pretrained BatchNorm statistics (small identity-grouped
    batches make batch statistics noisy); BN's affine parameters still train. ``backbone_weights`` is a
    lukemelas-layout .pth to start from instead of the shipped weights (the way to get an ImageNet B2).
    """

    backbone: str = DEFAULT_BACKBONE
    input_size: int = DEFAULT_INPUT_SIZE
    # 128 floats per view keeps a million stored view embeddings at 512 MB in pgvector, 10x under 1280-d.
    embedding_dim: int = 128
    margin: float = 0.2
    epochs: int = 10
    learning_rate: float = 1e-3
    identities_per_batch: int = 8
    views_per_identity: int = 4
    val_fraction: float = 0.2
    crop_margin: float = DEFAULT_MARGIN
    flip_probability: float = 0.5
    max_rotation_degrees: float = 10.0
    # Node-level training (node_training.py) embeds each view once plain and this many times augmented.
    augmented_copies: int = 2
    freeze_backbone: bool = False
    freeze_bn_stats: bool = True
    pretrained: bool = True
    backbone_weights: str | None = None
    seed: int = 0
    num_threads: int | None = None
    # "cpu" or a torch device string such as "cuda:0"; only CPU is exercised by the tests.
    device: str = "cpu"

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> TrainConfig:
        """A config from a mapping (e.g. a parsed YAML/JSON file); unknown keys are refused by name."""
        unknown = sorted(set(values) - set(cls.__dataclass_fields__))
        if unknown:
            raise ValueError(f"unknown training options {unknown}; known: {sorted(cls.__dataclass_fields__)}")
        return cls(**values)

    def __post_init__(self) -> None:
        get_backbone_spec(self.backbone)
        positive = {
            "input_size": self.input_size,
            "embedding_dim": self.embedding_dim,
            "epochs": self.epochs,
            "identities_per_batch": self.identities_per_batch,
            "margin": self.margin,
            "learning_rate": self.learning_rate,
        }
        for name, value in positive.items():
            if not value > 0:
                raise ValueError(f"{name} must be > 0, got {name}={value}")
        if self.augmented_copies < 0:
            raise ValueError(f"augmented_copies must be >= 0, got augmented_copies={self.augmented_copies}")
        if self.views_per_identity < 2:
            raise ValueError(f"views_per_identity must be >= 2, got views_per_identity={self.views_per_identity}")
        if not 0 <= self.val_fraction < 1:
            raise ValueError(f"val_fraction must be in [0, 1), got val_fraction={self.val_fraction}")
        if self.num_threads is not None and self.num_threads < 1:
            raise ValueError(f"num_threads must be >= 1, got num_threads={self.num_threads}")
        try:
            torch.device(self.device)
        except RuntimeError:
            raise ValueError(f"device must be a torch device string, got device={self.device!r}") from None


@dataclass(frozen=True)
class EpochStats:
    """One epoch: mean train loss over batches with mined triplets, and validation figures (None if no val).

    ``val_within`` / ``val_between`` are mean distances between views of the same / different identities;
    training should shrink the first and grow the second. ``val_f1`` is the view-pair F1 at the best
    threshold ``val_threshold``.
    """

    epoch: int
    train_loss: float
    mean_triplets: float
    val_loss: float | None
    val_within: float | None
    val_between: float | None
    val_f1: float | None
    val_threshold: float | None


@contextmanager
def torch_state(seed: int, num_threads: int | None) -> Iterator[None]:
    # Training must not leak a seed or a thread count into the caller's process.
    previous_threads = torch.get_num_threads()
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        if num_threads is not None:
            torch.set_num_threads(num_threads)
        try:
            yield
        finally:
            torch.set_num_threads(previous_threads)


def _cache(
    views: Mapping[str, Sequence[View]], names: Sequence[str], config: TrainConfig
) -> tuple[torch.Tensor, NDArray[np.int64]]:
    crops: list[NDArray[np.uint8]] = []
    labels: list[int] = []
    for label, name in enumerate(names):
        for rgb, mask in views.get(name, ()):
            crops.append(crop_view(rgb, mask, config.input_size, config.crop_margin))
            labels.append(label)
    s = config.input_size
    stacked = np.stack(crops) if crops else np.empty((0, s, s, 3), dtype=np.uint8)
    return torch.from_numpy(stacked), np.asarray(labels, dtype=np.int64)


def _batches(labels: NDArray[np.int64], config: TrainConfig, rng: np.random.Generator) -> list[NDArray[np.int64]]:
    """P x K batches covering about one pass over the data; each identity's views are drawn without
    replacement until its pool is used up, then reshuffled."""
    ids = np.unique(labels)
    pools = {int(c): list(rng.permutation(np.flatnonzero(labels == c))) for c in ids}
    per_batch = min(config.identities_per_batch, len(ids)) * config.views_per_identity
    out: list[NDArray[np.int64]] = []
    for _ in range(max(1, math.ceil(len(labels) / per_batch))):
        chosen = rng.choice(ids, size=min(config.identities_per_batch, len(ids)), replace=False)
        batch: list[int] = []
        for c in chosen:
            pool = pools[int(c)]
            take = min(config.views_per_identity, int(np.count_nonzero(labels == c)))
            while len(pool) < take:
                pool.extend(rng.permutation(np.flatnonzero(labels == c)))
            batch += [int(i) for i in pool[:take]]
            del pool[:take]
        out.append(np.asarray(batch, dtype=np.int64))
    return out


def to_input(crops: torch.Tensor) -> torch.Tensor:
    """uint8 crops (n, s, s, 3) as float pixels (n, 3, s, s) in [0, 1], what augmentation works on."""
    return crops.permute(0, 3, 1, 2).to(torch.float32) / 255.0


def normalize_input(x: torch.Tensor, mean: torch.Tensor, std: torch.Tensor) -> torch.Tensor:
    """Pixels in [0, 1] normalised with the backbone's per-channel ``mean`` and ``std`` (1, 3, 1, 1)."""
    return (x - mean) / std


def _set_train_mode(model: EmbeddingNet, config: TrainConfig) -> None:
    model.train()
    if config.freeze_backbone:
        model.backbone.eval()
    elif config.freeze_bn_stats:
        for m in model.modules():
            if isinstance(m, nn.BatchNorm2d):
                m.eval()


def _embed_eval(model: EmbeddingNet, crops: torch.Tensor, mean: torch.Tensor, std: torch.Tensor) -> torch.Tensor:
    model.eval()
    out = []
    with torch.inference_mode():
        for start in range(0, len(crops), 32):
            x = normalize_input(to_input(crops[start : start + 32]).to(mean.device), mean, std)
            out.append(nn.functional.normalize(model(x), dim=1).cpu())
    return torch.cat(out) if out else torch.empty(0, model.embedding_dim)


# The all-triplet validation loss builds an n^3 index set; beyond this many views it uses a fixed subsample.
_MAX_VAL_LOSS_VIEWS = 192


def _validate(
    emb: torch.Tensor, labels: NDArray[np.int64], n_val: int, loss_all: Any
) -> tuple[float, float | None, float | None, float | None, float | None]:
    """Validation figures over the pairs that involve a validation view.

    Rows ``[:n_val]`` are validation views; any rows after them are (unaugmented) training views that act
    as a gallery, for when the validation views alone hold no same-identity pair. Figures without a pair to
    measure them are None.
    """
    keep = np.arange(len(labels))
    if len(keep) > _MAX_VAL_LOSS_VIEWS:
        keep = np.sort(np.random.default_rng(0).choice(len(keep), _MAX_VAL_LOSS_VIEWS, replace=False))
    val_loss = float(loss_all(emb[torch.from_numpy(keep)], torch.from_numpy(labels[keep])))
    d = pairwise_distances(emb.numpy())
    iu = np.triu_indices(len(labels), k=1)
    counted = iu[0] < n_val  # i < j, so the pair holds a validation view exactly when i does
    dist = d[iu][counted]
    same = (labels[iu[0]] == labels[iu[1]])[counted]
    within = float(dist[same].mean()) if same.any() else None
    between = float(dist[~same].mean()) if (~same).any() else None
    if not same.any():
        return val_loss, within, between, None, None
    best = best_pair_threshold(dist, same, len(labels))
    return val_loss, within, between, best.f1, best.threshold


def triplet_objectives(margin: float) -> tuple[Any, Any]:
    """The semi-hard miner and the triplet loss training uses, both with ``margin``, on unit-vector distances.

    Returned as (miner, loss), pytorch-metric-learning objects: ``miner(emb, labels)`` gives the triplets
    (anchor, positive, negative index tensors) with ``0 < d_an - d_ap <= margin``; ``loss(emb, labels,
    triplets)`` averages ``relu(d_ap - d_an + margin)`` over the triplets whose loss is non-zero.
    """
    from pytorch_metric_learning import distances, losses, miners

    distance = distances.LpDistance(normalize_embeddings=True, p=2, power=1)
    miner = miners.TripletMarginMiner(margin=margin, type_of_triplets="semihard", distance=distance)
    return miner, losses.TripletMarginLoss(margin=margin, distance=distance)


def selection_key(stats: EpochStats) -> tuple[float, float, float]:
    if stats.val_f1 is None or stats.val_loss is None:
        return (0.0, 0.0, stats.epoch)  # no usable validation: later epochs win
    # F1 first; the all-triplet loss and then the gap between identities separate runs that are all at F1 1.
    gap = (stats.val_between or 0.0) - (stats.val_within or 0.0)
    return (stats.val_f1, -stats.val_loss, gap)


def weights_origin(config: TrainConfig) -> str:
    """Where a trained model's backbone weights came from, for its card."""
    if config.backbone_weights is not None:
        return f"file:{Path(config.backbone_weights).name}"
    shipped = get_backbone_spec(config.backbone).shipped_weights
    if config.pretrained and shipped is not None:
        return f"imagenet:{shipped().name}"
    return "random"


def triplet_step(
    emb: torch.Tensor, labels: torch.Tensor, miner: Any, loss_fn: Any, optimizer: Any
) -> tuple[int, float | None]:
    """One optimiser step on a batch's semi-hard triplets: (triplets mined, loss, or None when there were none)."""
    triplets = miner(emb, labels)
    if len(triplets[0]) == 0:
        return 0, None  # every triplet already satisfies the margin or is hard: nothing semi-hard to learn
    loss = loss_fn(emb, labels, triplets)
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    optimizer.step()
    return len(triplets[0]), float(loss.detach())


def train_epoch(
    batches: Iterator[tuple[torch.Tensor, torch.Tensor]],
    steps: int,
    miner: Any,
    loss_fn: Any,
    optimizer: Any,
    *,
    desc: str,
    progress: bool,
) -> tuple[float, float]:
    """One epoch of :func:`triplet_step` over ``steps`` (embeddings, labels) batches, with a progress bar.

    Returns the mean loss over the steps that had triplets (0 if none had) and the mean triplets mined.
    """
    losses_seen: list[float] = []
    triplets_seen: list[int] = []
    bar = tqdm(batches, total=steps, desc=desc, disable=not progress, leave=False)
    for emb, labels in bar:
        mined, loss = triplet_step(emb, labels, miner, loss_fn, optimizer)
        triplets_seen.append(mined)
        if loss is not None:
            losses_seen.append(loss)
            bar.set_postfix(loss=f"{loss:.4f}", triplets=mined)
    bar.close()
    train_loss = float(np.mean(losses_seen)) if losses_seen else 0.0
    return train_loss, float(np.mean(triplets_seen)) if triplets_seen else 0.0


def _figure(value: float | None) -> str:
    return "-" if value is None else f"{value:.4f}"


def log_epoch(stats: EpochStats, epochs: int) -> None:
    """One line per epoch: train loss and the validation figures (or that there is no validation split)."""
    if stats.val_loss is None:
        logger.info("epoch %d/%d: train loss %.4f (no validation split)", stats.epoch, epochs, stats.train_loss)
        return
    logger.info(
        "epoch %d/%d: train loss %.4f, val loss %.4f, within %s, between %s, F1 %s",
        stats.epoch,
        epochs,
        stats.train_loss,
        stats.val_loss,
        _figure(stats.val_within),
        _figure(stats.val_between),
        _figure(stats.val_f1),
    )


def trained_card(config: TrainConfig, training: dict[str, Any]) -> ModelCard:
    """The model card of a model trained with ``config``; ``training`` summarises the run and its data."""
    return ModelCard(
        backbone=config.backbone,
        input_size=config.input_size,
        embedding_dim=config.embedding_dim,
        projection_head=True,
        normalization=get_backbone_spec(config.backbone).normalization,
        l2_normalize=True,
        crop_margin=config.crop_margin,
        weights_origin=weights_origin(config),
        created_at=datetime.now(UTC).isoformat(timespec="seconds"),
        seed=config.seed,
        triplet_margin=config.margin,
        training=training,
    )


def train_model(config: TrainConfig, data: IdentityViews | Path | str, *, progress: bool = True) -> Checkpoint:
    """Train an embedding model on identity-grouped views; returns the best-validation checkpoint.

    ``data`` maps identity name -> views (RGB (H, W, 3) uint8, mask (H, W) bool), or is a folder of identity
    sub-folders (see :func:`~matcher.embedding.data.load_crop_folders`). ``progress`` shows a tqdm bar with
    the running loss on stderr. Raises TrainingDataError when there are fewer than two identities with at
    least two views each.
    """
    source = "memory"
    if isinstance(data, (str, Path)):
        source = str(data)
        data = load_crop_folders(data)
    usable = sorted(name for name, views in data.items() if len(views) >= 2)
    if len(usable) < 2:
        raise TrainingDataError(
            f"training needs >= 2 identities with >= 2 views each, got {len(usable)} of {len(data)} identities"
        )
    rng = np.random.default_rng(config.seed)
    train_views, val_views = split_identities({k: data[k] for k in usable}, config.val_fraction, rng)
    spec = get_backbone_spec(config.backbone)

    with torch_state(config.seed, config.num_threads):
        gen = torch.Generator().manual_seed(config.seed)
        train_x, train_y = _cache(train_views, usable, config)
        val_x, val_y = _cache(val_views, usable, config)
        logger.info(
            "training %s at %d px: %d identities, %d train / %d val views",
            config.backbone,
            config.input_size,
            len(usable),
            len(train_y),
            len(val_y),
        )
        backbone = build_backbone(config.backbone, weights=config.backbone_weights, pretrained=config.pretrained)
        device = torch.device(config.device)
        model = EmbeddingNet(backbone, config.embedding_dim).to(device)
        if config.freeze_backbone:
            for p in model.backbone.parameters():
                p.requires_grad_(False)
        params = [p for p in model.parameters() if p.requires_grad]
        optimizer = torch.optim.Adam(params, lr=config.learning_rate)
        miner, loss_fn = triplet_objectives(config.margin)
        mean = torch.tensor(spec.normalization.mean, device=device).reshape(1, 3, 1, 1)
        std = torch.tensor(spec.normalization.std, device=device).reshape(1, 3, 1, 1)

        # Small identities leave one validation view each (5 views split 4/1): then validation views are
        # scored as queries against the training views, or there would be no same-identity pair to measure.
        val_has_pairs = len(val_y) > len(np.unique(val_y))
        eval_x = val_x if val_has_pairs else torch.cat([val_x, train_x])
        eval_y = val_y if val_has_pairs else np.concatenate([val_y, train_y])

        def validated(stats: EpochStats) -> EpochStats:
            if len(val_y) == 0:
                return stats
            # Validation loss over all triplets (not mined): mining would make it 0 once nothing is semi-hard.
            v_loss, within, between, f1, thr = _validate(
                _embed_eval(model, eval_x, mean, std), eval_y, len(val_y), loss_fn
            )
            return EpochStats(stats.epoch, stats.train_loss, stats.mean_triplets, v_loss, within, between, f1, thr)

        def view_batches(batches: list[NDArray[np.int64]]) -> Iterator[tuple[torch.Tensor, torch.Tensor]]:
            for idx in batches:
                # Augmented on the CPU with the seeded generator, whatever the device: same crops everywhere.
                x = augment(
                    to_input(train_x[torch.from_numpy(idx)]),
                    gen,
                    flip_probability=config.flip_probability,
                    max_degrees=config.max_rotation_degrees,
                ).to(device)
                yield model(normalize_input(x, mean, std)), torch.from_numpy(train_y[idx]).to(device)

        # Epoch 0 is the untrained model: the baseline the run must beat, and kept if training only hurts.
        selected = validated(EpochStats(0, 0.0, 0.0, None, None, None, None, None))
        history: list[EpochStats] = [selected]
        best_state = {k: v.detach().cpu().clone() for k, v in model.state_dict().items()}
        for epoch in range(1, config.epochs + 1):
            _set_train_mode(model, config)
            batches = _batches(train_y, config, rng)
            train_loss, mean_triplets = train_epoch(
                view_batches(batches),
                len(batches),
                miner,
                loss_fn,
                optimizer,
                desc=f"epoch {epoch}/{config.epochs}",
                progress=progress,
            )
            stats = validated(EpochStats(epoch, train_loss, mean_triplets, None, None, None, None, None))
            history.append(stats)
            log_epoch(stats, config.epochs)
            # Keep the best validation epoch (see selection_key); without validation, the last epoch.
            if selection_key(stats) > selection_key(selected):
                selected = stats
                best_state = {k: v.detach().cpu().clone() for k, v in model.state_dict().items()}

    card = trained_card(
        config,
        {
            "source": source,
            "identities": len(usable),
            "train_views": len(train_y),
            "val_views": len(val_y),
            "views_per_identity": {n: [len(train_views.get(n, [])), len(val_views.get(n, []))] for n in usable},
            "config": asdict(config),
            "selected_epoch": selected.epoch,
            "suggested_threshold": selected.val_threshold,
            "history": [asdict(s) for s in history],
        },
    )
    return Checkpoint(card=card, state_dict=best_state)

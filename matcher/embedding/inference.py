"""Inference: batched view embeddings and node embeddings (element-wise median of a node's views).

The scale of ``V``: with ``l2_normalize`` (the default, and what the triplet loss trains for) every view
embedding has unit length, so the distance between two view embeddings is the chord ``sqrt(2 - 2 cos)`` in
[0, 2]. A node embedding is the element-wise median of unit vectors: its length is at most 1 and close to 1
when the views agree, so node distances ``V`` also lie in [0, 2] and a visual threshold ``gamma`` belongs in
that range (the paper's 0...5 sweep was on unnormalised embeddings). A trained model's triplet margin ``m``
gives the scale to start from: same-kind pairs sit about ``m`` closer than different-kind ones.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Sequence
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import torch
from numpy.typing import NDArray

from matcher.embedding.backbones import (
    BACKBONES,
    DEFAULT_INPUT_SIZE,
    build_backbone,
    get_backbone_spec,
)
from matcher.embedding.checkpoint import Checkpoint, ModelCard, load_checkpoint
from matcher.embedding.errors import InvalidViewError
from matcher.embedding.model import EmbeddingNet, fold_batchnorm
from matcher.embedding.preprocessing import DEFAULT_MARGIN, View, crop_view, normalize

logger = logging.getLogger(__name__)

Float32Array = NDArray[np.float32]


def node_embedding(view_embeddings: Float32Array) -> Float32Array:
    """Element-wise median of a node's view embeddings (k, d) -> (d,); the paper's node embedding."""
    if view_embeddings.ndim != 2 or view_embeddings.shape[0] == 0:
        raise InvalidViewError(f"a node needs at least one view embedding, got shape={view_embeddings.shape}")
    return np.median(view_embeddings, axis=0).astype(np.float32)


class Embedder:
    """Turns views into embeddings with one model; batched, under ``torch.inference_mode``.

    ``num_threads`` sets torch's intra-op thread count, which is process-wide in torch: give it once, in the
    process that owns the model. ``fold_bn`` folds BatchNorm into the convolutions and ``channels_last``
    switches the memory layout; both only change speed (results agree to ~1e-5). ``device`` is a torch device
    string ("cpu", "cuda:0"); outputs always come back as CPU numpy arrays.
    """

    def __init__(
        self,
        checkpoint: Checkpoint,
        *,
        batch_size: int = 16,
        num_threads: int | None = None,
        l2_normalize: bool | None = None,
        fold_bn: bool = True,
        channels_last: bool = True,
        device: str = "cpu",
    ) -> None:
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got batch_size={batch_size}")
        if num_threads is not None:
            torch.set_num_threads(num_threads)
        # Only the card is kept: the network below holds the weights, a second copy would only cost memory.
        self.card: ModelCard = checkpoint.card
        self.batch_size = batch_size
        self.l2_normalize = self.card.l2_normalize if l2_normalize is None else l2_normalize
        model: EmbeddingNet = checkpoint.build_model()
        if fold_bn:
            model = fold_batchnorm(model)
        self._channels_last = channels_last
        if channels_last:
            # torch's stubs lack Module.to(memory_format=...), which exists and is documented.
            model = model.to(memory_format=torch.channels_last)  # type: ignore[call-overload]
        self._device = torch.device(device)
        self._model = model.to(self._device).eval()
        self.model_id = checkpoint.model_id

    @property
    def dim(self) -> int:
        """Embedding dimension d."""
        return self.card.embedding_dim

    @property
    def input_size(self) -> int:
        """Side of the square network input in pixels."""
        return self.card.input_size

    def crops(self, views: Sequence[View]) -> NDArray[np.uint8]:
        """Preprocessed uint8 crops (n, s, s, 3) of ``views``, as the network will see them."""
        s = self.card.input_size
        out = np.empty((len(views), s, s, 3), dtype=np.uint8)
        for i, (rgb, mask) in enumerate(views):
            out[i] = crop_view(rgb, mask, s, self.card.crop_margin)
        return out

    def embed_crops(self, crops: NDArray[np.uint8]) -> Float32Array:
        """Embeddings (n, d) float32 of preprocessed uint8 crops (n, s, s, 3)."""
        n = crops.shape[0]
        out = np.empty((n, self.dim), dtype=np.float32)
        with torch.inference_mode():
            for start in range(0, n, self.batch_size):
                x = torch.from_numpy(normalize(crops[start : start + self.batch_size], self.card.normalization))
                x = x.to(self._device)
                if self._channels_last:
                    x = x.contiguous(memory_format=torch.channels_last)
                y = self._model(x)
                if self.l2_normalize:
                    y = torch.nn.functional.normalize(y, dim=1)
                out[start : start + len(x)] = y.cpu().numpy()
        return out

    def embed_views(self, views: Sequence[View]) -> Float32Array:
        """Embeddings (n, d) float32 of ``views`` (each an RGB (H, W, 3) uint8 and a mask (H, W))."""
        return self.embed_crops(self.crops(views))

    def embed_nodes(self, nodes: Sequence[Sequence[View]]) -> Float32Array:
        """Node embeddings (m, d): all views embedded in one batched pass, then the median per node."""
        counts = [len(v) for v in nodes]
        if any(c == 0 for c in counts):
            raise InvalidViewError(f"node {counts.index(0)} has no views")
        flat = self.embed_views([view for node in nodes for view in node])
        bounds = np.cumsum([0, *counts])
        out = np.empty((len(nodes), self.dim), dtype=np.float32)
        for i in range(len(nodes)):
            out[i] = node_embedding(flat[bounds[i] : bounds[i + 1]])
        return out

    def views_per_second(self, views: Sequence[View]) -> float:
        """Throughput of :meth:`embed_views` on ``views`` including preprocessing; one timed pass."""
        t0 = time.perf_counter()
        self.embed_views(views)
        return len(views) / max(time.perf_counter() - t0, 1e-9)


def pretrained_checkpoint(
    backbone: str, *, input_size: int = DEFAULT_INPUT_SIZE, weights: Path | str | None = None
) -> Checkpoint:
    """The ImageNet-only model of ``backbone``: pooled backbone features as the embedding, no head.

    Keeps distinct kinds of objects apart before any scene-specific training. ``weights`` replaces the
    shipped weights (required for a meaningful efficientnet-b2, which ships none).
    """
    spec = get_backbone_spec(backbone)
    model = EmbeddingNet(build_backbone(backbone, weights=weights), None)
    if weights is not None:
        origin = f"file:{Path(weights).name}"
    elif spec.shipped_weights is not None:
        origin = f"imagenet:{spec.shipped_weights().name}"
    else:
        origin = "random"
        logger.warning("backbone %s has no shipped weights: its embeddings are random features", backbone)
    card = ModelCard(
        backbone=backbone,
        input_size=input_size,
        embedding_dim=spec.feature_dim,
        projection_head=False,
        normalization=spec.normalization,
        l2_normalize=True,
        crop_margin=DEFAULT_MARGIN,
        weights_origin=origin,
        created_at=datetime.now(UTC).isoformat(timespec="seconds"),
    )
    return Checkpoint(card=card, state_dict=model.state_dict())


def load_embedder(
    path_or_name: Path | str,
    *,
    input_size: int | None = None,
    batch_size: int = 16,
    num_threads: int | None = None,
    l2_normalize: bool | None = None,
    device: str = "cpu",
) -> Embedder:
    """An Embedder from a checkpoint file, or from a backbone name for its ImageNet-only model.

    ``input_size`` only applies to a backbone name (a checkpoint keeps the size it was trained at).
    """
    if isinstance(path_or_name, str) and path_or_name in BACKBONES:
        ckpt = pretrained_checkpoint(path_or_name, input_size=input_size or DEFAULT_INPUT_SIZE)
    else:
        ckpt = load_checkpoint(path_or_name)
        if input_size is not None and input_size != ckpt.card.input_size:
            raise ValueError(f"input_size={input_size} differs from the checkpoint's input_size={ckpt.card.input_size}")
    return Embedder(ckpt, batch_size=batch_size, num_threads=num_threads, l2_normalize=l2_normalize, device=device)

"""Checkpoints: the embedding network's state dict plus a JSON-able model card, in one ``torch.save`` file.

The file is a plain dict of tensors, strings and numbers so it loads with ``torch.load(weights_only=True)``
(no pickled code runs on load). The model card also goes next to it as ``<file>.json`` for people and tools
that should not need torch to see what a model is.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import torch

from matcher.embedding.backbones import Normalization, build_backbone, get_backbone_spec
from matcher.embedding.errors import CheckpointError
from matcher.embedding.model import EmbeddingNet

FORMAT = "react-sg/embedding-checkpoint"
FORMAT_VERSION = 1


@dataclass(frozen=True)
class ModelCard:
    """What a model is and how it was made; everything needed to rebuild and use it.

    ``normalization`` is the backbone's input statistics. ``l2_normalize`` says whether view embeddings are
    scaled to unit length at inference (then ``V = ||f_k - f_l||`` lies in [0, 2] and a triplet ``margin`` is
    on that scale). ``training`` is None for an ImageNet-only model and otherwise a JSON-able summary of the
    data and the run (identities, view counts, epochs, per-epoch validation figures). ``created_at`` is ISO
    8601 UTC.
    """

    backbone: str
    input_size: int
    embedding_dim: int
    projection_head: bool
    normalization: Normalization
    l2_normalize: bool
    crop_margin: float
    weights_origin: str
    created_at: str
    seed: int | None = None
    triplet_margin: float | None = None
    training: dict[str, Any] | None = None
    torch_version: str = field(default_factory=lambda: str(torch.__version__))

    def to_dict(self) -> dict[str, Any]:
        """JSON-able dict (tuples become lists)."""
        out = asdict(self)
        out["normalization"] = {"mean": list(self.normalization.mean), "std": list(self.normalization.std)}
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ModelCard:
        """Inverse of :meth:`to_dict`; raises CheckpointError naming a missing or unknown field."""
        fields = dict(data)
        try:
            norm = fields.pop("normalization")
            fields["normalization"] = Normalization(mean=tuple(norm["mean"]), std=tuple(norm["std"]))
            return cls(**fields)
        except (KeyError, TypeError) as exc:
            raise CheckpointError(f"model card is malformed: {exc}") from None


def state_fingerprint(state: dict[str, torch.Tensor]) -> str:
    """sha256 (hex, 16 chars) over the state dict's names and bytes: a model version to record with results."""
    h = hashlib.sha256()
    for name in sorted(state):
        h.update(name.encode())
        h.update(state[name].detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()[:16]


@dataclass(frozen=True)
class Checkpoint:
    """A trained (or ImageNet-only) embedding model at rest: the card and the network's state dict."""

    card: ModelCard
    state_dict: dict[str, torch.Tensor]

    @property
    def model_id(self) -> str:
        """Stable identifier of these exact weights, e.g. ``efficientnet-lite0-224-128-3f2a...``."""
        c = self.card
        return f"{c.backbone}-{c.input_size}-{c.embedding_dim}-{state_fingerprint(self.state_dict)}"

    def build_model(self) -> EmbeddingNet:
        """A fresh EmbeddingNet (eval mode) holding these weights."""
        spec = get_backbone_spec(self.card.backbone)
        head_dim = self.card.embedding_dim if self.card.projection_head else None
        if not self.card.projection_head and self.card.embedding_dim != spec.feature_dim:
            raise CheckpointError(
                f"embedding_dim={self.card.embedding_dim} without a head must equal the backbone's "
                f"feature_dim={spec.feature_dim}"
            )
        model = EmbeddingNet(build_backbone(self.card.backbone, pretrained=False), head_dim)
        try:
            model.load_state_dict(self.state_dict, strict=True)
        except RuntimeError as exc:
            raise CheckpointError(f"weights do not fit the model card: {exc}") from None
        return model.eval()

    def save(self, path: Path | str) -> Path:
        """Write the checkpoint to ``path`` and the card to ``path`` + ``.json``; returns ``path``."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        payload = {
            "format": FORMAT,
            "format_version": FORMAT_VERSION,
            # JSON text rather than a nested dict: the card stays exactly what the sidecar file says.
            "model_card": json.dumps(self.card.to_dict(), sort_keys=True),
            "state_dict": {k: v.detach().cpu() for k, v in self.state_dict.items()},
        }
        torch.save(payload, path)
        path.with_name(path.name + ".json").write_text(json.dumps(self.card.to_dict(), indent=2, sort_keys=True) + "\n")
        return path


def load_checkpoint(path: Path | str) -> Checkpoint:
    """Read a checkpoint written by :meth:`Checkpoint.save`; raises CheckpointError on anything else."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint={str(path)!r} does not exist")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:
        raise CheckpointError(f"checkpoint={str(path)!r} cannot be read: {exc}") from None
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise CheckpointError(f"checkpoint={str(path)!r} is not a react-sg embedding checkpoint")
    if payload.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(
            f"checkpoint={str(path)!r} has format_version={payload.get('format_version')!r}, "
            f"this code reads {FORMAT_VERSION}"
        )
    card = ModelCard.from_dict(json.loads(payload["model_card"]))
    return Checkpoint(card=card, state_dict=dict(payload["state_dict"]))

"""The embedding network: an EfficientNet backbone's pooled features, projected to the embedding dimension."""

from __future__ import annotations

import copy

import torch
from torch import nn

from matcher.embedding.backbones import EfficientNet, MBConv


class EmbeddingNet(nn.Module):
    """``forward`` maps normalised crops (n, 3, s, s) to raw (unnormalised) embeddings (n, embedding_dim).

    ``embedding_dim=None`` keeps the backbone's pooled features as the embedding (no head): that is the
    untrained, ImageNet-only model, useful before any scene-specific training because a random projection
    would only blur those features.
    """

    def __init__(self, backbone: EfficientNet, embedding_dim: int | None) -> None:
        super().__init__()
        self.backbone = backbone
        self.head: nn.Module = (
            nn.Identity() if embedding_dim is None else nn.Linear(backbone.spec.feature_dim, embedding_dim)
        )
        self.embedding_dim = backbone.spec.feature_dim if embedding_dim is None else embedding_dim

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out: torch.Tensor = self.head(self.backbone(x))
        return out


def _fold(conv: nn.Conv2d, bn: nn.Module) -> None:
    assert isinstance(bn, nn.BatchNorm2d)
    assert bn.running_var is not None and bn.running_mean is not None
    scale = bn.weight / torch.sqrt(bn.running_var + bn.eps)
    bias = conv.bias if conv.bias is not None else torch.zeros_like(bn.running_mean)
    conv.weight = nn.Parameter(conv.weight * scale.reshape(-1, 1, 1, 1))
    conv.bias = nn.Parameter((bias - bn.running_mean) * scale + bn.bias)


def fold_batchnorm(model: EmbeddingNet) -> EmbeddingNet:
    """A copy of ``model`` for inference with every BatchNorm folded into the conv before it.

    Inference-only (eval statistics are baked in). About 50 fewer ops per forward, which is measurable on a
    2-core CPU; results equal the unfolded eval model up to float rounding (~1e-5 relative).
    """
    folded = copy.deepcopy(model).eval()
    b = folded.backbone
    with torch.no_grad():
        pairs: list[tuple[nn.Module, str, str]] = [(b, "_conv_stem", "_bn0"), (b, "_conv_head", "_bn1")]
        for block in b._blocks:
            assert isinstance(block, MBConv)
            if block._has_expand:
                pairs.append((block, "_expand_conv", "_bn0"))
            pairs += [(block, "_depthwise_conv", "_bn1"), (block, "_project_conv", "_bn2")]
        for owner, conv_name, bn_name in pairs:
            conv = getattr(owner, conv_name)
            _fold(conv, getattr(owner, bn_name))
            setattr(owner, bn_name, nn.Identity())
    return folded

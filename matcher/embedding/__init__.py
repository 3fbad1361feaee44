"""The embedding model behind the visual difference ``V``: the only torch code of the matcher.

Import it explicitly (``import matcher.embedding``); ``import matcher`` never loads torch.

- backbones by name: :data:`BACKBONES`, :func:`build_backbone`
- preprocessing shared by training and inference: :func:`crop_view`, :func:`preprocess`
- training: :class:`TrainConfig`, :func:`train_model` (views) or :func:`train_node_head` (node medians, frozen
  backbone) -> :class:`Checkpoint`
- inference: :func:`load_embedder` -> :class:`Embedder` (batched view and node embeddings)
- re-identification evaluation (paper Table III): :func:`evaluate_reid`, :func:`reid_scores`
"""

from matcher.embedding.backbones import (
    BACKBONES,
    DEFAULT_BACKBONE,
    DEFAULT_INPUT_SIZE,
    IMAGENET,
    INCEPTION,
    BackboneSpec,
    Normalization,
    build_backbone,
    get_backbone_spec,
)
from matcher.embedding.checkpoint import Checkpoint, ModelCard, load_checkpoint
from matcher.embedding.data import IdentityViews, load_crop_folders, split_identities
from matcher.embedding.errors import (
    CheckpointError,
    EmbeddingError,
    InvalidViewError,
    TrainingDataError,
    UnknownBackboneError,
)
from matcher.embedding.evaluation import (
    ReidReport,
    ReidScores,
    best_pair_threshold,
    best_threshold,
    evaluate_reid,
    pairwise_distances,
    reid_scores,
)
from matcher.embedding.inference import Embedder, load_embedder, node_embedding, pretrained_checkpoint
from matcher.embedding.node_training import IdentityNodes, train_node_head
from matcher.embedding.preprocessing import DEFAULT_MARGIN, View, crop_view, normalize, preprocess
from matcher.embedding.training import EpochStats, TrainConfig, train_model

__all__ = [
    "BACKBONES",
    "DEFAULT_BACKBONE",
    "DEFAULT_INPUT_SIZE",
    "DEFAULT_MARGIN",
    "IMAGENET",
    "INCEPTION",
    "BackboneSpec",
    "Checkpoint",
    "CheckpointError",
    "Embedder",
    "EmbeddingError",
    "EpochStats",
    "IdentityNodes",
    "IdentityViews",
    "InvalidViewError",
    "ModelCard",
    "Normalization",
    "ReidReport",
    "ReidScores",
    "TrainConfig",
    "TrainingDataError",
    "UnknownBackboneError",
    "View",
    "best_pair_threshold",
    "best_threshold",
    "build_backbone",
    "crop_view",
    "evaluate_reid",
    "get_backbone_spec",
    "load_checkpoint",
    "load_crop_folders",
    "load_embedder",
    "node_embedding",
    "normalize",
    "pairwise_distances",
    "preprocess",
    "pretrained_checkpoint",
    "reid_scores",
    "split_identities",
    "train_model",
    "train_node_head",
]

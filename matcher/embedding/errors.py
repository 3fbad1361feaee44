"""Errors of the embedding model; each message names the offending field and value."""

from matcher.errors import InvalidInputError, MatcherError


class EmbeddingError(MatcherError):
    """Base class of embedding-model errors (bad weights file, bad checkpoint, bad training data)."""


class UnknownBackboneError(EmbeddingError, ValueError):
    """A backbone name that is not registered."""


class InvalidViewError(EmbeddingError, InvalidInputError):
    """A view (RGB image + mask) that cannot be preprocessed: wrong shape or dtype, empty mask."""


class CheckpointError(EmbeddingError):
    """A checkpoint file that is not ours, is of an unknown format version, or does not fit its model card."""


class TrainingDataError(EmbeddingError, ValueError):
    """Training data that cannot train a triplet model (fewer than two identities, an identity too small)."""

"""Node and cluster embeddings of REACT: the median of a node's view embeddings, the weighted cluster mean.

Pure NumPy. The views themselves are embedded by ``matcher.embedding`` (torch); this module only combines the
resulting vectors, so it runs wherever the matcher runs.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from matcher.errors import InvalidInputError
from matcher.types import FloatArray


def median_embedding(view_embeddings: ArrayLike, *, field: str = "view_embeddings") -> FloatArray:
    """A node's embedding: the element-wise median of its view embeddings.

    ``view_embeddings`` has shape (v, d) with v >= 1; returns shape (d,). The median (not the mean) keeps one
    bad mask (a view that caught the chair behind) from dragging the node's embedding away.
    """
    views = np.asarray(view_embeddings, dtype=np.float64)
    if views.ndim != 2 or views.shape[0] == 0 or views.shape[1] == 0:
        raise InvalidInputError(f"{field} must have shape (v>=1, d>=1), got {views.shape}")
    if not np.all(np.isfinite(views)):
        bad = int(np.argwhere(~np.isfinite(views))[0, 0])
        raise InvalidInputError(f"{field}[{bad}] contains NaN or inf")
    median: FloatArray = np.median(views, axis=0)
    return median


def weighted_mean_embedding(embeddings: ArrayLike, weights: ArrayLike, *, field: str = "embeddings") -> FloatArray:
    """A cluster's embedding: the mean of its members' embeddings weighted by their view counts.

    ``embeddings`` has shape (n, d) with n >= 1 and ``weights`` shape (n,), all > 0; returns shape (d,).
    Weighting by views lets a node seen from twenty viewpoints count more than one glimpsed once.
    """
    vectors = np.asarray(embeddings, dtype=np.float64)
    w = np.asarray(weights, dtype=np.float64)
    if vectors.ndim != 2 or vectors.shape[0] == 0:
        raise InvalidInputError(f"{field} must have shape (n>=1, d), got {vectors.shape}")
    if w.shape != (vectors.shape[0],):
        raise InvalidInputError(f"weights must have shape ({vectors.shape[0]},), got {w.shape}")
    if not np.all(np.isfinite(vectors)):
        bad = int(np.argwhere(~np.isfinite(vectors))[0, 0])
        raise InvalidInputError(f"{field}[{bad}] contains NaN or inf")
    if not np.all(np.isfinite(w)) or np.any(w <= 0):
        raise InvalidInputError(f"weights must be finite and > 0, got {w.tolist()}")
    mean: FloatArray = (w @ vectors) / w.sum()
    return mean

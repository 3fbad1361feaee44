"""Node embedding (median of views) and cluster embedding (view-count-weighted mean)."""

from __future__ import annotations

import numpy as np
import pytest

from matcher import InvalidInputError, median_embedding, weighted_mean_embedding


def test_median_embedding_one_outlier_view_ignored() -> None:
    """The element-wise median shrugs off one bad view."""
    views = np.array([[1.0, 2.0], [1.1, 2.1], [50.0, -50.0]])
    assert median_embedding(views) == pytest.approx([1.1, 2.0])


def test_median_embedding_single_view_returned_as_is() -> None:
    """One view is its own median."""
    assert median_embedding([[3.0, 4.0]]) == pytest.approx([3.0, 4.0])


@pytest.mark.parametrize("views", [np.zeros((0, 4)), np.zeros(4), np.zeros((2, 0))])
def test_median_embedding_bad_shape_raises(views: np.ndarray) -> None:
    """No views, or not a (v, d) array, is refused naming the field."""
    with pytest.raises(InvalidInputError, match="view_embeddings must have shape"):
        median_embedding(views)


def test_median_embedding_nan_view_raises_naming_row() -> None:
    """A NaN in a view is refused with the view's index."""
    with pytest.raises(InvalidInputError, match=r"view_embeddings\[1\] contains NaN"):
        median_embedding([[0.0, 1.0], [np.nan, 1.0]])


def test_weighted_mean_embedding_weights_views() -> None:
    """A node seen three times counts three times."""
    mean = weighted_mean_embedding([[0.0, 0.0], [4.0, 8.0]], [3, 1])
    assert mean == pytest.approx([1.0, 2.0])


def test_weighted_mean_embedding_zero_weight_raises() -> None:
    """Weights are view counts and must be positive."""
    with pytest.raises(InvalidInputError, match="weights must be finite and > 0"):
        weighted_mean_embedding([[0.0], [1.0]], [1, 0])


def test_weighted_mean_embedding_inf_raises() -> None:
    """An infinite member embedding is refused with its index."""
    with pytest.raises(InvalidInputError, match=r"embeddings\[0\] contains NaN or inf"):
        weighted_mean_embedding([[np.inf], [1.0]], [1, 1])

"""Instance clustering: closest pair first, weighted centroids, stop at γ, class-gated, order-independent."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from matcher_scenes import obs, random_session
from scipy.spatial.distance import cdist

from matcher import InvalidInputError, cluster_embeddings, cluster_observations


def _naive_clusters(x: np.ndarray, w: np.ndarray, gamma: float) -> list[frozenset[int]]:
    """Oracle: recompute every weighted mean and scan all pairs before each merge."""
    clusters = [[k] for k in range(len(x))]
    while len(clusters) > 1:
        means = np.array([np.average(x[c], axis=0, weights=w[c]) for c in clusters])
        d = cdist(means, means)
        np.fill_diagonal(d, np.inf)
        i, j = np.unravel_index(np.argmin(d), d.shape)
        if d[i, j] > gamma:
            break
        a, b = min(i, j), max(i, j)
        clusters[a] += clusters.pop(b)
    return sorted(frozenset(c) for c in clusters)


def _partition(labels: np.ndarray) -> list[frozenset[int]]:
    return sorted(frozenset(np.flatnonzero(labels == c).tolist()) for c in np.unique(labels))


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(0, 9), gamma=st.floats(0.1, 3.0))
def test_cluster_embeddings_random_points_equal_naive_oracle(seed: int, n: int, gamma: float) -> None:
    """The vectorised merge loop ends in the same partition as the reference-style rescan."""
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(n, 3)) * 1.5
    w = rng.integers(1, 5, size=n).astype(float)
    labels = cluster_embeddings(x, w, gamma)
    assert labels.shape == (n,)
    assert _partition(labels) == (_naive_clusters(x, w, gamma) if n else [])


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(2, 12), gamma=st.floats(0.1, 3.0))
def test_cluster_embeddings_final_centroids_farther_than_gamma(seed: int, n: int, gamma: float) -> None:
    """When merging stops, every two clusters' weighted centroids are more than γ apart."""
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(n, 4))
    w = rng.integers(1, 5, size=n).astype(float)
    labels = cluster_embeddings(x, w, gamma)
    means = np.array([np.average(x[labels == c], axis=0, weights=w[labels == c]) for c in np.unique(labels)])
    d = cdist(means, means)
    np.fill_diagonal(d, np.inf)
    assert (d > gamma - 1e-9).all()


def test_cluster_embeddings_labels_numbered_by_first_member() -> None:
    """Labels count up in order of each cluster's first member."""
    x = np.array([[10.0], [0.0], [10.1], [0.1], [20.0]])
    assert cluster_embeddings(x, np.ones(5), 1.0).tolist() == [0, 1, 0, 1, 2]


def test_cluster_embeddings_weights_pull_centroid() -> None:
    """A heavy member pulls the centroid: the third point joins only when the near member is heavy."""
    x = np.array([[0.0], [1.0], [2.2]])
    # Light pair: centroid 0.5, distance 1.7 > 1.2 -> stays apart. Heavy second member: centroid ~0.99.
    assert cluster_embeddings(x, [1, 1, 1], 1.2).tolist() == [0, 0, 1]
    assert cluster_embeddings(x, [1, 100, 1], 1.25).tolist() == [0, 0, 0]


def test_cluster_embeddings_mismatched_weights_raises() -> None:
    """Weights must match the number of embeddings."""
    with pytest.raises(InvalidInputError, match=r"weights must have shape \(2,\)"):
        cluster_embeddings(np.zeros((2, 3)), [1.0], 1.0)


def test_cluster_observations_different_classes_never_merge() -> None:
    """Identical looks of two classes stay two clusters."""
    same = [1.0, 0.0]
    clusters = cluster_observations(
        [obs("a", "chair", [0, 0, 0], same), obs("b", "table", [1, 0, 0], same)], visual_threshold=1.0
    )
    assert [c.observation_ids for c in clusters] == [("a",), ("b",)]


def test_cluster_observations_without_embeddings_one_cluster_per_class() -> None:
    """Image-less observations are grouped by class alone."""
    clusters = cluster_observations(
        [obs("a", "chair", [0, 0, 0]), obs("b", "chair", [5, 0, 0]), obs("c", "bed", [0, 0, 0])],
        visual_threshold=1.0,
    )
    assert [(c.semantic_label, c.observation_ids, c.embedding) for c in clusters] == [
        ("bed", ("c",), None),
        ("chair", ("a", "b"), None),
    ]


def test_cluster_observations_embedding_is_weighted_mean() -> None:
    """A cluster's embedding is the view-count-weighted mean and its view count the sum."""
    (cluster,) = cluster_observations(
        [obs("a", "chair", [0, 0, 0], [0.0, 0.0], 3), obs("b", "chair", [0, 0, 0], [0.4, 0.0], 1)],
        visual_threshold=1.0,
    )
    assert cluster.embedding == pytest.approx([0.1, 0.0])
    assert cluster.view_count == 4


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(0, 14), gamma=st.floats(0.0, 8.0))
def test_cluster_observations_shuffled_input_same_clusters(seed: int, n: int, gamma: float) -> None:
    """Shuffling the observations never changes the clusters."""
    rng = np.random.default_rng(seed)
    session = random_session(rng, n)
    shuffled = [session[k] for k in rng.permutation(n)]
    a = cluster_observations(session, visual_threshold=gamma)
    b = cluster_observations(shuffled, visual_threshold=gamma)
    assert [c.observation_ids for c in a] == [c.observation_ids for c in b]
    for x, y in zip(a, b, strict=True):
        assert (x.embedding is None) == (y.embedding is None)
        if x.embedding is not None and y.embedding is not None:
            np.testing.assert_array_equal(x.embedding, y.embedding)


@pytest.mark.parametrize("spread", [0.05, 0.6, 1.2])
def test_cluster_embeddings_large_class_split_equals_one_matrix(spread: float, monkeypatch: pytest.MonkeyPatch) -> None:
    """Splitting a big class into components gives exactly the single-matrix result, even when kinds touch."""
    import matcher.clustering as clustering

    rng = np.random.default_rng(11)
    centres = rng.normal(size=(60, 8)) * 1.2
    x = centres[rng.integers(0, 60, size=400)] + rng.normal(size=(400, 8)) * spread
    w = rng.integers(1, 9, size=400).astype(float)
    split = cluster_embeddings(x, w, 1.0)
    monkeypatch.setattr(clustering, "_SPLIT_ABOVE", 10**9)
    whole = cluster_embeddings(x, w, 1.0)
    assert split.tolist() == whole.tolist()

"""Instance clustering of REACT: class-gated agglomerative merging, closest pair first, weighted centroids.

Every node starts as its own cluster. Within one semantic class the two clusters whose weighted centroids are
closest merge, repeatedly, until the closest pair is farther apart than γ (``visual_threshold``). A merged
cluster's centroid is the view-count-weighted mean of its members, so its distance to any other cluster
follows from the distances before the merge (Lance-Williams update for the centroid method):

    d²(k, a∪b) = (m_a d²(k,a) + m_b d²(k,b)) / (m_a+m_b) - m_a m_b d²(a,b) / (m_a+m_b)²

That keeps one merge at O(n) work on a per-class (n, n) matrix of squared distances instead of a rescan of
all pairs with recomputed means (the reference code's O(n³ d) loop). Each row caches its nearest neighbour, so
finding the closest pair is an argmin over n values. Memory is n² floats per class, never n² x d.

Ties are broken by position in the input (lowest index first); ``cluster_observations`` sorts observations
by id first, so its result does not depend on the order they arrive in.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from matcher.errors import InvalidInputError
from matcher.types import FloatArray, Observation
from matcher.validation import IntArray, PreparedObservations, prepare_observations


def cluster_embeddings(embeddings: ArrayLike, weights: ArrayLike, visual_threshold: float) -> IntArray:
    """Cluster one class's node embeddings; returns a label per node, shape (n,).

    ``embeddings`` has shape (n, d), ``weights`` shape (n,) (view counts, > 0). Labels are 0..k-1, numbered
    by each cluster's first member in input order. Two clusters merge while their weighted centroids are at
    most ``visual_threshold`` apart, closest pair first.
    """
    x = np.asarray(embeddings, dtype=np.float64)
    n = x.shape[0] if x.ndim == 2 else -1
    if x.ndim != 2:
        raise InvalidInputError(f"embeddings must have shape (n, d), got {x.shape}")
    mass = np.array(weights, dtype=np.float64)
    if mass.shape != (n,):
        raise InvalidInputError(f"weights must have shape ({n},), got {mass.shape}")
    if n <= 1:
        return np.zeros(n, dtype=np.intp)

    survivor = _merge_closest_pairs(x, mass, float(visual_threshold) ** 2)
    # Relabel survivors 0..k-1 in order of first appearance so labels do not depend on merge order.
    _, first, inverse = np.unique(survivor, return_index=True, return_inverse=True)
    rank = np.empty(first.size, dtype=np.intp)
    rank[np.argsort(first, kind="stable")] = np.arange(first.size)
    labels: IntArray = rank[inverse]
    return labels


def _merge_closest_pairs(x: FloatArray, mass: FloatArray, threshold_sq: float) -> IntArray:
    """Run the merge loop; returns, per node, the index of the node its cluster survives as."""
    n = x.shape[0]
    sq_norms = np.einsum("ij,ij->i", x, x)
    # The Gram form runs in BLAS; it loses a little precision for nearly equal vectors, which only matters
    # far below any useful γ. Clipping removes the tiny negatives it can produce.
    dist_sq = sq_norms[:, None] + sq_norms[None, :] - 2.0 * (x @ x.T)
    np.maximum(dist_sq, 0.0, out=dist_sq)
    np.fill_diagonal(dist_sq, np.inf)

    active = np.ones(n, dtype=bool)
    parent = np.arange(n, dtype=np.intp)
    nearest = np.argmin(dist_sq, axis=1)
    nearest_sq = dist_sq[np.arange(n), nearest]

    while True:
        i = int(np.argmin(nearest_sq))
        if not nearest_sq[i] <= threshold_sq:
            break
        j = int(nearest[i])
        a, b = (i, j) if i < j else (j, i)
        ma, mb = mass[a], mass[b]
        total = ma + mb
        merged = (ma * dist_sq[a] + mb * dist_sq[b]) / total - (ma * mb / total**2) * dist_sq[a, b]
        np.maximum(merged, 0.0, out=merged)
        merged[~active] = np.inf
        merged[a] = np.inf
        merged[b] = np.inf
        dist_sq[a, :] = merged
        dist_sq[:, a] = merged
        dist_sq[b, :] = np.inf
        dist_sq[:, b] = np.inf
        active[b] = False
        mass[a] = total
        parent[b] = a
        nearest_sq[b] = np.inf

        # Rows whose nearest neighbour was a or b must rescan; every other row only compares against the new
        # centroid. Equal distances go to the lower index, exactly as argmin would choose.
        stale = active & ((nearest == a) | (nearest == b))
        stale[a] = True
        rows = np.flatnonzero(stale)
        cols = np.argmin(dist_sq[rows], axis=1)
        nearest[rows] = cols
        nearest_sq[rows] = dist_sq[rows, cols]
        better = active & ~stale & ((merged < nearest_sq) | ((merged == nearest_sq) & (a < nearest)))
        nearest[better] = a
        nearest_sq[better] = merged[better]

    # Follow merge chains to the final survivor (a survivor always has a lower index than what it absorbed).
    for k in range(n):
        parent[k] = parent[parent[k]]
    return parent


@dataclass(frozen=True)
class ObservationCluster:
    """A cluster of one session's observations: identical-looking objects of one class.

    ``observation_ids`` are sorted. ``embedding`` (d,) is the view-count-weighted mean of the members'
    embeddings, None when the members have no embeddings (they are then grouped by class alone).
    """

    semantic_label: str
    observation_ids: tuple[str, ...]
    embedding: FloatArray | None
    view_count: int


def cluster_observations(
    observations: Sequence[Observation], *, visual_threshold: float
) -> tuple[ObservationCluster, ...]:
    """Cluster one session's observations, class by class; the result does not depend on input order.

    Observations without an embedding form one cluster per class. Clusters are returned sorted by class,
    then by their first observation id. Inputs are validated as in ``match_session``.
    """
    prepared = prepare_observations(observations)
    return tuple(
        ObservationCluster(
            semantic_label=group.semantic_label,
            observation_ids=tuple(prepared.observations[k].id for k in group.members),
            embedding=group.embedding,
            view_count=group.view_count,
        )
        for group in cluster_prepared(prepared, visual_threshold)
    )


@dataclass(frozen=True)
class IndexCluster:
    """A session cluster as indices into ``PreparedObservations.observations`` (ascending)."""

    semantic_label: str
    members: tuple[int, ...]
    embedding: FloatArray | None
    view_count: int


def cluster_prepared(prepared: PreparedObservations, visual_threshold: float) -> tuple[IndexCluster, ...]:
    """Cluster validated, canonically ordered observations; sorted by class, then first member."""
    groups: list[IndexCluster] = []
    for label, indices in prepared.by_class.items():
        with_embedding = [k for k in indices if prepared.embedding_row[k] >= 0]
        without = [k for k in indices if prepared.embedding_row[k] < 0]
        if with_embedding:
            members = np.asarray(with_embedding, dtype=np.intp)
            vectors = prepared.embeddings[prepared.embedding_row[members]]
            weights = prepared.view_counts[members].astype(np.float64)
            labels = cluster_embeddings(vectors, weights, visual_threshold)
            order = np.argsort(labels, kind="stable")
            bounds = np.flatnonzero(np.diff(labels[order])) + 1
            for pick in np.split(order, bounds):
                w = weights[pick]
                groups.append(
                    IndexCluster(
                        semantic_label=label,
                        members=tuple(members[pick].tolist()),
                        embedding=(w @ vectors[pick]) / w.sum(),
                        view_count=int(w.sum()),
                    )
                )
        if without:
            groups.append(
                IndexCluster(
                    semantic_label=label,
                    members=tuple(without),
                    embedding=None,
                    view_count=int(prepared.view_counts[without].sum()),
                )
            )
    groups.sort(key=lambda g: (g.semantic_label, g.members[0]))
    return tuple(groups)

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
from scipy.linalg.blas import ssyrk
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components

from matcher.errors import InvalidInputError
from matcher.geometry import size_groups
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


def _gram(x: FloatArray) -> FloatArray:
    """``x @ x.T`` (n, n) in float64, C-ordered.

    Large classes use the symmetric rank-k BLAS update (half the work of a product) in float32 (half again):
    the product is the whole cost of clustering a big class at d = 1,280, and float32 keeps squared distances
    to about 1e-5 here, far below any useful γ. Small classes are cheap either way and stay in float64.
    """
    if x.shape[0] < 64:
        gram: FloatArray = np.ascontiguousarray(x @ x.T)
        return gram
    # x.T is Fortran-ordered, which is what syrk wants without a copy; it fills the upper triangle only and
    # leaves zeros below, so upper + upper.T is the full product with the diagonal counted twice.
    upper = ssyrk(1.0, x.astype(np.float32).T, trans=1)
    gram = np.empty((x.shape[0], x.shape[0]))
    np.add(upper, upper.T, out=gram)
    gram[np.diag_indices_from(gram)] *= 0.5
    return gram


def pairwise_distances(a: FloatArray, b: FloatArray) -> FloatArray:
    """Euclidean distances between the rows of ``a`` (n, d) and ``b`` (m, d); shape (n, m).

    The Gram form (BLAS) rather than ``cdist``: cluster embeddings are 1,280-dimensional and a map has
    thousands of clusters, where ``cdist``'s plain loop costs hundreds of milliseconds.
    """
    if a.shape[0] == 0 or b.shape[0] == 0:
        return np.zeros((a.shape[0], b.shape[0]))
    sq = np.einsum("ij,ij->i", a, a)[:, None] + np.einsum("ij,ij->i", b, b)[None, :] - 2.0 * (a @ b.T)
    np.maximum(sq, 0.0, out=sq)
    distances: FloatArray = np.sqrt(sq)
    return distances


def _merge_closest_pairs(x: FloatArray, mass: FloatArray, threshold_sq: float) -> IntArray:
    """Run the merge loop; returns, per node, the index of the node its cluster survives as.

    Classes are split first into the connected components of "closer than γ" and each component is merged on
    its own: updating two columns of a 2,000-wide matrix per merge costs more (cache misses) than everything
    else, and a component whose members are all within γ of each other needs no merge loop at all. The split
    is then proved exact: every intermediate cluster's centroid lies in the ball around its final cluster's
    centroid that holds all its members, so if those balls of clusters from different components stay more
    than γ apart, no pair across components was ever a merge candidate and the components' merge sequences
    are exactly the whole class's. Components that fail the check are joined and merged again, until none
    fails.
    """
    n = x.shape[0]
    if n > _SPLIT_ABOVE and _within_one_ball(x, float(np.sqrt(threshold_sq))):
        # Every pair is within γ, so every centroid is within γ of every other and whatever the order the
        # class ends as one cluster: no (n, n) matrix needed (the common case of a hall of identical chairs).
        return np.zeros(n, dtype=np.intp)
    # The Gram form runs in BLAS; it loses a little precision for nearly equal vectors, which only matters
    # far below any useful γ. Clipping removes the tiny negatives it can produce.
    dist_sq = _gram(x)
    sq_norms = np.einsum("ij,ij->i", x, x)
    dist_sq *= -2.0
    dist_sq += sq_norms[:, None]
    dist_sq += sq_norms[None, :]
    np.maximum(dist_sq, 0.0, out=dist_sq)
    np.fill_diagonal(dist_sq, np.inf)
    if n <= _SPLIT_ABOVE:
        return _merge_dense(dist_sq, mass, threshold_sq)

    _, component = connected_components(csr_matrix(dist_sq <= threshold_sq), directed=False)
    parent = np.arange(n, dtype=np.intp)
    pending = set(np.unique(component).tolist())
    gamma = float(np.sqrt(threshold_sq))
    while pending:
        for c in sorted(pending):
            members = np.flatnonzero(component == c)
            if members.size == 1:
                continue
            sub = dist_sq[np.ix_(members, members)]
            np.fill_diagonal(sub, 0.0)
            if sub.max() <= threshold_sq:
                # Every pair within γ: every centroid (inside the members' hull) is within γ of every other,
                # so whatever the order, the component ends as one cluster. The usual case for identical
                # objects, and it skips the loop entirely.
                parent[members] = members[0]
                continue
            np.fill_diagonal(sub, np.inf)
            parent[members] = members[_merge_dense(sub, mass[members], threshold_sq)]
        pending = set()
        # Final clusters: weighted centroids and the radius that holds every member.
        roots, label = np.unique(parent, return_inverse=True)
        w = mass / np.bincount(label, weights=mass)[label]
        by_label = np.argsort(label, kind="stable")
        starts = np.searchsorted(label[by_label], np.arange(roots.size))
        centroids = np.add.reduceat(x[by_label] * w[by_label, None], starts, axis=0)
        radius = np.zeros(roots.size)
        np.maximum.at(radius, label, np.linalg.norm(x - centroids[label], axis=1))
        gap = pairwise_distances(centroids, centroids) - radius[:, None] - radius[None, :]
        owner = component[roots]
        close = np.argwhere((gap <= gamma) & (owner[:, None] != owner[None, :]))
        for a, b in close.tolist():
            ca, cb = owner[a], owner[b]
            if ca != cb:
                # Join the two components and redo them together (both keep the lower label).
                low, high = min(ca, cb), max(ca, cb)
                component[component == high] = low
                owner[owner == high] = low
                pending.add(int(low))
        for c in pending:
            members = np.flatnonzero(component == c)
            parent[members] = members
    return parent


def _within_one_ball(x: FloatArray, gamma: float) -> bool:
    """True when all rows of ``x`` (n, d) lie in one ball of radius γ/2 (then every pair is within γ).

    The ball is centred on the mean; the distances are taken in chunks so no (n, d) temporary is made.
    """
    centre = x.mean(axis=0)
    half_sq = (gamma / 2.0) ** 2
    step = 4096
    for lo in range(0, x.shape[0], step):
        offset = x[lo : lo + step] - centre
        if float(np.einsum("ij,ij->i", offset, offset).max()) > half_sq:
            return False
    return True


#: Classes up to this size are merged on one matrix; the split's fixed cost only pays off above it.
_SPLIT_ABOVE = 64


def _merge_dense(dist_sq: FloatArray, mass: FloatArray, threshold_sq: float) -> IntArray:
    """The merge loop on one (n, n) matrix of squared distances (inf on the diagonal); it is overwritten."""
    n = dist_sq.shape[0]
    # 0 for live clusters, inf for absorbed ones: adding it to a row masks the dead in one operation.
    dead = np.zeros(n)
    weight = mass.tolist()
    parent = np.arange(n, dtype=np.intp)
    nearest = dist_sq.argmin(axis=1)
    nearest_sq = dist_sq.min(axis=1)

    # Every statement below runs once per merge; the loop is written for few NumPy calls, not for looks.
    while True:
        i = int(nearest_sq.argmin())
        best = float(nearest_sq[i])
        if not best <= threshold_sq:
            break
        j = int(nearest[i])
        if j < i:
            i, j = j, i
        wa, wb = weight[i], weight[j]
        total = wa + wb
        dead[j] = np.inf
        merged = dist_sq[i] * (wa / total)
        merged += dist_sq[j] * (wb / total)
        merged += dead - (wa * wb / (total * total)) * best
        merged[i] = np.inf
        dist_sq[i] = merged
        dist_sq[:, i] = merged
        dist_sq[j] = np.inf
        dist_sq[:, j] = np.inf
        weight[i] = total
        parent[j] = i
        nearest_sq[j] = np.inf

        # Rows whose nearest neighbour was i or j rescan (i is among them: its nearest was j). Their new
        # minimum includes the merged entry, so the comparison below can never pick them again; every other
        # row only needs to compare against the new centroid. Dead rows hold only inf and stay inert.
        rows = ((nearest == i) | (nearest == j)).nonzero()[0]
        sub = dist_sq[rows]
        nearest[rows] = sub.argmin(axis=1)
        nearest_sq[rows] = sub.min(axis=1)
        closer = (merged < nearest_sq).nonzero()[0]
        nearest[closer] = i
        nearest_sq[closer] = merged[closer]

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


def cluster_prepared(
    prepared: PreparedObservations, visual_threshold: float, *, size_tolerance: float | None = None
) -> tuple[IndexCluster, ...]:
    """Cluster validated, canonically ordered observations; sorted by class, then first member.

    With ``size_tolerance`` (react-sg's size cue) each class's observations with embeddings are first split
    into groups of compatible height (``matcher.geometry.size_groups``) and clustered group by group, so
    objects of different sizes never share an instance cluster however alike they look. Observations
    without an embedding form one cluster per class either way.
    """
    groups: list[IndexCluster] = []
    for label, indices in prepared.by_class.items():
        with_embedding = [k for k in indices if prepared.embedding_row[k] >= 0]
        without = [k for k in indices if prepared.embedding_row[k] < 0]
        for part in _size_split(prepared, with_embedding, size_tolerance):
            groups.extend(_cluster_looks(prepared, label, part, visual_threshold))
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


def _size_split(prepared: PreparedObservations, indices: list[int], size_tolerance: float | None) -> list[list[int]]:
    """``indices`` split by size when the cue is on and some observation has a box; else as one group."""
    if size_tolerance is None or prepared.extents is None or len(indices) < 2:
        return [indices] if indices else []
    rows = np.asarray(indices, dtype=np.intp)
    return [rows[part].tolist() for part in size_groups(prepared.extents[rows], size_tolerance)]


def _cluster_looks(
    prepared: PreparedObservations, label: str, indices: list[int], visual_threshold: float
) -> list[IndexCluster]:
    """The instance clusters of observations with embeddings of one class (or one size group of it)."""
    members = np.asarray(indices, dtype=np.intp)
    rows = prepared.embedding_row[members]
    if rows[-1] - rows[0] + 1 == rows.size:
        # A class's embeddings are stacked contiguously (see prepare_observations): a view, not a copy.
        vectors = prepared.embeddings[rows[0] : rows[-1] + 1]
    else:
        vectors = prepared.embeddings[rows]
    weights = prepared.view_counts[members].astype(np.float64)
    labels = cluster_embeddings(vectors, weights, visual_threshold)
    order = np.argsort(labels, kind="stable")
    bounds = np.flatnonzero(np.diff(labels[order])) + 1
    groups: list[IndexCluster] = []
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
    return groups

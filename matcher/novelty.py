"""Novelty against a cluster's own spread, measured on views: react-sg's cue for near-identical variants.

A node embedding is the median of views from all sides, and views of one chair from its front and its back
differ more than two identical chairs seen from the front: so a variant with armrests can sit closer to a
cluster of identical chairs, by medians, than those chairs sit to each other. Views do not have that problem:
an identical chair seen from some side has a near-duplicate among the other chairs' views from that side; a
variant's views, from whatever side, keep their difference. So each member's *view novelty* is the median over
its views of the distance to the nearest view of any other member, and a member whose novelty stands out from
the cluster's median novelty by more than a ratio leaves the cluster.

The test needs at least three members with views (two cannot tell which of them is the odd one). It runs once
per session cluster, on that cluster's views only: (v, v) distances for v views, never across classes.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from matcher.clustering import IndexCluster, pairwise_distances
from matcher.types import FloatArray
from matcher.validation import PreparedObservations

#: Fewer members with views than this: no reference spread, no test.
MIN_MEMBERS = 3


def view_novelty(views: Sequence[FloatArray]) -> FloatArray:
    """Each member's view novelty; ``views[i]`` is member i's (v_i, d) view embeddings. Shape (len(views),)."""
    owner = np.concatenate([np.full(v.shape[0], i, dtype=np.intp) for i, v in enumerate(views)])
    distances = pairwise_distances(np.vstack(views), np.vstack(views))
    distances[owner[:, None] == owner[None, :]] = np.inf
    nearest = distances.min(axis=1)
    return np.array([float(np.median(nearest[owner == i])) for i in range(len(views))])


def split_variants(
    groups: Sequence[IndexCluster], prepared: PreparedObservations, ratio: float
) -> tuple[tuple[IndexCluster, ...], FloatArray]:
    """Take variants out of their session clusters; returns the clusters and each observation's novelty ratio.

    A variant becomes a cluster of its own (its embedding its own node embedding). The ratio (novelty over the
    cluster's median novelty) is NaN for observations that were not tested. Clusters come back sorted by class,
    then first member, as ``cluster_prepared`` returns them.
    """
    ratios = np.full(len(prepared.observations), np.nan)
    if prepared.views is None:
        return tuple(groups), ratios
    out: list[IndexCluster] = []
    for group in groups:
        tested = [k for k in group.members if prepared.views[k] is not None]
        if group.embedding is None or len(tested) < MIN_MEMBERS:
            out.append(group)
            continue
        novelty = view_novelty([v for k in tested if (v := prepared.views[k]) is not None])
        typical = float(np.median(novelty))
        relative = novelty / typical if typical > 0 else np.where(novelty > 0, np.inf, 1.0)
        ratios[tested] = relative
        odd = {k for k, r in zip(tested, relative.tolist(), strict=True) if r > ratio}
        if not odd:
            out.append(group)
            continue
        keep = [k for k in group.members if k not in odd]
        out.append(_subcluster(group.semantic_label, keep, prepared))
        out.extend(_subcluster(group.semantic_label, [k], prepared) for k in sorted(odd))
    out.sort(key=lambda g: (g.semantic_label, g.members[0]))
    return tuple(out), ratios


def _subcluster(label: str, members: list[int], prepared: PreparedObservations) -> IndexCluster:
    """A cluster of ``members`` (all with embeddings) with its view-weighted mean embedding."""
    rows = prepared.embedding_row[members]
    weights = prepared.view_counts[members].astype(np.float64)
    return IndexCluster(
        semantic_label=label,
        members=tuple(members),
        embedding=(weights @ prepared.embeddings[rows]) / weights.sum(),
        view_count=int(weights.sum()),
    )

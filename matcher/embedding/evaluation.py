"""Re-identification evaluation, the paper's Table III protocol.

Every pair of validation nodes is called "the same kind" when their visual difference ``V <= gamma``; the
truth is whether they carry the same identity label. Precision, recall and F1 are over unordered pairs.
The scores are plain numpy on embeddings so they also serve embeddings computed elsewhere (e.g. stored ones);
:func:`evaluate_reid` adds the embedding step and its throughput.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from matcher.embedding.errors import InvalidViewError
from matcher.embedding.preprocessing import View


@dataclass(frozen=True)
class ReidScores:
    """Pair-level re-identification scores at one threshold (counts over unordered pairs)."""

    threshold: float
    precision: float
    recall: float
    f1: float
    true_positives: int
    false_positives: int
    false_negatives: int
    n_nodes: int
    n_pairs: int


@dataclass(frozen=True)
class ReidReport:
    """Scores plus how fast the nodes' views were embedded (preprocessing included)."""

    scores: ReidScores
    n_views: int
    embeddings_per_second: float


def pairwise_distances(embeddings: NDArray[np.floating]) -> NDArray[np.float64]:
    """Euclidean distances (n, n) between the rows of ``embeddings`` (n, d)."""
    x = np.asarray(embeddings, dtype=np.float64)
    sq = np.einsum("ij,ij->i", x, x)
    d2 = sq[:, None] + sq[None, :] - 2.0 * (x @ x.T)
    np.maximum(d2, 0.0, out=d2)
    np.fill_diagonal(d2, 0.0)
    out: NDArray[np.float64] = np.sqrt(d2)
    return out


def _pairs(
    embeddings: NDArray[np.floating], labels: Sequence[str], groups: Sequence[str] | None = None
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    n = len(labels)
    if embeddings.ndim != 2 or embeddings.shape[0] != n:
        raise InvalidViewError(f"embeddings must have shape ({n}, d) for {n} labels, got {embeddings.shape}")
    iu = np.triu_indices(n, k=1)
    lab = np.asarray(labels)
    dist, same = pairwise_distances(embeddings)[iu], lab[iu[0]] == lab[iu[1]]
    if groups is None:
        return dist, same
    if len(groups) != n:
        raise InvalidViewError(f"groups must name the group of each of the {n} nodes, got {len(groups)}")
    grp = np.asarray(groups)
    within = grp[iu[0]] == grp[iu[1]]
    return dist[within], same[within]


def _scores(threshold: float, dist: NDArray[np.float64], same: NDArray[np.bool_], n: int) -> ReidScores:
    called = dist <= threshold
    tp = int(np.count_nonzero(called & same))
    fp = int(np.count_nonzero(called & ~same))
    fn = int(np.count_nonzero(~called & same))
    # An empty denominator means nothing was claimed (precision) or nothing was to be found (recall): 1.0.
    precision = tp / (tp + fp) if tp + fp else 1.0
    recall = tp / (tp + fn) if tp + fn else 1.0
    f1 = 2 * precision * recall / (precision + recall) if precision + recall else 0.0
    return ReidScores(float(threshold), precision, recall, f1, tp, fp, fn, n, int(dist.size))


def reid_scores(
    embeddings: NDArray[np.floating],
    labels: Sequence[str],
    threshold: float,
    *,
    groups: Sequence[str] | None = None,
) -> ReidScores:
    """Scores of calling every pair of rows with distance <= ``threshold`` the same identity.

    ``embeddings`` (n, d) node embeddings, ``labels`` their n identity labels. ``groups`` (n labels, e.g. the
    nodes' semantic classes) counts only the pairs within one group, which is how matching uses ``V``: it
    only ever compares nodes of one class. Without it every pair counts (the paper's protocol).
    """
    dist, same = _pairs(embeddings, labels, groups)
    return _scores(threshold, dist, same, len(labels))


def best_threshold(embeddings: NDArray[np.floating], labels: Sequence[str]) -> ReidScores:
    """The threshold with the highest pair F1 and its scores.

    Candidates are midpoints between consecutive distinct pair distances, so the chosen threshold sits in
    the middle of a gap rather than on a sample; among equal F1 the widest gap wins.
    """
    dist, same = _pairs(embeddings, labels)
    return best_pair_threshold(dist, same, len(labels))


def best_pair_threshold(dist: NDArray[np.float64], same: NDArray[np.bool_], n_nodes: int) -> ReidScores:
    """:func:`best_threshold` on given pairs: ``dist`` (p,) pair distances, ``same`` (p,) same-identity flags.

    For protocols that count only some pairs (e.g. validation queries against a training gallery).
    """
    n = n_nodes
    if dist.size == 0:
        return _scores(0.0, dist, same, n)
    order = np.argsort(dist, kind="stable")
    d, s = dist[order], same[order]
    uniq_end = np.flatnonzero(np.r_[np.diff(d) > 0, True])  # last index of each distinct distance
    tp = np.cumsum(s)[uniq_end]
    fp = np.cumsum(~s)[uniq_end]
    total_same = int(s.sum())
    with np.errstate(invalid="ignore", divide="ignore"):
        f1 = np.where(total_same > 0, 2 * tp / (tp + fp + total_same), 0.0)
    gaps = np.r_[np.diff(d[uniq_end]), np.inf]
    best = max(range(len(uniq_end)), key=lambda i: (round(float(f1[i]), 12), float(gaps[i])))
    lo = float(d[uniq_end[best]])
    hi = lo + float(gaps[best]) if np.isfinite(gaps[best]) else lo * 1.05 + 1e-6
    return _scores((lo + hi) / 2, dist, same, n)


class NodeEmbedder(Protocol):
    """What :func:`evaluate_reid` needs: an :class:`~matcher.embedding.inference.Embedder` or a stand-in."""

    def embed_nodes(self, nodes: Sequence[Sequence[View]]) -> NDArray[np.float32]: ...


def evaluate_reid(
    embedder: NodeEmbedder,
    identities: Mapping[str, Sequence[Sequence[View]]],
    threshold: float | None = None,
) -> ReidReport:
    """Embed every node (identity -> its nodes -> each node's views), then score pairs at ``threshold``.

    ``threshold=None`` reports the F1-best threshold of this very data (an optimistic, per-scene gamma as
    the paper tunes it); pass a fixed gamma to measure one setting across scenes.
    """
    labels = [name for name in sorted(identities) for _ in identities[name]]
    nodes = [node for name in sorted(identities) for node in identities[name]]
    n_views = sum(len(node) for node in nodes)
    t0 = time.perf_counter()
    emb = embedder.embed_nodes(nodes)
    rate = n_views / max(time.perf_counter() - t0, 1e-9)
    scores = best_threshold(emb, labels) if threshold is None else reid_scores(emb, labels, threshold)
    return ReidReport(scores=scores, n_views=n_views, embeddings_per_second=rate)

"""Viewpoint whitening: compare node embeddings in a metric where the change of a view with viewpoint counts less.

A node embedding is the median of views from every side the robot saw, and the views of one object from its
front and from its back differ more than two identical objects seen from one side: the spread that viewpoint
adds drowns the small difference of a variant (armrests, a missing slat), and it splits one unmoved object into
Absent + New when a later session sees other sides. The views of one node are one physical object by
construction, so their scatter around the node's mean is, without any label, the scatter that viewpoint (and
segmentation) add. Whitening with that within-node covariance, regularised, shrinks those directions and
leaves the rest: what tells one object from another.

Distances in the whitened space are then divided by the session's own *split-half spread* σ: for every node
with enough views, the distance between the median of its even-numbered views and the median of its odd ones;
σ is the median over nodes. γ is given in units of σ (``MatchParameters.calibrated_threshold``), so one value
suits models and scenes whose raw distances differ in scale: the threshold is calibrated from the session's
own distances.

The transform is linear (no centring), so weighted means of embeddings commute with it and cluster embeddings
can be mapped back exactly (:meth:`Whitening.invert`).
"""

from __future__ import annotations

import hashlib
import threading
from collections import OrderedDict
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from matcher.types import FloatArray

#: Nodes need this many views to contribute to σ (two halves of at least two views each).
MIN_SPLIT_VIEWS = 4
#: Whitening runs only when the session's nodes have at least this many views (the median over its nodes), so
#: that σ compares halves of three views or more: with fewer, the scatter and σ are measured on too few views
#: to hold between sessions (a 160 × 120 session of at most four views per object turned every unmoved object
#: into Absent + New at 1.25 σ). The benchmark scenes have 15 views per node at the median.
MIN_MEDIAN_VIEWS = 6
#: Deviation rows used to fit the covariance at most (every k-th row beyond it): bounds the SVD's cost.
MAX_FIT_ROWS = 4096
#: Principal directions of the within-node scatter that are whitened; the rest are scaled like the floor.
RANK = 64


@dataclass(frozen=True)
class Whitening:
    """``x -> (x * outside + ((x @ basis.T) * inside) @ basis) / scale``, and back.

    ``basis`` (r, d) is orthonormal (the within-node scatter's principal directions); ``inside`` (r,) the
    extra factor along each of them; ``outside`` the factor on the orthogonal complement; ``scale`` σ.
    """

    basis: FloatArray
    inside: FloatArray
    outside: float
    scale: float

    def apply(self, x: FloatArray) -> FloatArray:
        """Whitened and σ-scaled rows of ``x`` (n, d)."""
        y: FloatArray = (x * self.outside + ((x @ self.basis.T) * self.inside) @ self.basis) / self.scale
        return y

    def invert(self, y: FloatArray) -> FloatArray:
        """The rows ``x`` whose :meth:`apply` is ``y`` (n, d)."""
        z = y * self.scale
        along = 1.0 / (self.outside + self.inside) - 1.0 / self.outside
        x: FloatArray = z / self.outside + ((z @ self.basis.T) * along) @ self.basis
        return x

    def apply_each(self, vectors: Sequence[FloatArray | None]) -> list[FloatArray | None]:
        """:meth:`apply` of each (d,) vector, None staying None, in one matrix product for all of them."""
        return _each(self.apply, vectors)

    def invert_each(self, vectors: Sequence[FloatArray | None]) -> list[FloatArray | None]:
        """:meth:`invert` of each (d,) vector, None staying None, in one matrix product for all of them."""
        return _each(self.invert, vectors)


def _each(
    transform: Callable[[FloatArray], FloatArray], vectors: Sequence[FloatArray | None]
) -> list[FloatArray | None]:
    """``transform`` of the (d,) vectors stacked, handed back one by one: a map and a session have hundreds of
    embeddings, and one product for all costs far less than a small product and its temporaries for each.

    The rows are stacked in an order of their own values, not the caller's: a BLAS product may round a row
    differently depending on where in the stack it sits, and the caller's order follows ids (two copies of one
    map, whose objects have other ids, would otherwise get V differing in the last bits)."""
    stacked = {i: np.asarray(v, dtype=np.float64) for i, v in enumerate(vectors) if v is not None}
    out: list[FloatArray | None] = [None] * len(vectors)
    if stacked:
        order = sorted(stacked, key=lambda i: stacked[i].tobytes())
        rows = transform(np.stack([stacked[i] for i in order]))
        for i, row in zip(order, rows, strict=True):
            out[i] = row
    return out


#: Fits kept by their inputs' digest: an open session is matched again on every snapshot, mostly with the views
#: it had (the fit of 1,000 views of 1,280 dimensions takes about half a second; the digest, milliseconds).
_FITS: OrderedDict[bytes, Whitening | None] = OrderedDict()
_FITS_KEPT = 8
_FITS_LOCK = threading.Lock()


def fit_whitening(views: Sequence[FloatArray | None], regulariser: float) -> Whitening | None:
    """:func:`fit_views`, remembered for the last few distinct inputs (the fit is deterministic)."""
    # SHA-256, not BLAKE2: on CPUs with SHA instructions (OpenSSL uses them) it hashes these megabytes faster.
    digest = hashlib.sha256(repr(float(regulariser)).encode())
    for v in views:
        if v is None:
            digest.update(b"-")
            continue
        block = np.ascontiguousarray(v, dtype=np.float64)
        digest.update(repr(block.shape).encode())
        digest.update(block.data)
    key = digest.digest()
    with _FITS_LOCK:
        if key in _FITS:
            _FITS.move_to_end(key)
            return _FITS[key]
    fitted = fit_views(views, regulariser)
    with _FITS_LOCK:
        _FITS[key] = fitted
        while len(_FITS) > _FITS_KEPT:
            _FITS.popitem(last=False)
    return fitted


def fit_views(views: Sequence[FloatArray | None], regulariser: float) -> Whitening | None:
    """The whitening of one session's views; ``views[i]`` is node i's (v_i, d) view embeddings or None.

    The covariance is the pooled scatter of views around their node's mean; ``regulariser`` adds that many
    times its mean eigenvalue (over all d directions) to every eigenvalue, so directions no node varied in are
    scaled like the average one instead of blowing up. Returns None when fewer than two nodes have two views,
    or those nodes have fewer than :data:`MIN_MEDIAN_VIEWS` views at the median (then σ cannot be trusted and
    the caller falls back to raw distances and the map's γ).
    """
    stacks = [np.asarray(v, dtype=np.float64) for v in views if v is not None and v.shape[0] >= 2]
    if len(stacks) < 2 or np.median([s.shape[0] for s in stacks]) < MIN_MEDIAN_VIEWS:
        return None
    deviations = np.vstack([s - s.mean(axis=0) for s in stacks])
    if deviations.shape[0] > MAX_FIT_ROWS:
        deviations = deviations[:: -(-deviations.shape[0] // MAX_FIT_ROWS)]
    dim = deviations.shape[1]
    basis, eigen = _principal_directions(deviations, min(RANK, *deviations.shape))
    floor = regulariser * float(np.einsum("ij,ij->", deviations, deviations)) / deviations.shape[0] / dim
    if not floor > 0:
        return None
    outside = 1.0 / np.sqrt(floor)
    inside = 1.0 / np.sqrt(eigen + floor) - outside
    unscaled = Whitening(basis=basis, inside=inside, outside=float(outside), scale=1.0)
    spreads = []
    for s in stacks:
        if s.shape[0] >= MIN_SPLIT_VIEWS:
            halves = unscaled.apply(np.stack([np.median(s[0::2], axis=0), np.median(s[1::2], axis=0)]))
            spreads.append(float(np.linalg.norm(halves[0] - halves[1])))
    sigma = float(np.median(spreads))
    if not sigma > 0:
        return None
    return Whitening(basis=basis, inside=inside, outside=float(outside), scale=sigma)


def _principal_directions(rows: FloatArray, rank: int) -> tuple[FloatArray, FloatArray]:
    """The top ``rank`` principal directions (rank, d) of ``rows`` (n, d) and their variances (rank,).

    A randomised range finder with two power iterations and a fixed generator (Halko, Martinsson and Tropp
    2011): at n, d around 1,000 a full SVD takes seconds on a loaded core, this a small fraction of that, and
    the directions that matter (the largest) come out the same. The row order does not change the result.
    """
    rng = np.random.default_rng(0)
    probe = rows @ rng.standard_normal((rows.shape[1], rank + 8))
    for _ in range(2):
        probe, _ = np.linalg.qr(probe)
        probe = rows @ (rows.T @ probe)
    q, _ = np.linalg.qr(probe)
    _, singular, basis = np.linalg.svd(q.T @ rows, full_matrices=False)
    variances: FloatArray = singular[:rank] ** 2 / rows.shape[0]
    top: FloatArray = basis[:rank]
    return top, variances

"""Travel distance D between where an object was and where an observation is.

Euclidean by default (3D, or xy only), or over a session's places graph (Hydra's layer 3), which the paper
suggests for multi-room maps: a chair behind a wall is farther than it looks.

Over a places graph, with ``π(p)`` the closest point to ``p`` on the graph's edges (not the nearest place:
the graph is entered where it passes closest) and ``g`` the shortest path between two such points along the
edges::

    D(p, q) = max(|p - q|,  g(π(p), π(q)) - |p - π(p)| - |q - π(q)|)

- D is never shorter than the straight line, and never longer than the walk to the graph, along it and off
  it again (``|p - π(p)| + g + |q - π(q)|``, by the triangle inequality when edges are as long as they are
  straight).
- Where the graph runs as straight as the line between the two projections (one room, open floor), the
  triangle inequality makes the second term at most ``|p - q|``: D is the straight line. Two objects 0.13 m
  apart are 0.13 m apart, whichever places they are nearest to.
- Behind a wall the graph goes round, through the door: D is that path, less the stretch each end is off the
  graph (a point that far from the places can cut that much of the route short). Points on the graph itself
  get the path exactly.
- D is symmetric. Points whose projections lie in parts of the graph that do not connect are infinitely far
  apart, which every assignment treats as forbidden.

What the graph alone cannot tell: a point's closest edge may lie behind a wall (an object against one side of
a wall whose own room's places are farther away than the next room's); it then counts as in that room.
"""

from __future__ import annotations

from collections.abc import Hashable
from dataclasses import dataclass
from functools import cached_property
from typing import Any, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra
from scipy.spatial.distance import cdist

from matcher.errors import InvalidInputError
from matcher.types import FloatArray


class TravelMetric(Protocol):
    """Anything that gives pairwise travel distances between two point sets."""

    def pairwise(self, origins: FloatArray, destinations: FloatArray) -> FloatArray:
        """Distances from each origin (n, 3) to each destination (m, 3); shape (n, m), may hold inf."""
        ...


@dataclass(frozen=True)
class EuclideanTravel:
    """Straight-line distance, in 3D or (``planar``) in the xy plane."""

    planar: bool = False

    def pairwise(self, origins: FloatArray, destinations: FloatArray) -> FloatArray:
        """Distances from each origin (n, 3) to each destination (m, 3); shape (n, m)."""
        axes = 2 if self.planar else 3
        a = np.asarray(origins, dtype=np.float64).reshape(-1, 3)[:, :axes]
        b = np.asarray(destinations, dtype=np.float64).reshape(-1, 3)[:, :axes]
        if a.shape[0] == 0 or b.shape[0] == 0:
            return np.zeros((a.shape[0], b.shape[0]), dtype=np.float64)
        distances: FloatArray = cdist(a, b)
        return distances


@dataclass(frozen=True)
class PlacesGraph:
    """A places layer: nodes at ``positions`` (k, 3) joined by undirected ``edges`` (e, 2) of ``lengths`` (e,).

    The travel distance between two points ``p`` and ``q`` (see the module docstring) is::

        D(p, q) = max(|p - q|,  g(π(p), π(q)) - |p - π(p)| - |q - π(q)|)

    where ``π`` is the closest point on the graph's edges (isolated places count as edges of length zero) and
    ``g`` the shortest path between two such points along the edges. Points in parts of the graph that do not
    connect are infinitely far apart.
    """

    positions: FloatArray
    edges: NDArray[np.intp]
    lengths: FloatArray

    @classmethod
    def from_arrays(cls, positions: ArrayLike, edges: ArrayLike, lengths: ArrayLike | None = None) -> PlacesGraph:
        """Build from place positions (k, 3), edges (e, 2) of place indices, optional lengths (e,).

        Without ``lengths`` each edge is as long as the straight line between its places.
        """
        pos = np.asarray(positions, dtype=np.float64)
        if pos.ndim != 2 or pos.shape[1] != 3 or pos.shape[0] == 0:
            raise InvalidInputError(f"places.positions must have shape (k>=1, 3), got {pos.shape}")
        if not np.all(np.isfinite(pos)):
            raise InvalidInputError("places.positions contains NaN or inf")
        edge = np.asarray(edges, dtype=np.intp).reshape(-1, 2)
        if edge.size and (edge.min() < 0 or edge.max() >= pos.shape[0]):
            raise InvalidInputError(f"places.edges must index 0..{pos.shape[0] - 1}, got {edge.tolist()[:5]}")
        if lengths is None:
            length = np.linalg.norm(pos[edge[:, 0]] - pos[edge[:, 1]], axis=1)
        else:
            length = np.asarray(lengths, dtype=np.float64)
            if length.shape != (edge.shape[0],):
                raise InvalidInputError(f"places.lengths must have shape ({edge.shape[0]},), got {length.shape}")
            if not np.all(np.isfinite(length)) or np.any(length < 0):
                raise InvalidInputError("places.lengths must be finite and >= 0")
        return cls(positions=pos, edges=edge, lengths=length)

    @classmethod
    def from_networkx(cls, graph: Any, *, position: str = "position", length: str | None = None) -> PlacesGraph:
        """Build from a networkx graph whose nodes carry a (3,) ``position`` attribute.

        ``length`` names an edge attribute to use as the edge length (default: straight-line distance).
        """
        nodes: list[Hashable] = list(graph.nodes)
        index = {node: k for k, node in enumerate(nodes)}
        try:
            pos = [graph.nodes[node][position] for node in nodes]
        except KeyError:
            raise InvalidInputError(f"every places node needs a {position!r} attribute") from None
        edges = [(index[u], index[v]) for u, v in graph.edges]
        lengths = None if length is None else [graph.edges[u, v][length] for u, v in graph.edges]
        return cls.from_arrays(pos, edges, lengths)

    @cached_property
    def _segments(self) -> _Segments:
        """Each undirected edge once (the shortest of parallel ones), plus a zero-length one per isolated place."""
        k = self.positions.shape[0]
        u = np.minimum(self.edges[:, 0], self.edges[:, 1])
        v = np.maximum(self.edges[:, 0], self.edges[:, 1])
        # A csr matrix would sum repeated edges; keep the shortest of each instead.
        order = np.lexsort((self.lengths, v, u))
        u, v, length = u[order], v[order], self.lengths[order]
        first = np.ones(u.shape[0], dtype=bool)
        first[1:] = (u[1:] != u[:-1]) | (v[1:] != v[:-1])
        u, v, length = u[first], v[first], length[first]
        isolated = np.setdiff1d(np.arange(k), np.concatenate([u, v]))
        u = np.concatenate([u, isolated])
        v = np.concatenate([v, isolated])
        length = np.concatenate([length, np.zeros(isolated.shape[0])])
        start = self.positions[u]
        direction = self.positions[v] - start
        return _Segments(
            u=u,
            v=v,
            length=length,
            start=start,
            direction=direction,
            squared=np.einsum("ij,ij->i", direction, direction),
            start_dot_direction=np.einsum("ij,ij->i", start, direction),
            start_squared=np.einsum("ij,ij->i", start, start),
        )

    def project(self, points: FloatArray) -> tuple[NDArray[np.intp], FloatArray, FloatArray]:
        """The closest point π(p) on the graph's edges of each point (n, 3).

        Returns, each of shape (n,): the segment index (into the graph's deduplicated edges), the fraction
        ``t`` in [0, 1] from the segment's first place to its second, and the distance ``|p - π(p)|``.
        """
        seg = self._segments
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        n, e = p.shape[0], seg.start.shape[0]
        index = np.empty(n, dtype=np.intp)
        # In chunks, so the (points, segments) temporaries stay a few MB however large the map and the graph.
        step = max(1, _CHUNK_ELEMENTS // max(e, 1))
        safe = np.where(seg.squared > 0, seg.squared, 1.0)
        for lo in range(0, n, step):
            chunk = p[lo : lo + step]
            # (p - s)·d and |p - s - t d|² from dot products, in place: no (points, segments, 3) array and
            # few temporaries (einsum's optimised path beats both BLAS and broadcasting for an inner
            # dimension of 3, measured with benchmarks/travel_places.py).
            along = np.einsum("nj,ej->ne", chunk, seg.direction, optimize=True)
            along -= seg.start_dot_direction
            t = np.divide(along, safe)
            np.clip(t, 0.0, 1.0, out=t)
            squared = np.einsum("nj,ej->ne", chunk, seg.start, optimize=True)
            squared *= -2.0
            squared += np.einsum("ij,ij->i", chunk, chunk)[:, None]
            squared += seg.start_squared  # |p - s|²
            along *= -2.0
            along += t * seg.squared
            along *= t  # t² |d|² - 2 t (p - s)·d
            squared += along
            index[lo : lo + step] = np.argmin(squared, axis=1)
        # The chosen segment's numbers again, exactly (the expansion above cancels digits far from the origin).
        start, direction, squared_length = seg.start[index], seg.direction[index], seg.squared[index]
        dot = np.einsum("ij,ij->i", p - start, direction)
        fraction = np.clip(dot / np.where(squared_length > 0, squared_length, 1.0), 0.0, 1.0)
        gap = np.linalg.norm(p - start - fraction[:, None] * direction, axis=1)
        return index, fraction, gap

    def pairwise(self, origins: FloatArray, destinations: FloatArray) -> FloatArray:
        """Distances D from each origin (n, 3) to each destination (m, 3) through the graph; shape (n, m)."""
        a = np.asarray(origins, dtype=np.float64).reshape(-1, 3)
        b = np.asarray(destinations, dtype=np.float64).reshape(-1, 3)
        if a.shape[0] == 0 or b.shape[0] == 0:
            return np.zeros((a.shape[0], b.shape[0]), dtype=np.float64)
        ends_a = _Ends.of(self, a)
        ends_b = _Ends.of(self, b)
        # Dijkstra runs once per distinct end place: from the side with fewer.
        if np.unique(ends_a.places).size <= np.unique(ends_b.places).size:
            along = self._along_graph(ends_a, ends_b)
        else:
            along = self._along_graph(ends_b, ends_a).T
        estimate = along - ends_a.gap[:, None] - ends_b.gap[None, :]
        distances: FloatArray = np.maximum(cdist(a, b), estimate)
        return distances

    @cached_property
    def _adjacency(self) -> csr_matrix:
        """The places layer as a sparse (k, k) matrix, one entry per undirected edge (the shortest)."""
        seg, k = self._segments, self.positions.shape[0]
        loop = seg.u == seg.v
        # csgraph reads a stored zero as "no edge"; a zero-length edge still connects its places.
        weights = np.maximum(seg.length[~loop], 1e-12)
        return csr_matrix((weights, (seg.u[~loop], seg.v[~loop])), shape=(k, k))

    def _along_graph(self, sources: _Ends, targets: _Ends) -> FloatArray:
        """g(π(p), π(q)) for every source p and target q, (n, m): the shortest path along the edges.

        Dijkstra from each distinct place at the end of a source's segment; a path leaves π(p) by one end
        of its segment and reaches π(q) by one end of its own, so the best of the four combinations.
        """
        starts, start_row = np.unique(sources.places, return_inverse=True)
        start_row = start_row.reshape(-1, 2)
        paths = dijkstra(self._adjacency, directed=False, indices=starts)
        best = np.full((sources.gap.shape[0], targets.gap.shape[0]), np.inf)
        for i in range(2):
            leave = paths[start_row[:, i]]
            for j in range(2):
                through = sources.to_place[:, i, None] + leave[:, targets.places[:, j]] + targets.to_place[None, :, j]
                np.minimum(best, through, out=best)
        # Two points on one segment: straight along it, which no way round through its ends can beat.
        same = sources.segment[:, None] == targets.segment[None, :]
        if same.any():
            length = sources.to_place.sum(axis=1)
            direct = np.abs(sources.fraction[:, None] - targets.fraction[None, :]) * length[:, None]
            np.minimum(best, np.where(same, direct, np.inf), out=best)
        along: FloatArray = best
        return along


#: Elements of the (points × segments) temporaries of one projection chunk.
_CHUNK_ELEMENTS = 1 << 18


@dataclass(frozen=True)
class _Segments:
    """A graph's edges as segments: places ``u``, ``v`` (e,), ``length`` along the graph, ``start`` (e, 3),
    ``direction`` = v - u (e, 3), and the dot products the projection needs (e,)."""

    u: NDArray[np.intp]
    v: NDArray[np.intp]
    length: FloatArray
    start: FloatArray
    direction: FloatArray
    squared: FloatArray
    start_dot_direction: FloatArray
    start_squared: FloatArray


@dataclass(frozen=True)
class _Ends:
    """Points projected onto the graph: their segment and fraction along it, |p - π(p)| (n,), and for each of
    the segment's two places (n, 2) which place it is and how far along the graph π(p) is from it."""

    segment: NDArray[np.intp]
    fraction: FloatArray
    gap: FloatArray
    places: NDArray[np.intp]
    to_place: FloatArray

    @classmethod
    def of(cls, graph: PlacesGraph, points: FloatArray) -> _Ends:
        seg = graph._segments
        segment, fraction, gap = graph.project(points)
        places = np.stack([seg.u[segment], seg.v[segment]], axis=1)
        length = seg.length[segment]
        to_place = np.stack([fraction * length, (1.0 - fraction) * length], axis=1)
        return cls(segment, fraction, gap, places, to_place)

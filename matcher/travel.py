"""Travel distance D between where an object was and where an observation is.

Euclidean by default (3D, or xy only), or the shortest path over a session's places graph (Hydra's layer 3),
which the paper suggests for multi-room maps: a chair behind a wall is farther than it looks. Pairs that the
graph cannot connect get an infinite distance, which every assignment treats as forbidden.
"""

from __future__ import annotations

from collections.abc import Hashable
from dataclasses import dataclass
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

    The travel distance between two points is: straight to the nearest place, along the shortest path, straight
    from the place nearest the destination. Two points nearest the same place are measured straight (the path
    adds nothing there). Points in parts of the graph that do not connect are infinitely far apart.
    """

    positions: FloatArray
    edges: NDArray[np.intp]
    lengths: FloatArray

    @classmethod
    def from_arrays(
        cls, positions: ArrayLike, edges: ArrayLike, lengths: ArrayLike | None = None
    ) -> PlacesGraph:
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

    def _adjacency(self) -> csr_matrix:
        """The places layer as a sparse (k, k) matrix: one entry per undirected edge, the shortest kept."""
        k = self.positions.shape[0]
        u = np.minimum(self.edges[:, 0], self.edges[:, 1])
        v = np.maximum(self.edges[:, 0], self.edges[:, 1])
        keep = u != v
        u, v, length = u[keep], v[keep], self.lengths[keep]
        # A csr matrix would sum repeated edges; keep the shortest of each instead.
        order = np.lexsort((length, v, u))
        u, v, length = u[order], v[order], length[order]
        first = np.ones(u.shape[0], dtype=bool)
        first[1:] = (u[1:] != u[:-1]) | (v[1:] != v[:-1])
        u, v, length = u[first], v[first], length[first]
        # csgraph reads a stored zero as "no edge"; a zero-length edge still connects its places.
        length = np.maximum(length, 1e-12)
        return csr_matrix((length, (u, v)), shape=(k, k))

    def pairwise(self, origins: FloatArray, destinations: FloatArray) -> FloatArray:
        """Distances from each origin (n, 3) to each destination (m, 3) through the graph; shape (n, m)."""
        a = np.asarray(origins, dtype=np.float64).reshape(-1, 3)
        b = np.asarray(destinations, dtype=np.float64).reshape(-1, 3)
        if a.shape[0] == 0 or b.shape[0] == 0:
            return np.zeros((a.shape[0], b.shape[0]), dtype=np.float64)
        to_place_a = cdist(a, self.positions)
        to_place_b = cdist(b, self.positions)
        snap_a = np.argmin(to_place_a, axis=1)
        snap_b = np.argmin(to_place_b, axis=1)
        graph = self._adjacency()
        sources, source_of = np.unique(snap_a, return_inverse=True)
        paths = dijkstra(graph, directed=False, indices=sources)
        through = (
            to_place_a[np.arange(a.shape[0]), snap_a][:, None]
            + paths[source_of][:, snap_b]
            + to_place_b[np.arange(b.shape[0]), snap_b][None, :]
        )
        same_place = snap_a[:, None] == snap_b[None, :]
        distances: FloatArray = np.where(same_place, cdist(a, b), through)
        return distances

"""Travel over a places graph: the closest-point-on-edges D of ``matcher.travel.PlacesGraph`` against the
nearest-place walk it replaced and against plain Euclidean distances, measured in the same run.

The graph is a Hydra-like places layer: a jittered grid of places 0.8 m apart over a floor, joined to their
grid neighbours and diagonals (about 4 edges per place); n objects scattered over the floor are measured
against n objects of a second session (one ``pairwise`` call, as the matcher makes per class block). Timings
are the best of several runs; the machine is shared, so expect noise.

Run: ``.venv/bin/python benchmarks/travel_places.py [--objects 50 200 1000] [--side 20]``
"""

from __future__ import annotations

import os

# One BLAS thread, as benchmarks/matcher_scale.py, set before NumPy loads.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import time
from collections.abc import Callable, Sequence
from functools import partial

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra
from scipy.spatial.distance import cdist

from matcher import EuclideanTravel, PlacesGraph

SPACING = 0.8


def places_layer(side: float, rng: np.random.Generator) -> PlacesGraph:
    """A jittered grid of places over a ``side`` x ``side`` m floor, with neighbour and diagonal edges."""
    count = int(side / SPACING) + 1
    ij = np.array([(i, j) for i in range(count) for j in range(count)])
    xy = ij * SPACING + rng.uniform(-0.15, 0.15, size=ij.shape)
    positions = np.column_stack([xy, np.full(len(ij), 1.0)])
    index = {(int(i), int(j)): k for k, (i, j) in enumerate(ij)}
    edges = [
        (k, index[(i + di, j + dj)])
        for (i, j), k in index.items()
        for di, dj in ((1, 0), (0, 1), (1, 1))
        if (i + di, j + dj) in index
    ]
    return PlacesGraph.from_arrays(positions, edges)


def nearest_place_walk(graph: PlacesGraph, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The previous definition: straight to the nearest place, shortest path, straight from the nearest place."""
    k = graph.positions.shape[0]
    adjacency = csr_matrix((graph.lengths, (graph.edges[:, 0], graph.edges[:, 1])), shape=(k, k))
    to_a, to_b = cdist(a, graph.positions), cdist(b, graph.positions)
    snap_a, snap_b = to_a.argmin(axis=1), to_b.argmin(axis=1)
    sources, row = np.unique(snap_a, return_inverse=True)
    paths = dijkstra(adjacency, directed=False, indices=sources)
    through = to_a.min(axis=1)[:, None] + paths[row][:, snap_b] + to_b.min(axis=1)[None, :]
    walk: np.ndarray = np.where(snap_a[:, None] == snap_b[None, :], cdist(a, b), through)
    return walk


def best_of(run: Callable[[], object], repeats: int) -> float:
    """Best wall time of ``repeats`` calls, in seconds."""
    best = float("inf")
    for _ in range(repeats):
        started = time.perf_counter()
        run()
        best = min(best, time.perf_counter() - started)
    return best


def main(sizes: Sequence[int], side: float, seed: int) -> None:
    """Time the three metrics for each object count and print the table and a summary line."""
    rng = np.random.default_rng(seed)
    print(f"travel over places benchmark: {side:g} m floor, seed {seed}, OPENBLAS_NUM_THREADS=1")
    summary = []
    header = f"{'n':>6} {'places':>7} {'edges':>6} {'D ms':>8} {'nearest ms':>11} {'euclid ms':>10} {'D/nearest':>10}"
    print(header)
    for n in sizes:
        # A fresh graph per size: the segment table is cached on the graph, and each session brings its own.
        graph = places_layer(side, rng)
        a = np.column_stack([rng.uniform(0, side, (n, 2)), rng.uniform(0, 1.5, n)])
        b = a + rng.normal(0, 0.3, a.shape)
        fresh = places_layer(side, rng)
        first = best_of(partial(fresh.pairwise, a, b), 1)  # includes building the segment table
        ours = best_of(partial(graph.pairwise, a, b), 5)
        nearest = best_of(partial(nearest_place_walk, graph, a, b), 5)
        euclid = best_of(partial(EuclideanTravel().pairwise, a, b), 5)
        ratio = ours / nearest
        print(
            f"{n:>6} {graph.positions.shape[0]:>7} {graph.edges.shape[0]:>6} {ours * 1e3:>8.2f} "
            f"{nearest * 1e3:>11.2f} {euclid * 1e3:>10.2f} {ratio:>9.2f}x   (first call on a new graph "
            f"{first * 1e3:.1f} ms)"
        )
        summary.append(f"n={n}: {ours * 1e3:.2f} ms, {ratio:.2f}x the nearest-place walk")
    print("summary: travel over places " + "; ".join(summary))


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--objects", type=int, nargs="+", default=[50, 200, 1000])
    parser.add_argument("--side", type=float, default=20.0, help="floor side in metres")
    parser.add_argument("--seed", type=int, default=3)
    args = parser.parse_args()
    main(args.objects, args.side, args.seed)

"""Small scene builders and oracles shared by the matcher tests (plain functions, seeded generators)."""

from __future__ import annotations

import itertools
from collections.abc import Sequence

import numpy as np

from matcher import MapState, MatchParameters, Observation, build_map_state


def obs(
    ident: str,
    label: str,
    position: Sequence[float],
    embedding: Sequence[float] | np.ndarray | None = None,
    view_count: int = 1,
) -> Observation:
    """An observation with float arrays built from plain lists."""
    return Observation(
        id=ident,
        semantic_label=label,
        position=np.asarray(position, dtype=np.float64),
        embedding=None if embedding is None else np.asarray(embedding, dtype=np.float64),
        view_count=view_count,
    )


def random_session(
    rng: np.random.Generator,
    n: int,
    *,
    prefix: str = "o",
    kinds: int = 3,
    dim: int = 4,
    with_embeddings: bool = True,
    centres: np.ndarray | None = None,
) -> list[Observation]:
    """``n`` observations of two classes drawn from ``kinds`` well-separated looks, in a 10 m square."""
    if centres is None:
        centres = np.eye(kinds, dim) * 5.0
    out = []
    for k in range(n):
        kind = int(rng.integers(0, kinds))
        embedding = centres[kind] + rng.normal(size=dim) * 0.05 if with_embeddings else None
        out.append(
            obs(
                f"{prefix}{k}",
                "chair" if kind % 2 == 0 else "table",
                [*rng.uniform(0, 10, size=2), 0.0],
                embedding,
                int(rng.integers(1, 4)),
            )
        )
    return out


def random_map(rng: np.random.Generator, m: int, params: MatchParameters, **kwargs: object) -> MapState:
    """A map built from a random first session of ``m`` observations (object ids ``m0``, ``m1`` ...)."""
    first = random_session(rng, m, prefix="m", **kwargs)  # type: ignore[arg-type]
    return build_map_state(first, params)


def brute_force_assignment(cost: np.ndarray, allowed: np.ndarray) -> tuple[int, float]:
    """Best (number of pairs, total cost) over all one-to-one assignments of allowed pairs: most pairs first."""
    n, m = cost.shape
    best = (0, 0.0)
    for size in range(1, min(n, m) + 1):
        found = False
        for rows in itertools.combinations(range(n), size):
            for cols in itertools.permutations(range(m), size):
                if all(allowed[r, c] for r, c in zip(rows, cols, strict=True)):
                    total = float(sum(cost[r, c] for r, c in zip(rows, cols, strict=True)))
                    if not found or total < best[1]:
                        best = (size, total)
                        found = True
        if not found:
            break
    return best

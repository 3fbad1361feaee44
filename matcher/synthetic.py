"""Synthetic two-scan scenes with the cluster structure of a reference ground-truth file.

No dataset of the paper can be downloaded here, so tests, the γ sweep and benchmarks need scenes whose truth
is known. Each ground-truth cluster gets a random embedding centre (clusters ``separation`` apart on
average), each node a noisy copy of it (about ``noise`` from the centre); nodes sit in a room, and an object
seen in both scans moves a little between them. Everything is drawn from the generator passed in.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from matcher.ground_truth import ReferenceGroundTruth
from matcher.types import FloatArray, Observation


@dataclass(frozen=True)
class SyntheticScene:
    """Two scans and their truth. ``*_truth`` map observation ids to physical object keys."""

    reference_observations: tuple[Observation, ...]
    session_observations: tuple[Observation, ...]
    reference_truth: dict[str, str]
    session_truth: dict[str, str]


def scene_from_reference_ground_truth(
    truth: ReferenceGroundTruth,
    *,
    rng: np.random.Generator,
    dim: int = 32,
    classes: int = 3,
    separation: float = 4.0,
    noise: float = 0.3,
    room: tuple[float, float] = (20.0, 15.0),
    move: float = 0.3,
) -> SyntheticScene:
    """Draw a two-scan scene that has exactly ``truth``'s clusters, absences and new nodes.

    Ground-truth clusters (and the unlisted nodes, each its own kind) are spread over ``classes`` semantic
    classes round-robin, so kinds of one class must be told apart by looks. The i-th old and i-th new node of
    a cluster are the same physical object; surplus nodes are absent or new. Unlisted nodes get ids
    ``gone-<k>`` (scan 0) and ``extra-<k>`` (scan 1).
    """
    listed_old = sum(len(old) for old, _ in truth.clusters.values())
    listed_new = sum(len(new) for _, new in truth.clusters.values())
    gone = truth.old_num_nodes - listed_old
    extra = truth.new_num_nodes - listed_new
    kinds = len(truth.clusters) + gone + extra
    centres = rng.normal(size=(kinds, dim))
    # Random directions in high dimension are nearly orthogonal: radius s/√2 puts centres about s apart.
    centres *= (separation / np.sqrt(2.0)) / np.linalg.norm(centres, axis=1, keepdims=True)
    width, depth = room

    def node(node_id: str, kind: int, position: FloatArray) -> Observation:
        embedding = centres[kind] + rng.normal(size=dim) * (noise / np.sqrt(dim))
        return Observation(
            id=node_id,
            semantic_label=f"class{kind % classes}",
            position=position,
            embedding=embedding,
            view_count=int(rng.integers(1, 6)),
        )

    def spot() -> FloatArray:
        return np.array([rng.uniform(0, width), rng.uniform(0, depth), 0.5])

    old_obs: list[Observation] = []
    new_obs: list[Observation] = []
    old_truth: dict[str, str] = {}
    new_truth: dict[str, str] = {}
    for kind, (key, (old_ids, new_ids)) in enumerate(sorted(truth.clusters.items())):
        for i in range(max(len(old_ids), len(new_ids))):
            place = spot()
            physical = f"{key}/{i}"
            if i < len(old_ids):
                old_obs.append(node(old_ids[i], kind, place))
                old_truth[old_ids[i]] = physical if i < len(new_ids) else f"{physical}/gone"
            if i < len(new_ids):
                moved = place + np.array([*rng.normal(size=2) * move, 0.0]) if i < len(old_ids) else spot()
                new_obs.append(node(new_ids[i], kind, moved))
                new_truth[new_ids[i]] = physical if i < len(old_ids) else f"{physical}/new"
    for k in range(gone):
        old_obs.append(node(f"gone-{k}", len(truth.clusters) + k, spot()))
        old_truth[f"gone-{k}"] = f"gone/{k}"
    for k in range(extra):
        new_obs.append(node(f"extra-{k}", len(truth.clusters) + gone + k, spot()))
        new_truth[f"extra-{k}"] = f"extra/{k}"
    return SyntheticScene(tuple(old_obs), tuple(new_obs), old_truth, new_truth)

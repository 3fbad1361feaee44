"""The paper's baseline without clustering ("w/o cluster"), kept for ablations.

Each observation, in turn (by id), takes the nearest (by travel distance) still unmatched map object of its
class whose own node embedding is within γ of the observation's. Without embeddings on either side only the
class and the travel-distance gate restrict it. Nothing is shared between identical objects, so the first
observation of twenty identical chairs grabs whichever chair is nearest to it even when that leaves the next
chair a long walk: the case REACT's joint assignment avoids.

It returns a change set of the same shape as ``match_session``: new objects each start a cluster of their
own, matched objects stay in theirs.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.spatial.distance import cdist

from matcher.travel import EuclideanTravel, TravelMetric
from matcher.types import (
    ChangeSet,
    ClusterUpdate,
    CoveredRegion,
    Decision,
    DecisionKind,
    FloatArray,
    MapObject,
    MapState,
    Match,
    MatchParameters,
    NewObject,
    ObjectState,
    Observation,
)
from matcher.validation import IntArray, prepare_map, prepare_observations


def greedy_match_session(
    observations: Sequence[Observation],
    map_state: MapState,
    params: MatchParameters | None = None,
    *,
    covered_region: CoveredRegion | None = None,
    travel: TravelMetric | None = None,
) -> ChangeSet:
    """Match a session against the map with the greedy nearest-object baseline; same arguments as REACT's."""
    params = params or MatchParameters()
    obs = prepare_observations(observations)
    pmap = prepare_map(map_state, dim=obs.dim, dim_source=obs.dim_source, check_object_embeddings=True)
    metric = travel if travel is not None else EuclideanTravel(planar=params.planar)
    gamma = params.visual_threshold
    gate = params.max_travel_distance

    n = len(obs.observations)
    matched_object = np.full(n, -1, dtype=np.intp)
    travel_of = np.full(n, np.nan)
    visual_of: list[float | None] = [None] * n
    taken = np.zeros(len(pmap.objects), dtype=bool)
    for label, rows_list in obs.by_class.items():
        cols_list = pmap.objects_by_class.get(label, [])
        if not cols_list:
            continue
        rows = np.asarray(rows_list, dtype=np.intp)
        cols = np.asarray(cols_list, dtype=np.intp)
        distance = metric.pairwise(obs.positions[rows], pmap.positions[cols])
        allowed = np.isfinite(distance)
        if gate is not None:
            allowed &= distance <= gate
        visual = _node_visual_distances(observations=obs.observations, rows=rows, objects=pmap.objects, cols=cols)
        allowed &= np.isnan(visual) | (visual <= gamma)
        free = np.ones(cols.size, dtype=bool)
        for r in range(rows.size):
            candidates = allowed[r] & free
            if not candidates.any():
                continue
            c = int(np.argmin(np.where(candidates, distance[r], np.inf)))
            free[c] = False
            k, i = int(rows[r]), int(cols[c])
            matched_object[k] = i
            travel_of[k] = distance[r, c]
            visual_of[k] = None if np.isnan(visual[r, c]) else float(visual[r, c])
            taken[i] = True

    matched: list[Match] = []
    new: list[NewObject] = []
    decisions: list[Decision] = []
    updates: list[ClusterUpdate] = []
    members: dict[str, list[int]] = {}
    for k, observation in enumerate(obs.observations):
        i = int(matched_object[k])
        if i >= 0:
            obj = pmap.objects[i]
            matched.append(Match(observation.id, obj.id, float(travel_of[k]), visual_of[k]))
            decisions.append(
                Decision(
                    DecisionKind.MATCHED,
                    observation.id,
                    obj.id,
                    visual_of[k],
                    float(travel_of[k]),
                    float(travel_of[k]),
                    "greedy: nearest free object of its class within γ",
                )
            )
            members.setdefault(obj.cluster_id, []).append(k)
        else:
            key = f"new:{len(new)}"
            new.append(NewObject(observation.id, key))
            decisions.append(
                Decision(DecisionKind.NEW, observation.id, None, reason="greedy: no free object of its class within γ")
            )
            row = obs.embedding_row[k]
            updates.append(
                ClusterUpdate(
                    key=key,
                    map_cluster_id=None,
                    semantic_label=observation.semantic_label,
                    observation_ids=(observation.id,),
                    embedding=None if row < 0 else obs.embeddings[row].copy(),
                    view_count=int(obs.view_counts[k]),
                    visual_distance=None,
                )
            )
    cluster_by_id = {c.id: c for c in pmap.clusters}
    for cluster_id, ks in members.items():
        cluster = cluster_by_id[cluster_id]
        vectors: list[FloatArray] = []
        weights: list[float] = []
        if cluster.embedding is not None:
            vectors.append(np.asarray(cluster.embedding, dtype=np.float64))
            weights.append(float(cluster.view_count))
        for k in ks:
            if obs.embedding_row[k] >= 0:
                vectors.append(obs.embeddings[obs.embedding_row[k]])
                weights.append(float(obs.view_counts[k]))
        w = np.asarray(weights)
        updates.append(
            ClusterUpdate(
                key=cluster_id,
                map_cluster_id=cluster_id,
                semantic_label=cluster.semantic_label,
                observation_ids=tuple(obs.observations[k].id for k in ks),
                embedding=(w @ np.stack(vectors)) / w.sum() if vectors else None,
                view_count=cluster.view_count + int(obs.view_counts[ks].sum()),
                visual_distance=None,
            )
        )

    free_objects = np.flatnonzero(~taken)
    inside = (
        np.ones(free_objects.size, dtype=bool)
        if covered_region is None
        else covered_region.contains(pmap.positions[free_objects])
    )
    absent: list[str] = []
    unobserved: list[str] = []
    for i, seen_possible in zip(free_objects.tolist(), inside.tolist(), strict=True):
        obj = pmap.objects[i]
        if seen_possible and obj.state != ObjectState.ABSENT:
            absent.append(obj.id)
            decisions.append(Decision(DecisionKind.ABSENT, None, obj.id, reason="greedy: no observation took it"))
        elif not seen_possible and obj.state == ObjectState.PRESENT:
            unobserved.append(obj.id)
            decisions.append(
                Decision(DecisionKind.UNOBSERVED, None, obj.id, reason="outside the session's covered region")
            )
    return ChangeSet(
        matched=tuple(matched),
        absent=tuple(absent),
        new=tuple(new),
        unobserved=tuple(unobserved),
        clusters=tuple(sorted(updates, key=lambda u: u.key)),
        visual_threshold=float(gamma),
        decisions=tuple(decisions),
        max_travel_distance=gate,
    )


def _node_visual_distances(
    *, observations: Sequence[Observation], rows: IntArray, objects: Sequence[MapObject], cols: IntArray
) -> FloatArray:
    """Node-to-node embedding distances (len(rows), len(cols)); NaN where either side has no embedding."""
    out = np.full((rows.size, cols.size), np.nan)
    obs_vectors = [observations[int(k)].embedding for k in rows]
    obj_vectors = [objects[int(i)].embedding for i in cols]
    obs_with = [r for r, e in enumerate(obs_vectors) if e is not None]
    obj_with = [c for c, e in enumerate(obj_vectors) if e is not None]
    if obs_with and obj_with:
        a = np.stack([np.asarray(obs_vectors[r], dtype=np.float64) for r in obs_with])
        b = np.stack([np.asarray(obj_vectors[c], dtype=np.float64) for c in obj_with])
        out[np.ix_(obs_with, obj_with)] = cdist(a, b)
    return out

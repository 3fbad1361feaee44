"""Apply a change set to a map state in memory: what the graph store does, minus the database.

Used to chain sessions in evaluation and tests, to build a map from a first session, and by anything that
needs "the map after this session" without a round trip to Postgres (online mode's provisional view). The
store must reach the same state; this is the executable statement of what a change set means.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import replace
from typing import TypeVar

from matcher.errors import InvalidInputError
from matcher.types import (
    ChangeSet,
    ClusterUpdate,
    MapCluster,
    MapObject,
    MapState,
    MatchParameters,
    ObjectState,
    Observation,
    bbox_extent,
)

_T = TypeVar("_T")


def apply_to_map_state(
    map_state: MapState,
    observations: Sequence[Observation],
    change_set: ChangeSet,
    *,
    new_object_id: Callable[[Observation], str] | None = None,
    new_cluster_id: Callable[[ClusterUpdate], str] | None = None,
) -> MapState:
    """The map after ``change_set`` (computed from ``observations`` against ``map_state``).

    Matched objects move to the observation's position, take its embedding and extent (when it has them) and view count,
    and become present; absent and unobserved objects change state and keep everything else. New objects get
    ids from ``new_object_id`` and new clusters from ``new_cluster_id``; by default ``object-<n>`` and
    ``cluster-<n>``, numbered on from the map's size, so replays are deterministic. Absorbed clusters
    disappear and their objects move to the cluster that absorbed them.
    """
    obs_by_id = {o.id: o for o in observations}
    objects = {o.id: o for o in map_state.objects}
    clusters = {c.id: c for c in map_state.clusters}
    next_object = _id_counter("object", len(objects), set(objects))
    next_cluster = _id_counter("cluster", len(clusters), set(clusters))

    cluster_of_key: dict[str, str] = {}
    for update in change_set.clusters:
        if update.map_cluster_id is not None:
            if update.map_cluster_id not in clusters:
                raise InvalidInputError(f"change_set.clusters names unknown map cluster {update.map_cluster_id!r}")
            cluster_of_key[update.key] = update.map_cluster_id
        else:
            cluster_of_key[update.key] = new_cluster_id(update) if new_cluster_id else next_cluster()
    cluster_of_obs = {oid: cluster_of_key[u.key] for u in change_set.clusters for oid in u.observation_ids}

    absorbed = dict(change_set.cluster_merges)
    for source, target in absorbed.items():
        if source not in clusters or target not in clusters:
            raise InvalidInputError(f"change_set.cluster_merges names unknown cluster in {(source, target)!r}")

    for match in change_set.matched:
        obs = _lookup(obs_by_id, match.observation_id, "change_set.matched observation")
        obj = _lookup(objects, match.object_id, "change_set.matched object")
        objects[obj.id] = replace(
            obj,
            position=obs.position,
            embedding=obs.embedding if obs.embedding is not None else obj.embedding,
            view_count=obs.view_count,
            extent=bbox_extent(obs.bbox) if obs.bbox is not None else obj.extent,
            oriented_size=obs.bbox.oriented_size if obs.bbox is not None else obj.oriented_size,
            state=ObjectState.PRESENT,
            cluster_id=cluster_of_obs.get(obs.id, absorbed.get(obj.cluster_id, obj.cluster_id)),
        )
    for object_id in change_set.absent:
        obj = _lookup(objects, object_id, "change_set.absent object")
        objects[object_id] = replace(obj, state=ObjectState.ABSENT)
    for object_id in change_set.unobserved:
        obj = _lookup(objects, object_id, "change_set.unobserved object")
        objects[object_id] = replace(obj, state=ObjectState.UNOBSERVED)
    for item in change_set.new:
        obs = _lookup(obs_by_id, item.observation_id, "change_set.new observation")
        object_id = new_object_id(obs) if new_object_id else next_object()
        if object_id in objects:
            raise InvalidInputError(f"new object id {object_id!r} already exists in the map")
        objects[object_id] = MapObject(
            id=object_id,
            cluster_id=cluster_of_key[item.cluster_key],
            semantic_label=obs.semantic_label,
            position=obs.position,
            state=ObjectState.PRESENT,
            embedding=obs.embedding,
            view_count=obs.view_count,
            extent=bbox_extent(obs.bbox),
            oriented_size=None if obs.bbox is None else obs.bbox.oriented_size,
        )
    for object_id, obj in list(objects.items()):
        if obj.cluster_id in absorbed:
            objects[object_id] = replace(obj, cluster_id=absorbed[obj.cluster_id])

    for source in absorbed:
        del clusters[source]
    for update in change_set.clusters:
        cid = cluster_of_key[update.key]
        clusters[cid] = MapCluster(
            id=cid, semantic_label=update.semantic_label, embedding=update.embedding, view_count=update.view_count
        )
    return MapState(
        objects=tuple(sorted(objects.values(), key=lambda o: o.id)),
        clusters=tuple(sorted(clusters.values(), key=lambda c: c.id)),
    )


def build_map_state(
    observations: Sequence[Observation],
    params: MatchParameters | None = None,
    *,
    object_id: Callable[[Observation], str] | None = None,
) -> MapState:
    """A map made from one first session: its observations clustered, each one a new object.

    ``object_id`` names the objects (default: the observation's own id, which is what the reference
    evaluator needs, since its ground truth speaks of the first session's node ids).
    """
    from matcher.matching import match_session

    change_set = match_session(observations, MapState(), params)
    return apply_to_map_state(MapState(), observations, change_set, new_object_id=object_id or (lambda obs: obs.id))


def _lookup(table: dict[str, _T], key: str, what: str) -> _T:
    if key not in table:
        raise InvalidInputError(f"{what} {key!r} is unknown")
    return table[key]


def _id_counter(prefix: str, start: int, taken: set[str]) -> Callable[[], str]:
    """Sequential ids ``<prefix>-<n>`` that skip any already in ``taken`` (or handed out)."""
    state = {"n": start}

    def next_id() -> str:
        while f"{prefix}-{state['n']}" in taken:
            state["n"] += 1
        value = f"{prefix}-{state['n']}"
        state["n"] += 1
        taken.add(value)
        return value

    return next_id

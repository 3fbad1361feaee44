"""The map state the matcher runs against, and the atomic application of a matcher change set.

``apply_change_set`` writes everything a change set implies — object states and positions, position histories,
cluster embeddings and merges, new objects and clusters, attributes, the change-set row and its audit
decisions, the session's place in the map's order — in the caller's transaction: all of it lands or none.
"""

from __future__ import annotations

import uuid
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from sqlalchemy import func, insert, select, update
from sqlalchemy.orm import Session

from graph_store.errors import InvalidDataError, NotFoundError
from graph_store.models import (
    Attribute,
    ChangeSetRow,
    Cluster,
    Decision,
    DecisionKindDb,
    Map,
    MapObjectRow,
    MappingSession,
    ObjectStateDb,
    Observation,
    PositionHistory,
    SessionStatus,
)
from graph_store.records import AppliedChangeSet, AttributeWrite
from graph_store.sessions import _require_open
from graph_store.vectors import as_vector, ensure_hnsw_indexes
from matcher import ChangeSet, MapCluster, MapObject, MapState, ObjectState


def _vector_or_none(values: Any) -> np.ndarray[Any, np.dtype[np.float64]] | None:
    return None if values is None else as_vector(values).astype(np.float64)


def get_map_state(session: Session, *, map_id: uuid.UUID) -> MapState:
    """Every object of the map (absent and unobserved ones too) and its live clusters, as matcher values."""
    if session.get(Map, map_id) is None:
        raise NotFoundError(f"map {map_id} does not exist")
    objects = session.scalars(select(MapObjectRow).where(MapObjectRow.map_id == map_id).order_by(MapObjectRow.id)).all()
    clusters = session.scalars(
        select(Cluster).where(Cluster.map_id == map_id, Cluster.merged_into_id.is_(None)).order_by(Cluster.id)
    ).all()
    return MapState(
        objects=tuple(
            MapObject(
                id=str(o.id),
                cluster_id=str(o.cluster_id),
                semantic_label=o.semantic_label,
                position=np.array([o.x, o.y, o.z], dtype=np.float64),
                state=ObjectState(o.state.value),
                embedding=_vector_or_none(o.embedding),
                # Objects of image-less sessions (plain Spark-DSG graphs) have no views; the matcher weighs
                # every sighting at least once, as service.convert.matcher_observations does.
                view_count=max(o.view_count, 1),
                extent=None if o.extent is None else np.asarray(o.extent, dtype=np.float64),
            )
            for o in objects
        ),
        clusters=tuple(
            MapCluster(
                id=str(c.id),
                semantic_label=c.semantic_label,
                embedding=_vector_or_none(c.embedding),
                view_count=max(c.view_count, 1),
            )
            for c in clusters
        ),
    )


def _extent(obs: Observation) -> list[float] | None:
    """An observation's bounding-box side lengths, as the object row keeps them (None without a box)."""
    if obs.bbox_min is None or obs.bbox_max is None:
        return None
    return [float(high - low) for low, high in zip(obs.bbox_min, obs.bbox_max, strict=True)]


def _uuid(value: str, what: str) -> uuid.UUID:
    try:
        return uuid.UUID(value)
    except ValueError as exc:
        raise InvalidDataError(f"{what} {value!r} is not a UUID") from exc


def _dim_of(vector: np.ndarray[Any, Any] | None) -> int | None:
    return None if vector is None else int(vector.shape[0])


def apply_change_set(
    session: Session,
    *,
    session_id: uuid.UUID,
    change_set: ChangeSet,
    embedding_model_id: int | None = None,
    attributes: Sequence[AttributeWrite] = (),
    parameters: Mapping[str, Any] | None = None,
) -> AppliedChangeSet:
    """Apply the change set of an open session to its map and mark the session applied.

    The caller holds the map lock (``lock_map``) from before it read the map state, and owns the transaction:
    on any error raised here, rolling back leaves the database exactly as it was.
    """
    # Lock and re-read the session row: another replica may have applied it since this transaction loaded it.
    mapping_session = session.get(MappingSession, session_id, populate_existing=True, with_for_update=True)
    if mapping_session is None:
        raise NotFoundError(f"session {session_id} does not exist")
    _require_open(mapping_session)
    map_id = mapping_session.map_id
    map_row = session.get(Map, map_id)
    assert map_row is not None  # the foreign key guarantees it
    sequence = map_row.applied_sessions + 1

    observations = {
        o.symbol: o for o in session.scalars(select(Observation).where(Observation.session_id == session_id))
    }

    def observation(symbol: str) -> Observation:
        found = observations.get(symbol)
        if found is None:
            raise InvalidDataError(f"change set names observation {symbol!r}, which session {session_id} lacks")
        return found

    map_objects = {o.id: o for o in session.scalars(select(MapObjectRow).where(MapObjectRow.map_id == map_id))}

    def map_object(object_id: str) -> MapObjectRow:
        found = map_objects.get(_uuid(object_id, "object id"))
        if found is None:
            raise InvalidDataError(f"change set names object {object_id}, which map {map_id} lacks")
        return found

    # Clusters first: new objects need their cluster ids.
    cluster_ids: dict[str, uuid.UUID] = {}
    for update_ in change_set.clusters:
        embedding = None if update_.embedding is None else as_vector(update_.embedding)
        if update_.map_cluster_id is not None:
            row = session.get(Cluster, _uuid(update_.map_cluster_id, "cluster id"))
            if row is None or row.map_id != map_id:
                raise InvalidDataError(f"change set names cluster {update_.map_cluster_id}, which map {map_id} lacks")
        else:
            row = Cluster(map_id=map_id, semantic_label=update_.semantic_label)
            session.add(row)
        row.embedding = embedding
        row.embedding_dim = _dim_of(embedding)
        row.view_count = update_.view_count
        row.updated_session_id = session_id
        session.flush()
        cluster_ids[update_.key] = row.id

    for absorbed, into in change_set.cluster_merges:
        absorbed_id, into_id = _uuid(absorbed, "cluster id"), _uuid(into, "cluster id")
        session.execute(update(Cluster).where(Cluster.id == absorbed_id).values(merged_into_id=into_id))
        session.execute(update(MapObjectRow).where(MapObjectRow.cluster_id == absorbed_id).values(cluster_id=into_id))
        for obj in map_objects.values():
            if obj.cluster_id == absorbed_id:
                obj.cluster_id = into_id

    object_ids: dict[str, uuid.UUID] = {}
    history: list[dict[str, Any]] = []

    def record(obj: MapObjectRow, state: ObjectStateDb, obs: Observation | None) -> None:
        history.append(
            {
                "object_id": obj.id,
                "session_id": session_id,
                "sequence": sequence,
                "state": state,
                "x": obj.x,
                "y": obj.y,
                "z": obj.z,
                "observation_id": obs.id if obs else None,
            }
        )

    touched: set[uuid.UUID] = set()

    def touch(obj: MapObjectRow) -> None:
        if obj.id in touched:
            raise InvalidDataError(f"change set decides object {obj.id} twice")
        touched.add(obj.id)

    for match in change_set.matched:
        obs, obj = observation(match.observation_id), map_object(match.object_id)
        touch(obj)
        obj.state = ObjectStateDb.PRESENT
        obj.x, obj.y, obj.z = obs.x, obs.y, obs.z
        obj.embedding, obj.embedding_dim = obs.embedding, obs.embedding_dim
        obj.view_count = obs.view_count
        obj.extent = _extent(obs) or obj.extent
        obj.last_seen_session_id = session_id
        obj.updated_at = func.now()
        obs.object_id = obj.id
        object_ids[obs.symbol] = obj.id
        record(obj, ObjectStateDb.PRESENT, obs)

    for state, object_id_list in (
        (ObjectStateDb.ABSENT, change_set.absent),
        (ObjectStateDb.UNOBSERVED, change_set.unobserved),
    ):
        for object_id in object_id_list:
            obj = map_object(object_id)
            touch(obj)
            obj.state = state
            obj.updated_at = func.now()
            record(obj, state, None)

    for new in change_set.new:
        obs = observation(new.observation_id)
        if obs.object_id is not None or obs.symbol in object_ids:
            raise InvalidDataError(f"observation {obs.symbol} is both matched and new")
        cluster_id = cluster_ids.get(new.cluster_key)
        if cluster_id is None:
            raise InvalidDataError(f"new object {obs.symbol} joins cluster {new.cluster_key!r}, not in the change set")
        obj = MapObjectRow(
            id=uuid.uuid4(),
            map_id=map_id,
            cluster_id=cluster_id,
            semantic_label=obs.semantic_label,
            state=ObjectStateDb.PRESENT,
            x=obs.x,
            y=obs.y,
            z=obs.z,
            embedding=obs.embedding,
            embedding_dim=obs.embedding_dim,
            view_count=obs.view_count,
            extent=_extent(obs),
            first_session_id=session_id,
            last_seen_session_id=session_id,
        )
        session.add(obj)
        map_objects[obj.id] = obj
        obs.object_id = obj.id
        object_ids[obs.symbol] = obj.id
        record(obj, ObjectStateDb.PRESENT, obs)
    session.flush()

    if history:
        session.execute(insert(PositionHistory), history)

    for dim in {_dim_of(as_vector(a.vector)) for a in attributes if a.vector is not None}:
        ensure_hnsw_indexes(session, dim=dim or 0, tables=("attribute",))
    for write in attributes:
        session.add(_attribute_row(write, map_id, session_id, object_ids, cluster_ids, map_objects))

    change_row = ChangeSetRow(
        session_id=session_id,
        map_id=map_id,
        sequence=sequence,
        visual_threshold=change_set.visual_threshold,
        embedding_model_id=embedding_model_id,
        matched_count=len(change_set.matched),
        absent_count=len(change_set.absent),
        new_count=len(change_set.new),
        unobserved_count=len(change_set.unobserved),
        total_travel_distance=change_set.total_travel_distance,
        parameters=dict(parameters or {}),
    )
    session.add(change_row)
    session.flush()
    decisions = [
        {
            "change_set_id": change_row.id,
            "kind": DecisionKindDb(d.kind.value),
            "observation_id": observations[d.observation_id].id if d.observation_id in observations else None,
            "object_id": _uuid(d.object_id, "object id") if d.object_id else object_ids.get(d.observation_id or ""),
            "visual_distance": d.visual_distance,
            "travel_distance": d.travel_distance,
            "cost": d.cost,
            "reason": d.reason,
            "size_difference": d.size_difference,
            "unmatched_cost": d.unmatched_cost,
            "nearest_travel_distance": d.nearest_travel_distance,
            "novelty": d.novelty,
        }
        for d in change_set.decisions
    ]
    if decisions:
        session.execute(insert(Decision), decisions)

    mapping_session.status = SessionStatus.APPLIED
    mapping_session.sequence = sequence
    mapping_session.applied_at = func.now()
    mapping_session.ended_at = mapping_session.ended_at or func.now()
    map_row.applied_sessions = sequence
    session.flush()
    return AppliedChangeSet(
        change_set_id=change_row.id,
        session_id=session_id,
        sequence=sequence,
        object_ids=object_ids,
        cluster_ids=cluster_ids,
    )


def _attribute_row(
    write: AttributeWrite,
    map_id: uuid.UUID,
    session_id: uuid.UUID,
    object_ids: Mapping[str, uuid.UUID],
    cluster_ids: Mapping[str, uuid.UUID],
    map_objects: Mapping[uuid.UUID, MapObjectRow],
) -> Attribute:
    owners = [write.observation_symbol, write.object_id, write.cluster_key]
    if sum(owner is not None for owner in owners) != 1:
        raise InvalidDataError(f"attribute {write.key!r} needs exactly one owner (observation, object or cluster)")
    object_id: uuid.UUID | None = None
    cluster_id: uuid.UUID | None = None
    if write.observation_symbol is not None:
        object_id = object_ids.get(write.observation_symbol)
        if object_id is None:
            raise InvalidDataError(
                f"attribute {write.key!r} names observation {write.observation_symbol!r}, "
                "which this change set neither matched nor added"
            )
    elif write.object_id is not None:
        if write.object_id not in map_objects:
            raise InvalidDataError(f"attribute {write.key!r} names object {write.object_id}, which map {map_id} lacks")
        object_id = write.object_id
    else:
        assert write.cluster_key is not None
        cluster_id = cluster_ids.get(write.cluster_key)
        if cluster_id is None:
            raise InvalidDataError(
                f"attribute {write.key!r} names cluster {write.cluster_key!r}, not in the change set"
            )
    if write.value is None and write.vector is None:
        raise InvalidDataError(f"attribute {write.key!r} has neither a value nor a vector")
    vector = None if write.vector is None else as_vector(write.vector)
    if vector is not None and not np.all(np.isfinite(vector)):
        raise InvalidDataError(f"attribute {write.key!r} vector contains NaN or infinite values")
    return Attribute(
        map_id=map_id,
        object_id=object_id,
        cluster_id=cluster_id,
        key=write.key,
        value=write.value,
        vector=vector,
        vector_dim=_dim_of(vector),
        provenance=write.provenance,
        source_session_id=session_id,
    )

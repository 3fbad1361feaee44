"""The map state the matcher runs against, and the atomic application of a matcher change set.

``apply_change_set`` writes everything a change set implies — object states and positions, position histories,
cluster embeddings and merges, new objects and clusters, attributes, the change-set row and its audit
decisions, the session's place in the map's order — in the caller's transaction: all of it lands or none.
"""

from __future__ import annotations

import uuid
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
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
from graph_store.vectors import as_vector, binary, ensure_hnsw_indexes, from_binary
from matcher import ChangeSet, MapCluster, MapObject, MapState, Match, NewObject, ObjectState


def _binary_vector_or_none(data: bytes | None) -> np.ndarray[Any, np.dtype[np.float64]] | None:
    return None if data is None else from_binary(data).astype(np.float64)


def get_map_state(session: Session, *, map_id: uuid.UUID) -> MapState:
    """Every object of the map (absent and unobserved ones too) and its live clusters, as matcher values."""
    if session.get(Map, map_id) is None:
        raise NotFoundError(f"map {map_id} does not exist")
    # Plain rows with the embeddings in pgvector's binary form: parsing their text, and building an ORM object per
    # row, were most of this read, which an online session makes on every snapshot.
    objects = session.execute(
        select(
            MapObjectRow.id,
            MapObjectRow.cluster_id,
            MapObjectRow.semantic_label,
            MapObjectRow.x,
            MapObjectRow.y,
            MapObjectRow.z,
            MapObjectRow.state,
            binary(MapObjectRow.embedding),
            MapObjectRow.view_count,
            MapObjectRow.extent,
            MapObjectRow.oriented_size,
        )
        .where(MapObjectRow.map_id == map_id)
        .order_by(MapObjectRow.id)
    ).all()
    clusters = session.execute(
        select(Cluster.id, Cluster.semantic_label, binary(Cluster.embedding), Cluster.view_count)
        .where(Cluster.map_id == map_id, Cluster.merged_into_id.is_(None))
        .order_by(Cluster.id)
    ).all()
    return MapState(
        objects=tuple(
            MapObject(
                id=str(object_id),
                cluster_id=str(cluster_id),
                semantic_label=label,
                position=np.array([x, y, z], dtype=np.float64),
                state=ObjectState(state.value),
                embedding=_binary_vector_or_none(embedding),
                # Objects of image-less sessions (plain Spark-DSG graphs) have no views; the matcher weighs
                # every sighting at least once, as service.convert.matcher_observations does.
                view_count=max(view_count, 1),
                extent=None if extent is None else np.asarray(extent, dtype=np.float64),
                oriented_size=None if oriented is None else np.asarray(oriented, dtype=np.float64),
            )
            for object_id, cluster_id, label, x, y, z, state, embedding, view_count, extent, oriented in objects
        ),
        clusters=tuple(
            MapCluster(
                id=str(cluster_id),
                semantic_label=label,
                embedding=_binary_vector_or_none(embedding),
                view_count=max(view_count, 1),
            )
            for cluster_id, label, embedding, view_count in clusters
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
    apply = _Application.start(session, session_id)
    apply.clusters(change_set)  # first: new objects need their cluster ids
    apply.cluster_merges(change_set.cluster_merges)
    apply.matched(change_set.matched)
    apply.state_changes(ObjectStateDb.ABSENT, change_set.absent)
    apply.state_changes(ObjectStateDb.UNOBSERVED, change_set.unobserved)
    apply.new(change_set.new)
    apply.history()
    apply.attributes(attributes)
    change_set_id = apply.audit(change_set, embedding_model_id, parameters)
    apply.finish()
    return AppliedChangeSet(
        change_set_id=change_set_id,
        session_id=session_id,
        sequence=apply.sequence,
        object_ids=apply.object_ids,
        cluster_ids=apply.cluster_ids,
    )


@dataclass
class _Application:
    """One change set being applied: the locked session and map rows, and what the steps have written so far."""

    db: Session
    session_id: uuid.UUID
    mapping_session: MappingSession
    map_row: Map
    observations: dict[str, Observation]
    map_objects: dict[uuid.UUID, MapObjectRow]
    #: The session's place in the map's applied order.
    sequence: int
    cluster_ids: dict[str, uuid.UUID] = field(default_factory=dict)
    object_ids: dict[str, uuid.UUID] = field(default_factory=dict)
    history_rows: list[dict[str, Any]] = field(default_factory=list)
    touched: set[uuid.UUID] = field(default_factory=set)

    @classmethod
    def start(cls, db: Session, session_id: uuid.UUID) -> _Application:
        """Lock and re-read the session row (another replica may have applied it since this transaction loaded
        it), then load the session's observations and the map's objects."""
        mapping_session = db.get(MappingSession, session_id, populate_existing=True, with_for_update=True)
        if mapping_session is None:
            raise NotFoundError(f"session {session_id} does not exist")
        _require_open(mapping_session)
        map_row = db.get(Map, mapping_session.map_id)
        assert map_row is not None  # the foreign key guarantees it
        observations = {
            o.symbol: o for o in db.scalars(select(Observation).where(Observation.session_id == session_id))
        }
        objects = {o.id: o for o in db.scalars(select(MapObjectRow).where(MapObjectRow.map_id == map_row.id))}
        return cls(db, session_id, mapping_session, map_row, observations, objects, map_row.applied_sessions + 1)

    @property
    def map_id(self) -> uuid.UUID:
        """The session's map."""
        return self.map_row.id

    def observation(self, symbol: str) -> Observation:
        """The session's observation ``symbol`` (InvalidDataError when the session lacks it)."""
        found = self.observations.get(symbol)
        if found is None:
            raise InvalidDataError(f"change set names observation {symbol!r}, which session {self.session_id} lacks")
        return found

    def map_object(self, object_id: str) -> MapObjectRow:
        """The map's object ``object_id`` (InvalidDataError when the map lacks it)."""
        found = self.map_objects.get(_uuid(object_id, "object id"))
        if found is None:
            raise InvalidDataError(f"change set names object {object_id}, which map {self.map_id} lacks")
        return found

    def _touch(self, obj: MapObjectRow) -> None:
        if obj.id in self.touched:
            raise InvalidDataError(f"change set decides object {obj.id} twice")
        self.touched.add(obj.id)

    def _record(self, obj: MapObjectRow, state: ObjectStateDb, obs: Observation | None) -> None:
        self.history_rows.append(
            {
                "object_id": obj.id,
                "session_id": self.session_id,
                "sequence": self.sequence,
                "state": state,
                "x": obj.x,
                "y": obj.y,
                "z": obj.z,
                "observation_id": obs.id if obs else None,
                "observation_symbol": obs.symbol if obs else None,
            }
        )

    def clusters(self, change_set: ChangeSet) -> None:
        """Update the matched clusters and create the new ones (embedding, view count)."""
        for update_ in change_set.clusters:
            embedding = None if update_.embedding is None else as_vector(update_.embedding)
            if update_.map_cluster_id is not None:
                row = self.db.get(Cluster, _uuid(update_.map_cluster_id, "cluster id"))
                if row is None or row.map_id != self.map_id:
                    raise InvalidDataError(
                        f"change set names cluster {update_.map_cluster_id}, which map {self.map_id} lacks"
                    )
            else:
                row = Cluster(map_id=self.map_id, semantic_label=update_.semantic_label)
                self.db.add(row)
            row.embedding = embedding
            row.embedding_dim = _dim_of(embedding)
            row.view_count = update_.view_count
            row.updated_session_id = self.session_id
            self.db.flush()
            self.cluster_ids[update_.key] = row.id

    def cluster_merges(self, merges: Sequence[tuple[str, str]]) -> None:
        """Fold each absorbed cluster into the one it joins, its members with it."""
        for absorbed, into in merges:
            absorbed_id, into_id = _uuid(absorbed, "cluster id"), _uuid(into, "cluster id")
            self.db.execute(update(Cluster).where(Cluster.id == absorbed_id).values(merged_into_id=into_id))
            self.db.execute(
                update(MapObjectRow).where(MapObjectRow.cluster_id == absorbed_id).values(cluster_id=into_id)
            )
            for obj in self.map_objects.values():
                if obj.cluster_id == absorbed_id:
                    obj.cluster_id = into_id

    def matched(self, matches: Sequence[Match]) -> None:
        """Each matched object is present where its observation is, with the observation's embedding and size."""
        for match in matches:
            obs, obj = self.observation(match.observation_id), self.map_object(match.object_id)
            self._touch(obj)
            obj.state = ObjectStateDb.PRESENT
            obj.x, obj.y, obj.z = obs.x, obs.y, obs.z
            obj.embedding, obj.embedding_dim = obs.embedding, obs.embedding_dim
            obj.view_count = obs.view_count
            extent = _extent(obs)
            if extent is not None:
                obj.extent, obj.oriented_size = extent, obs.bbox_oriented_size
            obj.last_seen_session_id = self.session_id
            obj.updated_at = func.now()
            obs.object_id = obj.id
            self.object_ids[obs.symbol] = obj.id
            self._record(obj, ObjectStateDb.PRESENT, obs)

    def state_changes(self, state: ObjectStateDb, object_ids: Sequence[str]) -> None:
        """Objects the session did not see become ``state`` (absent, or unobserved outside its region)."""
        for object_id in object_ids:
            obj = self.map_object(object_id)
            self._touch(obj)
            obj.state = state
            obj.updated_at = func.now()
            self._record(obj, state, None)

    def new(self, new_objects: Sequence[NewObject]) -> None:
        """Each new observation starts an object of the map, in the cluster the change set puts it in."""
        for new in new_objects:
            obs = self.observation(new.observation_id)
            if obs.object_id is not None or obs.symbol in self.object_ids:
                raise InvalidDataError(f"observation {obs.symbol} is both matched and new")
            cluster_id = self.cluster_ids.get(new.cluster_key)
            if cluster_id is None:
                raise InvalidDataError(
                    f"new object {obs.symbol} joins cluster {new.cluster_key!r}, not in the change set"
                )
            obj = MapObjectRow(
                id=uuid.uuid4(),
                map_id=self.map_id,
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
                oriented_size=obs.bbox_oriented_size,
                first_session_id=self.session_id,
                last_seen_session_id=self.session_id,
            )
            self.db.add(obj)
            self.map_objects[obj.id] = obj
            obs.object_id = obj.id
            self.object_ids[obs.symbol] = obj.id
            self._record(obj, ObjectStateDb.PRESENT, obs)
        self.db.flush()

    def history(self) -> None:
        """One position-history row per object the session decided, in one statement."""
        if self.history_rows:
            self.db.execute(insert(PositionHistory), self.history_rows)

    def attributes(self, writes: Sequence[AttributeWrite]) -> None:
        """Store the attributes the session measured (vector indexes first, for new dimensions)."""
        for dim in {_dim_of(as_vector(a.vector)) for a in writes if a.vector is not None}:
            ensure_hnsw_indexes(self.db, dim=dim or 0, tables=("attribute",))
        for write in writes:
            self.db.add(
                _attribute_row(write, self.map_id, self.session_id, self.object_ids, self.cluster_ids, self.map_objects)
            )

    def audit(self, change_set: ChangeSet, embedding_model_id: int | None, parameters: Mapping[str, Any] | None) -> int:
        """The change-set row and one audit record per decision; returns the row's id."""
        change_row = ChangeSetRow(
            session_id=self.session_id,
            map_id=self.map_id,
            sequence=self.sequence,
            visual_threshold=change_set.visual_threshold,
            visual_scale=change_set.visual_scale,
            embedding_model_id=embedding_model_id,
            matched_count=len(change_set.matched),
            absent_count=len(change_set.absent),
            new_count=len(change_set.new),
            unobserved_count=len(change_set.unobserved),
            total_travel_distance=change_set.total_travel_distance,
            parameters=dict(parameters or {}),
        )
        self.db.add(change_row)
        self.db.flush()
        observations, object_ids = self.observations, self.object_ids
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
            self.db.execute(insert(Decision), decisions)
        return change_row.id

    def finish(self) -> None:
        """Mark the session applied at its place in the map's order."""
        sequence = self.sequence
        self.mapping_session.status = SessionStatus.APPLIED
        self.mapping_session.sequence = sequence
        self.mapping_session.applied_at = func.now()
        self.mapping_session.ended_at = self.mapping_session.ended_at or func.now()
        self.map_row.applied_sessions = sequence
        self.db.flush()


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

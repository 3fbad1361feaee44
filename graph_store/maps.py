"""Repository functions for maps, robots and embedding models. They may flush; the caller commits."""

from __future__ import annotations

import uuid
from collections.abc import Mapping
from typing import Any

from sqlalchemy import delete, select
from sqlalchemy.dialects.postgresql import insert
from sqlalchemy.orm import Session

from graph_store.errors import ConflictError, InvalidDataError, NotFoundError
from graph_store.models import EmbeddingModel, Map, Robot
from graph_store.records import MapInfo, ModelInfo
from graph_store.vectors import drop_view_indexes, ensure_hnsw_indexes


def _model_info(row: EmbeddingModel) -> ModelInfo:
    return ModelInfo(id=row.id, name=row.name, version=row.version, dim=row.dim, card=dict(row.card))


def _map_info(session: Session, row: Map) -> MapInfo:
    model = session.get(EmbeddingModel, row.embedding_model_id) if row.embedding_model_id else None
    return MapInfo(
        id=row.id,
        name=row.name,
        description=row.description,
        visual_threshold=row.visual_threshold,
        embedding_model=_model_info(model) if model else None,
        applied_sessions=row.applied_sessions,
        created_at=row.created_at,
        max_travel_distance=row.max_travel_distance,
        retention_sessions=row.retention_sessions,
    )


def ensure_embedding_model(
    session: Session, *, name: str, version: str, dim: int, card: Mapping[str, Any] | None = None
) -> ModelInfo:
    """The stored model ``name``/``version``, added if new; its indexes exist afterwards.

    Safe when several replicas register the same model at once: they all get the one row.
    """
    if dim <= 0:
        raise InvalidDataError(f"embedding model dim must be positive, got {dim}")
    query = select(EmbeddingModel).where(EmbeddingModel.name == name, EmbeddingModel.version == version)
    row = session.scalars(query).one_or_none()
    if row is None:
        # ON CONFLICT waits for a concurrent insert of the same model and then yields to it, where a plain
        # INSERT would fail with a unique violation.
        session.execute(
            insert(EmbeddingModel)
            .values(name=name, version=version, dim=dim, card=dict(card or {}))
            .on_conflict_do_nothing(index_elements=["name", "version"])
        )
        row = session.scalars(query.execution_options(populate_existing=True)).one()
        if row.dim == dim:
            ensure_hnsw_indexes(session, dim=dim)
    if row.dim != dim:
        raise ConflictError(f"embedding model {name} {version} has dim {row.dim}, not {dim}")
    return _model_info(row)


def add_map(
    session: Session,
    *,
    name: str,
    visual_threshold: float,
    description: str = "",
    embedding_model_id: int | None = None,
    max_travel_distance: float | None = None,
    retention_sessions: int | None = None,
) -> MapInfo:
    """Create a map; its name must be new. ``max_travel_distance`` is its sessions' default gate (None: none),
    ``retention_sessions`` its retention policy (None: keep every frame)."""
    if session.scalars(select(Map.id).where(Map.name == name)).first() is not None:
        raise ConflictError(f"a map named {name!r} already exists")
    if embedding_model_id is not None and session.get(EmbeddingModel, embedding_model_id) is None:
        raise NotFoundError(f"embedding model {embedding_model_id} does not exist")
    row = Map(
        name=name,
        description=description,
        visual_threshold=visual_threshold,
        embedding_model_id=embedding_model_id,
        applied_sessions=0,
        max_travel_distance=max_travel_distance,
        retention_sessions=_checked_retention(retention_sessions),
    )
    session.add(row)
    session.flush()
    session.refresh(row)
    return _map_info(session, row)


def ensure_map(
    session: Session,
    *,
    name: str,
    visual_threshold: float,
    embedding_model_id: int | None = None,
    retention_sessions: int | None = None,
) -> MapInfo:
    """The map called ``name``, created with these parameters if there is none yet.

    Safe when several sessions (threads or replicas) create the same new map at once: one row is created and
    every caller gets it; the parameters of the losers are ignored, as they would be had the map existed.
    """
    found = find_map_by_name(session, name=name)
    if found is not None:
        return found
    if embedding_model_id is not None and session.get(EmbeddingModel, embedding_model_id) is None:
        raise NotFoundError(f"embedding model {embedding_model_id} does not exist")
    # ON CONFLICT waits for a concurrent creator's transaction and then yields to its row; a plain INSERT
    # after the lookup above would fail with a unique violation instead.
    session.execute(
        insert(Map)
        .values(
            id=uuid.uuid4(),
            name=name,
            description="",
            visual_threshold=visual_threshold,
            embedding_model_id=embedding_model_id,
            applied_sessions=0,
            retention_sessions=_checked_retention(retention_sessions),
        )
        .on_conflict_do_nothing(index_elements=["name"])
    )
    row = session.scalars(select(Map).where(Map.name == name).execution_options(populate_existing=True)).one()
    return _map_info(session, row)


def _checked_retention(keep_sessions: int | None) -> int | None:
    if keep_sessions is not None and keep_sessions < 0:
        raise InvalidDataError(f"retention_sessions must be 0 or more (or None: keep every frame), got {keep_sessions}")
    return keep_sessions


def set_retention(session: Session, *, map_id: uuid.UUID, keep_sessions: int | None) -> MapInfo:
    """Make the map keep the frame images of its last ``keep_sessions`` applied sessions (None: every frame)."""
    row = session.get(Map, map_id)
    if row is None:
        raise NotFoundError(f"map {map_id} does not exist")
    row.retention_sessions = _checked_retention(keep_sessions)
    session.flush()
    return _map_info(session, row)


def get_map(session: Session, *, map_id: uuid.UUID) -> MapInfo:
    """The map with this id (raises NotFoundError)."""
    row = session.get(Map, map_id)
    if row is None:
        raise NotFoundError(f"map {map_id} does not exist")
    return _map_info(session, row)


def find_map_by_name(session: Session, *, name: str) -> MapInfo | None:
    """The map with this name, or None."""
    # Its model comes in the same round trip (the identity map then answers _map_info's lookup): every request
    # on a map's routes starts here.
    found = session.execute(
        select(Map, EmbeddingModel)
        .outerjoin(EmbeddingModel, EmbeddingModel.id == Map.embedding_model_id)
        .where(Map.name == name)
    ).one_or_none()
    return _map_info(session, found[0]) if found else None


def list_maps(session: Session) -> list[MapInfo]:
    """Every map, by name."""
    return [_map_info(session, row) for row in session.scalars(select(Map).order_by(Map.name))]


def delete_map(session: Session, *, map_id: uuid.UUID) -> None:
    """Delete the map with everything that belongs to it: sessions, frames, views, objects, history, keys
    scoped to it, and its view indexes (raises NotFoundError).

    Dropping the indexes locks the view table against every reader until the transaction ends: commit soon.
    """
    lock_map(session, map_id=map_id)
    drop_view_indexes(session, map_id=map_id)
    session.execute(delete(Map).where(Map.id == map_id))
    session.expire_all()


def lock_map(session: Session, *, map_id: uuid.UUID) -> None:
    """Hold the map's row lock until the transaction ends: matching and applying of one map are serialised.

    Every service replica takes this lock before reading the map state it matches against, so two sessions of
    one map are applied one after the other with no lost update, in the order they get the lock. It is a
    ``FOR NO KEY UPDATE`` lock: it excludes other holders of this lock but not inserts that merely reference
    the map, so robots can open sessions on a map while one of its sessions is being applied.
    """
    locked = session.scalars(select(Map.id).where(Map.id == map_id).with_for_update(key_share=True)).first()
    if locked is None:
        raise NotFoundError(f"map {map_id} does not exist")


def ensure_robot(session: Session, *, name: str) -> uuid.UUID:
    """The id of the robot called ``name``, added if new."""
    # ON CONFLICT keeps two replicas that see a new robot at the same moment from failing each other.
    session.execute(insert(Robot).values(id=uuid.uuid4(), name=name).on_conflict_do_nothing(index_elements=["name"]))
    return session.scalars(select(Robot.id).where(Robot.name == name)).one()

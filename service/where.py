"""Where is X, and which objects match a filter: the object read model, whichever transport asks.

HTTP's ``GET /maps/{map}/objects/{id}`` and zenoh's ``{prefix}/{map}/where/{id}`` answer :func:`where_is`;
``GET /maps/{map}/objects`` answers :func:`list_objects` and zenoh's find query :func:`find_objects`, with the
same :class:`ObjectFilter` (the find's items are where-is records of exactly the objects the list keeps).
Each is one repository call on a session the adapter opens (HTTP "where is" on the event loop's pool).
"""

from __future__ import annotations

import uuid
from dataclasses import dataclass
from datetime import datetime

from sqlalchemy.orm import Session

from graph_store import queries
from graph_store.models import ObjectStateDb
from graph_store.records import ObjectInfo, WhereInfo
from react_sg_client.schemas import ObjectRead, ObjectStateName, Region, RoomRead, WhereRead


@dataclass(frozen=True)
class ObjectFilter:
    """Which objects a list or find keeps: class, states, room (symbol or label), box, moment, page."""

    label: str | None = None
    states: tuple[ObjectStateName, ...] = ()
    room: str | None = None
    region: Region | None = None
    as_of: datetime | None = None
    as_of_session: uuid.UUID | None = None
    limit: int = 1000
    offset: int = 0

    def db_states(self) -> tuple[ObjectStateDb, ...] | None:
        """The states as the store names them (None: every state)."""
        return tuple(ObjectStateDb(s) for s in self.states) or None


def object_read(info: ObjectInfo) -> ObjectRead:
    """The read model of an object."""
    return ObjectRead(
        id=info.id,
        cluster_id=info.cluster_id,
        semantic_label=info.semantic_label,
        state=info.state.value,
        position=info.position,
        last_seen_session_id=info.last_seen_session_id,
    )


def where_read(where: WhereInfo) -> WhereRead:
    """The read model of where an object is: "sessions since seen" counts the map's sessions after its sighting."""
    room = where.room
    applied = where.map_applied_sessions
    return WhereRead(
        object=object_read(where.object),
        room=RoomRead(symbol=room.symbol, semantic_label=room.semantic_label) if room else None,
        last_seen_at=where.last_seen_at,
        sessions_since_seen=applied - (where.last_seen_sequence or applied),
    )


def where_is(db: Session, *, map_name: str, object_id: uuid.UUID) -> WhereRead:
    """Where the map's object is now (raises NotFoundError for an unknown map or object, or another map's)."""
    return where_read(queries.get_where(db, map_name=map_name, object_id=object_id))


def find_objects(db: Session, *, map_name: str, filters: ObjectFilter) -> list[WhereRead]:
    """Where each object that ``filters`` keeps is, in id order (raises NotFoundError for an unknown map)."""
    f = filters
    found = queries.list_where(
        db,
        map_name=map_name,
        semantic_label=f.label,
        states=f.db_states(),
        room=f.room,
        region=f.region,
        as_of=f.as_of,
        as_of_session=f.as_of_session,
        limit=f.limit,
        offset=f.offset,
    )
    return [where_read(w) for w in found]


def list_objects(db: Session, *, map_id: uuid.UUID, filters: ObjectFilter) -> list[ObjectRead]:
    """The map's objects that ``filters`` keeps, in id order."""
    f = filters
    found = queries.list_objects(
        db,
        map_id=map_id,
        semantic_label=f.label,
        states=f.db_states(),
        room=f.room,
        region=f.region,
        as_of=f.as_of,
        as_of_session=f.as_of_session,
        limit=f.limit,
        offset=f.offset,
    )
    return [object_read(o) for o in found]

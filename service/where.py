"""Where is X, and which objects match a filter: the object read model, whichever transport asks.

HTTP's ``GET /maps/{map}/objects/{id}`` and zenoh's ``{prefix}/{map}/where/{id}`` answer :func:`where_is`,
``GET /maps/{map}/objects/{id}/history`` answers :func:`object_history`;
``GET /maps/{map}/objects`` answers :func:`list_objects`, and HTTP's ``GET /maps/{map}/where`` and zenoh's find
query answer :func:`find_objects`, with the same :class:`ObjectFilter` (the find's items are where-is records of
exactly the objects the list keeps).
Each is one repository call on a session the adapter opens (HTTP "where is" and history on the event loop's pool).
"""

from __future__ import annotations

import uuid
from dataclasses import dataclass
from datetime import datetime

from sqlalchemy.orm import Session

from graph_store import queries
from graph_store.models import ObjectStateDb
from graph_store.records import ObjectInfo, ObjectQuery, WhereInfo
from react_sg_client.schemas import HistoryEntryRead, ListRead, ObjectRead, ObjectStateName, Region, RoomRead, WhereRead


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

    def query(self) -> ObjectQuery:
        """The same filter as the store's list functions take it (states by their stored names)."""
        return ObjectQuery(
            semantic_label=self.label,
            states=tuple(ObjectStateDb(s) for s in self.states) or None,
            room=self.room,
            region=self.region,
            as_of=self.as_of,
            as_of_session=self.as_of_session,
            limit=self.limit,
            offset=self.offset,
        )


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


def object_history(db: Session, *, map_name: str, object_id: uuid.UUID) -> ListRead[HistoryEntryRead]:
    """Every applied session's verdict on the map's object, oldest first (NotFoundError: no such map or object)."""
    # One validation of the whole envelope: a model built per entry cost half again as much for a year's
    # thousand entries.
    data = [
        {
            "session_id": h.session_id,
            "sequence": h.sequence,
            "state": h.state.value,
            "position": h.position,
            "observation": h.observation_symbol,
            "recorded_at": h.recorded_at,
        }
        for h in queries.get_map_object_history(db, map_name=map_name, object_id=object_id)
    ]
    return ListRead[HistoryEntryRead].model_validate({"data": data, "count": len(data)})


def find_objects(db: Session, *, map_name: str, filters: ObjectFilter) -> list[WhereRead]:
    """Where each object that ``filters`` keeps is, in id order (raises NotFoundError for an unknown map)."""
    return [where_read(w) for w in queries.list_where(db, map_name=map_name, **filters.query())]


def list_objects(db: Session, *, map_id: uuid.UUID, filters: ObjectFilter) -> list[ObjectRead]:
    """The map's objects that ``filters`` keeps, in id order."""
    return [object_read(o) for o in queries.list_objects(db, map_id=map_id, **filters.query())]

"""Read-side repository functions: a map's objects now or as of a past moment, histories, nearest neighbours."""

from __future__ import annotations

import uuid
from collections.abc import Iterable
from datetime import datetime
from typing import Any, Unpack, cast

import numpy as np
import psycopg
from sqlalchemy import (
    ColumnClause,
    ColumnElement,
    Select,
    bindparam,
    func,
    literal,
    select,
    text,
    true,
    union,
    union_all,
)
from sqlalchemy.dialects.postgresql import distinct_on
from sqlalchemy.orm import Session, defer
from sqlalchemy.util import await_only

from graph_store.errors import InvalidDataError, NotFoundError
from graph_store.models import (
    Attribute,
    ChangeSetRow,
    Cluster,
    Decision,
    Frame,
    Map,
    MapObjectRow,
    MappingSession,
    ObjectStateDb,
    Observation,
    PositionHistory,
    SceneEdge,
    SceneNode,
    SessionStatus,
    View,
)
from graph_store.records import (
    AttributeInfo,
    ChangeSetInfo,
    ClusterInfo,
    DecisionInfo,
    HistoryEntry,
    Neighbour,
    ObjectInfo,
    ObjectQuery,
    ObjectRoom,
    SceneNodeRecord,
    ViewPixels,
    WhereInfo,
)
from graph_store.vectors import as_vector, l2_distance_to, nearest_in_view_index
from react_sg_client.session import LAYER_PLACES, LAYER_ROOMS


def _object_info(row: MapObjectRow) -> ObjectInfo:
    return ObjectInfo(
        id=row.id,
        map_id=row.map_id,
        cluster_id=row.cluster_id,
        semantic_label=row.semantic_label,
        state=row.state,
        position=(row.x, row.y, row.z),
        view_count=row.view_count,
        first_session_id=row.first_session_id,
        last_seen_session_id=row.last_seen_session_id,
    )


def get_object(session: Session, *, object_id: uuid.UUID) -> ObjectInfo:
    """One object as it stands now (raises NotFoundError)."""
    # Not its embedding: "where is" asks this at a high rate, and a 1,280-d vector costs more to parse than the rest.
    row = session.get(MapObjectRow, object_id, options=[defer(MapObjectRow.embedding)])
    if row is None:
        raise NotFoundError(f"object {object_id} does not exist")
    return _object_info(row)


def _sequence_as_of(
    session: Session, map_id: uuid.UUID, as_of: datetime | None, as_of_session: uuid.UUID | None
) -> int:
    """The last applied sequence number of the map at a time, or at (and including) a session."""
    if as_of_session is not None:
        found = session.execute(
            select(MappingSession.map_id, MappingSession.sequence, MappingSession.status).where(
                MappingSession.id == as_of_session
            )
        ).one_or_none()
        if found is None or found.map_id != map_id:
            raise NotFoundError(f"session {as_of_session} is not a session of map {map_id}")
        if found.status is not SessionStatus.APPLIED or found.sequence is None:
            raise InvalidDataError(f"session {as_of_session} has not been applied; no state as of it exists")
        return int(found.sequence)
    sequence = session.scalars(
        select(MappingSession.sequence)
        .where(MappingSession.map_id == map_id, MappingSession.applied_at <= as_of)
        .order_by(MappingSession.sequence.desc())
        .limit(1)
    ).first()
    return int(sequence or 0)


def _filtered(query: Select[Any], map_id: Any, filters: ObjectQuery, stood: tuple[Any, Any, Any, Any]) -> Select[Any]:
    """``query`` (of the map's objects) keeping what ``filters`` keeps: class, states, box and room.

    ``stood`` is the ``(state, x, y, z)`` columns the state and box are read from: the object's row now, or its
    history entry of a past moment.
    """
    o = MapObjectRow.__table__
    state, x, y, z = stood
    if (label := filters.get("semantic_label")) is not None:
        query = query.where(o.c.semantic_label == label)
    if states := filters.get("states"):
        query = query.where(state.in_(states))
    if (region := filters.get("region")) is not None:
        (x0, y0, z0), (x1, y1, z1) = region
        query = query.where(x.between(x0, x1), y.between(y0, y1), z.between(z0, z1))
    if (room := filters.get("room")) is not None:
        query = query.where(o.c.id.in_(_objects_in_room(map_id, room)))
    return query.offset(filters.get("offset", 0)).limit(filters.get("limit"))


def list_objects(session: Session, *, map_id: uuid.UUID, **filters: Unpack[ObjectQuery]) -> list[ObjectInfo]:
    """Objects of a map, now or as of a time / an applied session, filtered by class, state, box region and room.

    As of a past moment, each object is where its latest history entry at or before that moment put it, and
    objects first seen later do not exist yet. ``room`` (a room symbol or label) keeps the objects whose room
    is that one where they were last seen (the room where-is gives).
    """
    # Columns, not ORM rows: an object row carries its embedding, and parsing 1,280 floats of text per object
    # was most of an as_of answer's time (and of a plain listing's) though no caller reads it here.
    as_of, as_of_session = filters.get("as_of"), filters.get("as_of_session")
    if as_of is None and as_of_session is None:
        query = _objects_now(map_id, filters)
    else:
        query = _objects_then(map_id, _sequence_as_of(session, map_id, as_of, as_of_session), filters)
    return [
        ObjectInfo(
            id=row.id,
            map_id=row.map_id,
            cluster_id=row.cluster_id,
            semantic_label=row.semantic_label,
            state=ObjectStateDb(row.state),
            position=(row.x, row.y, row.z),
            view_count=row.view_count,
            first_session_id=row.first_session_id,
            last_seen_session_id=row.last_seen_session_id,
        )
        for row in session.execute(query)
    ]


_ROOM_COLUMNS = ("symbol", "semantic_label", "x", "y", "z", "attributes")


def _object_rooms(map_id: Any, sequence: int | None) -> Any:
    """Subquery: each of the map's objects with the room of its latest sighting (up to ``sequence`` if given).

    Columns ``object_id``, ``session_id`` (the sighting's session) and the room's ``_ROOM_COLUMNS``. The same walk
    as the where-is room, for every object at once: each object's latest sighting, rooms one hop away (a direct
    link) before rooms two hops away through a place, then the smallest symbol in code-point order. One
    statement, however many objects the map holds. A place's rooms are found once per place, not once per
    object on it: a place holds many objects, and walking out from each of them through its place would visit
    all the others.
    """
    history, observation, objects = PositionHistory.__table__, Observation.__table__, MapObjectRow.__table__
    edge, node = SceneEdge.__table__, SceneNode.__table__
    room_node, place_node = node.alias("room_node"), node.alias("place_node")
    latest = (
        select(history.c.object_id, observation.c.session_id, observation.c.symbol)
        .join(observation, observation.c.id == history.c.observation_id)
        .join(objects, objects.c.id == history.c.object_id)
        .where(objects.c.map_id == map_id, true() if sequence is None else history.c.sequence <= sequence)
        .order_by(history.c.object_id, history.c.sequence.desc())
        .ext(distinct_on(history.c.object_id))
        .cte("latest")
    )
    # Edges are undirected: a neighbour may sit at either end.
    ends = ((edge.c.source, edge.c.target), (edge.c.target, edge.c.source))
    hop1 = union_all(
        *(
            select(latest.c.object_id, latest.c.session_id, there.label("symbol")).join(
                edge, (edge.c.session_id == latest.c.session_id) & (here == latest.c.symbol)
            )
            for here, there in ends
        )
    ).cte("hop1")
    place_rooms = union_all(
        *(
            select(edge.c.session_id, here.label("place"), *(room_node.c[c] for c in _ROOM_COLUMNS))
            .join(place_node, (place_node.c.session_id == edge.c.session_id) & (place_node.c.symbol == here))
            .join(room_node, (room_node.c.session_id == edge.c.session_id) & (room_node.c.symbol == there))
            .where(place_node.c.layer == LAYER_PLACES, room_node.c.layer == LAYER_ROOMS)
            for here, there in ends
        )
    ).cte("place_rooms")
    direct = select(
        hop1.c.object_id, hop1.c.session_id, literal(1).label("hop"), *(node.c[c] for c in _ROOM_COLUMNS)
    ).join(
        node,
        (node.c.session_id == hop1.c.session_id) & (node.c.symbol == hop1.c.symbol) & (node.c.layer == LAYER_ROOMS),
    )
    through_place = select(
        hop1.c.object_id, hop1.c.session_id, literal(2).label("hop"), *(place_rooms.c[c] for c in _ROOM_COLUMNS)
    ).join(place_rooms, (place_rooms.c.session_id == hop1.c.session_id) & (place_rooms.c.place == hop1.c.symbol))
    found = union_all(direct, through_place).subquery("found")
    return (
        select(found.c.object_id, found.c.session_id, *(found.c[c] for c in _ROOM_COLUMNS))
        .order_by(found.c.object_id, found.c.hop, found.c.symbol.collate("C"))
        .ext(distinct_on(found.c.object_id))
        .subquery("nearest")
    )


def _objects_in_room(map_id: Any, room: str) -> Select[Any]:
    """Ids of the map's objects whose room (as :func:`find_room` picks it) has ``room`` as symbol or label."""
    nearest = _object_rooms(map_id, None)
    return select(nearest.c.object_id).where((nearest.c.symbol == room) | (nearest.c.semantic_label == room))


def list_object_rooms(
    session: Session, *, map_id: uuid.UUID, as_of: datetime | None = None, as_of_session: uuid.UUID | None = None
) -> dict[uuid.UUID, ObjectRoom]:
    """The room each of the map's objects was in when last seen, now or as of a time / an applied session.

    Objects whose sighting's session has no room for them are left out. One statement for the whole map.
    """
    sequence = None
    if as_of is not None or as_of_session is not None:
        sequence = _sequence_as_of(session, map_id, as_of, as_of_session)
    nearest = _object_rooms(map_id, sequence)
    return {
        row.object_id: ObjectRoom(
            session_id=row.session_id,
            room=_room_record(row.symbol, row.semantic_label, row.x, row.y, row.z, row.attributes),
        )
        for row in session.execute(select(nearest))
    }


# An object's history: one index-only range scan of ix_position_history_object_id_sequence, which covers every
# column read here (the symbol is kept on the entry: a probe per entry into the observation table cost most of
# the time after a thousand sessions).
_HISTORY_COLUMNS = (
    "SELECT session_id, sequence, state::text, x, y, z, recorded_at, observation_symbol FROM position_history "
)
_HISTORY_SQL = _HISTORY_COLUMNS + "WHERE object_id = %s ORDER BY sequence"
# The same, only when the object is one of the named map's: the route's checks in the one statement (a one-time
# InitPlan; the history stays one index-only range scan).
_MAP_HISTORY_SQL = (
    _HISTORY_COLUMNS + "WHERE object_id = %s AND EXISTS (SELECT 1 FROM object JOIN map ON map.id = object.map_id "
    "WHERE object.id = %s AND map.name = %s) ORDER BY sequence"
)
_STATES = {state.value: state for state in ObjectStateDb}


def get_object_history(session: Session, *, object_id: uuid.UUID) -> list[HistoryEntry]:
    """Every applied session's verdict on one object, oldest first."""
    history = _history(session, _HISTORY_SQL, (object_id,))
    # Only an empty answer asks whether the object exists (every applied object has an entry): one statement.
    if not history and session.scalars(select(MapObjectRow.id).where(MapObjectRow.id == object_id)).first() is None:
        raise NotFoundError(f"object {object_id} does not exist")
    return history


def get_map_object_history(session: Session, *, map_name: str, object_id: uuid.UUID) -> list[HistoryEntry]:
    """:func:`get_object_history` of an object of the map called ``map_name``, in one statement.

    Raises NotFoundError naming what is missing: the map, the object, or the object in that map.
    """
    history = _history(session, _MAP_HISTORY_SQL, (object_id, object_id, map_name))
    if not history:
        of_map = select(Map.name).join(MapObjectRow, MapObjectRow.map_id == Map.id).where(MapObjectRow.id == object_id)
        found = session.scalars(of_map).first()
        if session.scalars(select(Map.id).where(Map.name == map_name)).first() is None:
            raise NotFoundError(f"map {map_name!r} does not exist")
        if found is None:
            raise NotFoundError(f"object {object_id} does not exist")
        if found != map_name:
            raise NotFoundError(f"object {object_id} is not an object of map {map_name!r}")
    return history


def _history(session: Session, sql: str, parameters: tuple[Any, ...]) -> list[HistoryEntry]:
    """The entries ``sql`` (one of the history statements above) selects, fetched in binary."""
    # Fetched at once in PostgreSQL's binary format from the driver, on the session's connection and transaction:
    # a year's history is a thousand entries, and parsing them as text into SQLAlchemy rows, one by one, cost
    # more than the query (a third of the time, against rows fetched at once as text; benchmarks/storage.py).
    driver = session.connection().connection.driver_connection
    if isinstance(driver, psycopg.AsyncConnection):
        # A session of an asyncio engine, inside its run_sync (the HTTP route's read pool): the driver's coroutine
        # awaited on the event loop that run_sync yields to.
        rows = await_only(_fetch_async(driver, sql, parameters))
    else:
        with cast(psycopg.Connection[Any], driver).cursor(binary=True) as cursor:
            rows = cursor.execute(sql, parameters).fetchall()
    return [
        HistoryEntry(
            session_id=session_id,
            sequence=sequence,
            state=_STATES[state],
            position=(x, y, z),
            observation_symbol=observation_symbol,
            recorded_at=recorded_at,
        )
        for session_id, sequence, state, x, y, z, recorded_at, observation_symbol in rows
    ]


async def _fetch_async(driver: psycopg.AsyncConnection[Any], sql: str, parameters: tuple[Any, ...]) -> list[Any]:
    async with driver.cursor(binary=True) as cursor:
        await cursor.execute(sql, parameters)
        return await cursor.fetchall()


def list_attributes(
    session: Session, *, object_id: uuid.UUID | None = None, cluster_id: uuid.UUID | None = None
) -> list[AttributeInfo]:
    """Attributes of an object (its own) or of a cluster (shared by its members), oldest first."""
    if (object_id is None) == (cluster_id is None):
        raise InvalidDataError("list_attributes needs exactly one of object_id and cluster_id")
    owner = Attribute.object_id == object_id if object_id is not None else Attribute.cluster_id == cluster_id
    rows = session.scalars(select(Attribute).where(owner).order_by(Attribute.created_at, Attribute.id))
    return [
        AttributeInfo(
            id=a.id,
            key=a.key,
            value=a.value,
            vector=None if a.vector is None else as_vector(a.vector),
            provenance=a.provenance,
            source_session_id=a.source_session_id,
            object_id=a.object_id,
            cluster_id=a.cluster_id,
            created_at=a.created_at,
        )
        for a in rows
    ]


def _use_filtered_hnsw(session: Session) -> None:
    # Map and dimension filters would otherwise starve the HNSW scan of candidates (pgvector >= 0.8).
    session.execute(text("SET LOCAL hnsw.iterative_scan = relaxed_order"))


def _query_vector(vector: Any) -> np.ndarray[Any, np.dtype[np.float32]]:
    query = as_vector(vector)
    if query.size == 0 or not np.all(np.isfinite(query)):
        raise InvalidDataError("query vector must be non-empty and finite")
    return query


def nearest_objects(session: Session, *, map_id: uuid.UUID, vector: Any, k: int = 10) -> list[Neighbour]:
    """The ``k`` objects of a map whose embedding is nearest (L2) to ``vector``, nearest first."""
    query = _query_vector(vector)
    distance, same_dim = l2_distance_to(MapObjectRow.embedding, MapObjectRow.embedding_dim, query)
    _use_filtered_hnsw(session)
    rows = session.execute(
        select(MapObjectRow.id, distance.label("distance"))
        .where(same_dim, MapObjectRow.map_id == map_id)
        .order_by(distance)
        .limit(k)
    )
    return [Neighbour(id=object_id, distance=float(d)) for object_id, d in rows]


def nearest_views(session: Session, *, map_id: uuid.UUID, vector: Any, k: int = 10) -> list[Neighbour]:
    """The ``k`` stored views of a map's sessions nearest (L2) to ``vector``, nearest first; never a view of
    another map.

    Through the map's own HNSW index (``graph_store.vectors.nearest_in_view_index``); the distances are the
    float32 query's to the stored (half-precision) vectors.
    """
    query = _query_vector(vector)
    _use_filtered_hnsw(session)
    rows = nearest_in_view_index(session, map_id=map_id, query=query, k=k)
    return [Neighbour(id=view_id, distance=distance) for view_id, distance in rows]


def nearest_by_attribute(session: Session, *, map_id: uuid.UUID, key: str, vector: Any, k: int = 10) -> list[Neighbour]:
    """Objects whose attribute ``key`` (e.g. a CLIP embedding) is nearest to ``vector``, nearest first."""
    query = _query_vector(vector)
    distance, same_dim = l2_distance_to(Attribute.vector, Attribute.vector_dim, query)
    _use_filtered_hnsw(session)
    rows = session.execute(
        select(Attribute.object_id, distance.label("distance"))
        .where(same_dim, Attribute.map_id == map_id, Attribute.key == key, Attribute.object_id.is_not(None))
        .order_by(distance)
        .limit(k)
    )
    return [Neighbour(id=object_id, distance=float(d)) for object_id, d in rows if object_id is not None]


def _change_set_info(row: ChangeSetRow) -> ChangeSetInfo:
    return ChangeSetInfo(
        id=row.id,
        session_id=row.session_id,
        map_id=row.map_id,
        sequence=row.sequence,
        visual_threshold=row.visual_threshold,
        visual_scale=row.visual_scale,
        embedding_model_id=row.embedding_model_id,
        matched_count=row.matched_count,
        absent_count=row.absent_count,
        new_count=row.new_count,
        unobserved_count=row.unobserved_count,
        total_travel_distance=row.total_travel_distance,
        applied_at=row.applied_at,
    )


def get_change_set(session: Session, *, session_id: uuid.UUID) -> ChangeSetInfo:
    """The applied change set of a session (raises NotFoundError when it has none)."""
    row = session.scalars(select(ChangeSetRow).where(ChangeSetRow.session_id == session_id)).one_or_none()
    if row is None:
        raise NotFoundError(f"session {session_id} has no applied change set")
    return _change_set_info(row)


def list_change_sets(session: Session, *, map_id: uuid.UUID) -> list[ChangeSetInfo]:
    """A map's applied change sets in their applied order."""
    rows = session.scalars(select(ChangeSetRow).where(ChangeSetRow.map_id == map_id).order_by(ChangeSetRow.sequence))
    return [_change_set_info(row) for row in rows]


def _room_statement(object_id: ColumnElement[Any], sequence: int | None = None) -> Select[Any]:
    """One statement for the room of an object's latest sighting (up to ``sequence`` if given): one row of room
    columns, or none.

    Hop 1: rooms joined to the observation directly; hop 2: rooms joined to a place (layer 3) it is joined
    to. A direct link wins, then the smallest symbol (in code-point order, whatever the database's collation).
    Only the handful of nodes around the object are read, never the session's whole graph (thousands of
    edges), and the whole walk is one round trip: this is the heart of "where is". ``object_id`` is a bound
    parameter (one object) or an outer query's column (the statement is then used as a LATERAL subquery, its
    CTEs nested inside it).
    """
    history, observation = PositionHistory.__table__, Observation.__table__
    edge, node = SceneEdge.__table__, SceneNode.__table__
    up_to = true() if sequence is None else history.c.sequence <= sequence
    latest = (
        select(observation.c.session_id, observation.c.symbol)
        .join(history, history.c.observation_id == observation.c.id)
        .where(history.c.object_id == object_id, up_to)
        .order_by(history.c.sequence.desc())
        .limit(1)
    )
    if isinstance(object_id, ColumnClause) and object_id.table is not None:
        latest = latest.correlate(object_id.table)  # a CTE does not correlate on its own
    latest_cte = latest.cte("latest", nesting=True)

    def adjacent(name: str, to: Any) -> Any:
        # Edges are undirected: a neighbour may sit at either end.
        here = edge.join(latest_cte, edge.c.session_id == latest_cte.c.session_id)
        return union(
            select(edge.c.target.label("symbol")).select_from(here).where(edge.c.source.in_(to)),
            select(edge.c.source.label("symbol")).select_from(here).where(edge.c.target.in_(to)),
        ).cte(name, nesting=True)

    # Joined, not compared in WHERE: the nested CTE is then a plain FROM element of each select.
    nodes = node.join(latest_cte, node.c.session_id == latest_cte.c.session_id)

    hop1 = adjacent("hop1", select(latest_cte.c.symbol))
    places = (
        select(node.c.symbol)
        .select_from(nodes)
        .where(
            node.c.layer == LAYER_PLACES,
            node.c.symbol.in_(select(hop1.c.symbol)),
        )
    )
    hop2 = adjacent("hop2", places)
    columns = (node.c.symbol, node.c.semantic_label, node.c.x, node.c.y, node.c.z, node.c.attributes)
    rooms = union_all(
        *(
            select(literal(hop).label("hop"), *columns)
            .select_from(nodes)
            .where(
                node.c.layer == LAYER_ROOMS,
                node.c.symbol.in_(select(symbols.c.symbol)),
            )
            for hop, symbols in ((1, hop1), (2, hop2))
        )
    ).subquery("rooms")
    return select(*(rooms.c[c.name] for c in columns)).order_by(rooms.c.hop, rooms.c.symbol.collate("C")).limit(1)


def _where_columns(m: Any, o: Any, last_seen: Any, room: Any) -> tuple[Any, ...]:
    """The columns of a where-is row (see :func:`_where_info`)."""
    return (
        m.c.id.label("the_map_id"),
        m.c.applied_sessions,
        o.c.id,
        o.c.map_id,
        o.c.cluster_id,
        o.c.semantic_label,
        o.c.state,
        o.c.x,
        o.c.y,
        o.c.z,
        o.c.view_count,
        o.c.first_session_id,
        o.c.last_seen_session_id,
        last_seen.c.sequence,
        last_seen.c.applied_at,
        *(room.c[c].label(f"room_{c}") for c in _ROOM_COLUMNS),
    )


def _where_statement() -> Select[Any]:
    """The map by name, with the object (any map's: the caller tells 404s apart), its last sighting's place in
    the map's order and the room it was in, as one row: "where is" is one round trip. Bound parameters:
    ``map_name``, ``object_id``."""
    m, o, last_seen = Map.__table__, MapObjectRow.__table__, MappingSession.__table__
    room = _room_statement(bindparam("object_id")).subquery("room")
    return (
        select(*_where_columns(m, o, last_seen, room))
        .select_from(m)
        .outerjoin(o, o.c.id == bindparam("object_id"))
        .outerjoin(last_seen, last_seen.c.id == o.c.last_seen_session_id)
        .outerjoin(room, true())
        .where(m.c.name == bindparam("map_name"))
    )


# Built once: SQLAlchemy memoises a statement's cache key, so executing the same object costs no compilation.
_ROOM = _room_statement(bindparam("object_id"))
_WHERE = _where_statement()


def _room_record(symbol: str, label: str | None, x: float, y: float, z: float, attributes: Any) -> SceneNodeRecord:
    return SceneNodeRecord(
        layer=LAYER_ROOMS, symbol=symbol, position=(x, y, z), semantic_label=label, attributes=dict(attributes)
    )


def _nearest_room(session: Session, object_id: uuid.UUID) -> SceneNodeRecord | None:
    row = session.execute(_ROOM, {"object_id": object_id}).one_or_none()
    return None if row is None else _room_record(*row)


def find_room(session: Session, *, object_id: uuid.UUID) -> SceneNodeRecord | None:
    """The room (layer 4) the object was in when last seen, from that session's graph; None if it has none.

    Hydra links an object to a room directly or through the place (layer 3) it sits on; a direct link wins,
    then the smallest symbol.
    """
    room = _nearest_room(session, object_id)
    if room is None and session.scalars(select(MapObjectRow.id).where(MapObjectRow.id == object_id)).first() is None:
        raise NotFoundError(f"object {object_id} does not exist")
    return room


def _where_info(found: Any, applied_sessions: int) -> WhereInfo:
    """A where-is row (the columns of :func:`_where_columns`) as a record; ``applied_sessions``: the map's count."""
    info = ObjectInfo(
        id=found.id,
        map_id=found.map_id,
        cluster_id=found.cluster_id,
        semantic_label=found.semantic_label,
        state=ObjectStateDb(found.state),
        position=(found.x, found.y, found.z),
        view_count=found.view_count,
        first_session_id=found.first_session_id,
        last_seen_session_id=found.last_seen_session_id,
    )
    room = None
    if found.room_symbol is not None:
        room = _room_record(
            found.room_symbol,
            found.room_semantic_label,
            found.room_x,
            found.room_y,
            found.room_z,
            found.room_attributes,
        )
    return WhereInfo(
        object=info,
        room=room,
        last_seen_sequence=found.sequence,
        last_seen_at=found.applied_at,
        map_applied_sessions=applied_sessions,
    )


def get_where(session: Session, *, map_name: str, object_id: uuid.UUID) -> WhereInfo:
    """Where the map's object is now, in one round trip: "where is X", asked at a high rate.

    Raises NotFoundError when the map does not exist, the object does not exist, or it is another map's. The
    map's count of applied sessions and the object's row come from one statement, so "sessions since seen" is
    never computed from two different moments.
    """
    found = session.execute(_WHERE, {"map_name": map_name, "object_id": object_id}).one_or_none()
    if found is None:
        raise NotFoundError(f"map {map_name!r} does not exist")
    if found.id is None:
        raise NotFoundError(f"object {object_id} does not exist")
    if found.map_id != found.the_map_id:
        raise NotFoundError(f"object {object_id} is not an object of map {map_name!r}")
    return _where_info(found, found.applied_sessions)


def list_where(session: Session, *, map_name: str, **filters: Unpack[ObjectQuery]) -> list[WhereInfo]:
    """Where-is of every object :func:`list_objects` keeps for the same filters, in the same (id) order.

    Now: one statement, however many objects (map, objects, last sighting and room joined). As of a time or an
    applied session, each object is where that moment left it, its room the one of its latest sighting up to
    then, and "sessions since" counts the sessions up to then; the moment is found first (a second statement).
    Raises NotFoundError when the map does not exist.
    """
    m, last_seen = Map.__table__, MappingSession.__table__
    as_of, as_of_session = filters.get("as_of"), filters.get("as_of_session")
    if as_of is None and as_of_session is None:
        the_map: Any = select(Map.id).where(Map.name == map_name).scalar_subquery()
        chosen = _objects_now(the_map, filters).subquery("o")
        room_row = _room_statement(chosen.c.id).lateral("room")
        statement = (
            select(*_where_columns(m, chosen, last_seen, room_row))
            .select_from(m)
            .outerjoin(chosen, true())
            .outerjoin(last_seen, last_seen.c.id == chosen.c.last_seen_session_id)
            .outerjoin(room_row, true())
            .where(m.c.name == map_name)
            .order_by(chosen.c.id)
        )
        rows = session.execute(statement).all()
        if not rows:
            raise NotFoundError(f"map {map_name!r} does not exist")
        return [_where_info(row, row.applied_sessions) for row in rows if row.id is not None]
    map_id = session.scalars(select(Map.id).where(Map.name == map_name)).first()
    if map_id is None:
        raise NotFoundError(f"map {map_name!r} does not exist")
    sequence = _sequence_as_of(session, map_id, as_of, as_of_session)
    chosen_sq = _objects_then(map_id, sequence, filters).subquery("o")
    room_row = _room_statement(chosen_sq.c.id, sequence).lateral("room")
    statement = (
        select(*_where_columns(m, chosen_sq, last_seen, room_row))
        .select_from(chosen_sq)
        .join(m, m.c.id == chosen_sq.c.map_id)
        .outerjoin(last_seen, last_seen.c.id == chosen_sq.c.last_seen_session_id)
        .outerjoin(room_row, true())
        .order_by(chosen_sq.c.id)
    )
    return [_where_info(row, sequence) for row in session.execute(statement)]


_OBJECT_COLUMNS = ("id", "map_id", "cluster_id", "semantic_label", "view_count", "first_session_id")


def _objects_now(map_id: Any, filters: ObjectQuery) -> Select[Any]:
    """The map's objects as they stand, filtered (and paged) as :func:`list_objects` filters them, in id order."""
    o = MapObjectRow.__table__
    query = select(*(o.c[c] for c in _OBJECT_COLUMNS), o.c.state, o.c.x, o.c.y, o.c.z, o.c.last_seen_session_id).where(
        o.c.map_id == map_id
    )
    return _filtered(query.order_by(o.c.id), map_id, filters, (o.c.state, o.c.x, o.c.y, o.c.z))


def _objects_then(map_id: uuid.UUID, sequence: int, filters: ObjectQuery) -> Select[Any]:
    """The map's objects as the session ``sequence`` left them (as :func:`list_objects` has them), filtered and
    paged, in id order: state and position of each one's latest history entry up to then, last seen in its
    latest sighting."""
    o, history = MapObjectRow.__table__, PositionHistory.__table__
    # One probe per object into ix_position_history_object_id_sequence (its latest entry up to then, read from
    # the index alone), instead of reading and sorting every entry of the map's history: after a year of
    # sessions that history is a thousand times the map.
    latest = (
        select(history.c.state, history.c.x, history.c.y, history.c.z)
        .where(history.c.object_id == o.c.id, history.c.sequence <= sequence)
        .order_by(history.c.sequence.desc())
        .limit(1)
        .lateral("latest")
    )
    seen = (
        select(history.c.session_id)
        .where(
            history.c.object_id == o.c.id,
            history.c.sequence <= sequence,
            history.c.state == ObjectStateDb.PRESENT,
        )
        .order_by(history.c.sequence.desc())
        .limit(1)
        .scalar_subquery()
    )
    query = (
        select(
            *(o.c[c] for c in _OBJECT_COLUMNS),
            latest.c.state,
            latest.c.x,
            latest.c.y,
            latest.c.z,
            func.coalesce(seen, o.c.first_session_id).label("last_seen_session_id"),
        )
        .select_from(o)
        .join(latest, true())
        .where(o.c.map_id == map_id)
        .order_by(o.c.id)
    )
    return _filtered(query, map_id, filters, (latest.c.state, latest.c.x, latest.c.y, latest.c.z))


def list_decisions(session: Session, *, session_id: uuid.UUID) -> list[DecisionInfo]:
    """The audit record of a session's applied change set: every decision with its numbers."""
    change_set_id = session.scalars(select(ChangeSetRow.id).where(ChangeSetRow.session_id == session_id)).first()
    if change_set_id is None:
        raise NotFoundError(f"session {session_id} has no applied change set")
    rows = session.execute(
        select(Decision, Observation.symbol)
        .outerjoin(Observation, Observation.id == Decision.observation_id)
        .where(Decision.change_set_id == change_set_id)
        .order_by(Decision.id)
    )
    return [
        DecisionInfo(
            kind=d.kind,
            observation_symbol=symbol,
            object_id=d.object_id,
            visual_distance=d.visual_distance,
            travel_distance=d.travel_distance,
            cost=d.cost,
            reason=d.reason,
            size_difference=d.size_difference,
            unmatched_cost=d.unmatched_cost,
            nearest_travel_distance=d.nearest_travel_distance,
            novelty=d.novelty,
        )
        for d, symbol in rows
    ]


def list_clusters(session: Session, *, map_id: uuid.UUID) -> list[ClusterInfo]:
    """The live (not merged-away) clusters of a map with their member objects."""
    clusters = session.scalars(
        select(Cluster)
        .where(Cluster.map_id == map_id, Cluster.merged_into_id.is_(None))
        .order_by(Cluster.semantic_label, Cluster.id)
    ).all()
    members: dict[uuid.UUID, list[uuid.UUID]] = {}
    for object_id, cluster_id in session.execute(
        select(MapObjectRow.id, MapObjectRow.cluster_id).where(MapObjectRow.map_id == map_id).order_by(MapObjectRow.id)
    ):
        members.setdefault(cluster_id, []).append(object_id)
    return [
        ClusterInfo(
            id=c.id,
            semantic_label=c.semantic_label,
            view_count=c.view_count,
            member_ids=tuple(members.get(c.id, ())),
            embedding=None if c.embedding is None else as_vector(c.embedding),
        )
        for c in clusters
    ]


def list_object_views(session: Session, *, object_id: uuid.UUID, limit: int = 50) -> list[int]:
    """Ids of the stored views of an object over all its sessions, newest first: its image library."""
    rows = session.scalars(
        select(View.id)
        .join(Observation, Observation.id == View.observation_id)
        .where(Observation.object_id == object_id)
        .order_by(View.id.desc())
        .limit(limit)
    )
    return list(rows)


def get_view_pixels(session: Session, *, map_id: uuid.UUID, view_id: int) -> ViewPixels:
    """One stored view of the map: its frame's image (reduced to masked pixels once retention passed it), its mask.

    A view of another map is not found: view ids are sequential, so without the map in the query every map's
    images would read through any map's URL.
    """
    found = session.execute(
        select(Frame.image, Frame.width, Frame.height, View.mask_box, View.mask, Frame.image_reduced_at)
        .join(Frame, Frame.id == View.frame_id)
        .join(MappingSession, MappingSession.id == Frame.session_id)
        .where(View.id == view_id, MappingSession.map_id == map_id)
    ).one_or_none()
    if found is None:
        raise NotFoundError(f"view {view_id} is not a view of map {map_id}")
    image, width, height, box, mask, reduced_at = found
    return ViewPixels(
        view_id=view_id,
        width=width,
        height=height,
        mask_box=(box[0], box[1], box[2], box[3]),
        mask=mask,
        image=image,
        frame_reduced=reduced_at is not None,
    )


def count_objects_by_label(session: Session, *, map_id: uuid.UUID) -> dict[str, int]:
    """How many objects of each class the map holds (every state: absent objects stay match candidates)."""
    rows = session.execute(
        select(MapObjectRow.semantic_label, func.count())
        .where(MapObjectRow.map_id == map_id)
        .group_by(MapObjectRow.semantic_label)
    )
    return {label: int(count) for label, count in rows}


def list_objects_not_in_map(session: Session, *, map_id: uuid.UUID, object_ids: Iterable[uuid.UUID]) -> list[uuid.UUID]:
    """Those of ``object_ids`` that are not objects of the map (unknown, or another map's), sorted."""
    wanted = set(object_ids)
    found = set(
        session.scalars(select(MapObjectRow.id).where(MapObjectRow.map_id == map_id, MapObjectRow.id.in_(wanted)))
    )
    return sorted(wanted - found)

"""Graph exports: a stored session's graph, or the map itself now or as of a session or a time.

Formats: ``spark_dsg`` (Spark-DSG JSON in the current encoding, header included), ``sparkdsg`` (Spark-DSG
binary), both written by the spark-dsg library, and ``node_link`` (networkx node-link JSON). In the Spark-DSG
formats what this project adds lives in each node's spark-dsg metadata under ``react_sg`` (see
:mod:`react_sg_client.spark_dsg`), so a spark-dsg load and save keeps every object's identity, and
:func:`react_sg_client.spark_dsg.read_spark_dsg` returns it among the object's attributes.

The map export has one object node per object of the map (``O(0)``, ``O(1)``, ... in object-id order) with
its identity, state, label, cluster and last position as of the moment asked for, and one room node per room
(of one session's graph) those objects were last seen in, joined to its objects.
"""

from __future__ import annotations

import json
import uuid
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Any, Literal

import numpy as np
from sqlalchemy.orm import Session

from graph_store import queries
from graph_store.records import MapInfo, ObjectInfo, ObjectRoom, SessionGraph
from react_sg_client.session import BoundingBox, Edge, ObjectNode, SceneNode, SessionData
from react_sg_client.spark_dsg import BINARY_SUFFIX, JSON_SUFFIX, METADATA_KEY, dsg_bytes, session_to_dsg

Format = Literal["spark_dsg", "sparkdsg", "node_link"]
FORMATS: tuple[Format, ...] = ("spark_dsg", "sparkdsg", "node_link")
#: Media type of each format's body.
MEDIA_TYPES: dict[Format, str] = {
    "spark_dsg": "application/json",
    "sparkdsg": "application/octet-stream",
    "node_link": "application/json",
}
#: File name ending of each format.
SUFFIXES: dict[Format, str] = {"spark_dsg": JSON_SUFFIX, "sparkdsg": BINARY_SUFFIX, "node_link": JSON_SUFFIX}

LAYERS = {3: "places", 4: "rooms", 5: "buildings"}


def _session_data(graph: SessionGraph) -> tuple[SessionData, dict[str, dict[str, Any]]]:
    """The stored graph as a session, and the identity of each object node (symbol → ``{"object_id": ...}``)."""
    objects = tuple(
        ObjectNode(
            symbol=o.symbol,
            semantic_label=o.semantic_label,
            position=np.asarray(o.position),
            bbox=BoundingBox(
                min=np.asarray(o.bbox_min),
                max=np.asarray(o.bbox_max),
                oriented_size=None if o.bbox_oriented_size is None else np.asarray(o.bbox_oriented_size),
            )
            if o.bbox_min is not None and o.bbox_max is not None
            else None,
            attributes=dict(o.attributes),
        )
        for o in graph.observations
    )
    identities = {o.symbol: {"object_id": str(o.object_id)} for o in graph.observations if o.object_id is not None}
    layers: dict[int, list[SceneNode]] = {3: [], 4: [], 5: []}
    for n in graph.nodes:
        if n.layer in layers:
            layers[n.layer].append(
                SceneNode(
                    layer=n.layer,
                    symbol=n.symbol,
                    semantic_label=n.semantic_label or "",
                    position=np.asarray(n.position),
                    attributes=dict(n.attributes),
                )
            )
    known = {o.symbol for o in objects} | {n.symbol for nodes in layers.values() for n in nodes}
    edges = tuple(
        Edge(source=e.source, target=e.target, weight=e.weight if e.weight is not None else 1.0)
        for e in graph.edges
        if e.source in known and e.target in known
    )
    data = SessionData(
        map_name="export",
        robot="export",
        session_id="export",
        started_at=datetime.now(UTC),
        objects=objects,
        places=tuple(layers[3]),
        rooms=tuple(layers[4]),
        buildings=tuple(layers[5]),
        edges=edges,
    )
    return data, identities


def session_graph_bytes(graph: SessionGraph, format: Format, *, session_id: uuid.UUID | None = None) -> bytes:
    """A stored session's whole graph in ``format``, with the stable identity of every recognised object."""
    if format == "node_link":
        return json.dumps(node_link(graph)).encode()
    data, identities = _session_data(graph)
    about = {"export": "session", "session_id": None if session_id is None else str(session_id)}
    return dsg_bytes(session_to_dsg(data, node_metadata=identities, graph_metadata=about), SUFFIXES[format])


def node_link(graph: SessionGraph) -> dict[str, Any]:
    """networkx node-link JSON (``networkx.node_link_graph(data, edges="links")`` reads it back)."""
    nodes: list[dict[str, Any]] = [
        {
            "id": o.symbol,
            "layer": 2,
            "semantic_label": o.semantic_label,
            "position": list(o.position),
            "object_id": str(o.object_id) if o.object_id else None,
            "attributes": dict(o.attributes),
        }
        for o in graph.observations
    ]
    nodes += [
        {
            "id": n.symbol,
            "layer": n.layer,
            "semantic_label": n.semantic_label,
            "position": list(n.position),
            "attributes": dict(n.attributes),
        }
        for n in graph.nodes
    ]
    links = [{"source": e.source, "target": e.target, "weight": e.weight} for e in graph.edges]
    return {"directed": False, "multigraph": False, "graph": {}, "nodes": nodes, "links": links}


# --- the map itself -------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class MapSnapshot:
    """A map's objects and the rooms they were last seen in, now or as of a session or a time."""

    map_name: str
    as_of: datetime | None
    as_of_session: uuid.UUID | None
    objects: tuple[ObjectInfo, ...]
    rooms: dict[uuid.UUID, ObjectRoom]


def map_snapshot(
    db: Session, *, map_info: MapInfo, as_of: datetime | None = None, as_of_session: uuid.UUID | None = None
) -> MapSnapshot:
    """Every object of the map (any state) with its room, as :func:`graph_store.queries.list_objects` gives it.

    Raises :class:`graph_store.errors.NotFoundError` for a session of another map and
    :class:`graph_store.errors.InvalidDataError` for one not applied yet.
    """
    objects = queries.list_objects(db, map_id=map_info.id, as_of=as_of, as_of_session=as_of_session)
    rooms = queries.list_object_rooms(db, map_id=map_info.id, as_of=as_of, as_of_session=as_of_session)
    return MapSnapshot(map_info.name, as_of, as_of_session, tuple(objects), rooms)


def _room_symbols(snapshot: MapSnapshot) -> dict[tuple[uuid.UUID, str], str]:
    """Export symbol of each (session, room symbol): the room's own symbol unless two sessions' rooms share it."""
    keys = sorted({(r.room.symbol, str(r.session_id)) for r in snapshot.rooms.values()})
    symbols = [symbol for symbol, _ in keys]
    unique = len(set(symbols)) == len(symbols)
    return {
        (uuid.UUID(session), symbol): symbol if unique else f"R({index})"
        for index, (symbol, session) in enumerate(keys)
    }


def _identity(obj: ObjectInfo) -> dict[str, Any]:
    return {
        "object_id": str(obj.id),
        "state": obj.state.value,
        "cluster_id": str(obj.cluster_id),
        "first_session_id": str(obj.first_session_id),
        "last_seen_session_id": str(obj.last_seen_session_id),
    }


def _map_session(snapshot: MapSnapshot) -> tuple[SessionData, dict[str, dict[str, Any]]]:
    room_symbols = _room_symbols(snapshot)
    rooms: dict[str, SceneNode] = {}
    metadata: dict[str, dict[str, Any]] = {}
    objects: list[ObjectNode] = []
    edges: list[Edge] = []
    for index, obj in enumerate(snapshot.objects):
        symbol = f"O({index})"
        objects.append(ObjectNode(symbol, obj.semantic_label, np.asarray(obj.position, dtype=np.float64)))
        metadata[symbol] = _identity(obj)
        found = snapshot.rooms.get(obj.id)
        if found is None:
            continue
        room_symbol = room_symbols[(found.session_id, found.room.symbol)]
        if room_symbol not in rooms:
            rooms[room_symbol] = SceneNode(
                4, room_symbol, found.room.semantic_label or "", np.asarray(found.room.position, dtype=np.float64)
            )
            metadata[room_symbol] = {"session_id": str(found.session_id), "symbol": found.room.symbol}
        metadata[symbol] |= {"room": room_symbol, "room_label": found.room.semantic_label}
        edges.append(Edge(room_symbol, symbol, 1.0))
    data = SessionData(
        map_name=snapshot.map_name,
        robot="export",
        session_id="map",
        started_at=datetime.now(UTC),
        objects=tuple(objects),
        rooms=tuple(sorted(rooms.values(), key=lambda room: room.symbol)),
        edges=tuple(edges),
    )
    return data, metadata


def _about(snapshot: MapSnapshot) -> dict[str, Any]:
    return {
        "export": "map",
        "map": snapshot.map_name,
        "as_of": None if snapshot.as_of is None else snapshot.as_of.isoformat(),
        "as_of_session": None if snapshot.as_of_session is None else str(snapshot.as_of_session),
        "exported_at": datetime.now(UTC).isoformat(),
    }


def map_node_link(snapshot: MapSnapshot) -> dict[str, Any]:
    """The map as networkx node-link JSON: object nodes (id = object id) and room nodes, joined."""
    data, metadata = _map_session(snapshot)
    nodes: list[dict[str, Any]] = [
        {
            "id": metadata[o.symbol]["object_id"],
            "layer": 2,
            "semantic_label": o.semantic_label,
            "position": o.position.tolist(),
            **{k: v for k, v in metadata[o.symbol].items() if k != "object_id"},
        }
        for o in data.objects
    ]
    nodes += [
        {"id": r.symbol, "layer": 4, "semantic_label": r.semantic_label, "position": r.position.tolist()}
        | metadata[r.symbol]
        for r in data.rooms
    ]
    ids = {o.symbol: metadata[o.symbol]["object_id"] for o in data.objects}
    links = [{"source": e.source, "target": ids[e.target], "weight": e.weight} for e in data.edges]
    return {
        "directed": False,
        "multigraph": False,
        "graph": {METADATA_KEY: _about(snapshot)},
        "nodes": nodes,
        "links": links,
    }


def map_graph_bytes(snapshot: MapSnapshot, format: Format) -> bytes:
    """The map in ``format``: the body of ``GET /maps/{map}/graph`` and the file of ``react-sg export``."""
    if format == "node_link":
        return json.dumps(map_node_link(snapshot)).encode()
    data, metadata = _map_session(snapshot)
    return dsg_bytes(session_to_dsg(data, node_metadata=metadata, graph_metadata=_about(snapshot)), SUFFIXES[format])

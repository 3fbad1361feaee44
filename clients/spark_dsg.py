"""Spark-DSG graph JSON ⇄ :class:`clients.session.SessionData` (no frames or views: those live beside it).

Hydra writes its scene graph with Spark-DSG as JSON: ``{"directed", "multigraph", "layer_ids",
"mesh_layer_id", "nodes": [{"id", "layer", "attributes": {...}}], "edges": [{"source", "target",
"info": {"weight", ...}}], "mesh_edges"}``. Node ids are 64-bit symbols (top byte the category character:
``O`` objects, ``p`` places, ``R`` rooms, ``B`` buildings, ``a`` agent poses). Attributes carry ``type``
(``ObjectNodeAttributes``, ``PlaceNodeAttributes``, ...), ``position``, an integer ``semantic_label`` and a
``bounding_box`` (``min``/``max``/``world_P_center``; ``type`` ``INVALID`` when absent).

Agent nodes sit on layer 2 next to the objects in real files, so objects are told apart by their attribute
type (or their ``O`` category when the type is missing), never by layer alone. Integer labels are turned
into names through, in order: an explicit ``label_names`` mapping, the file's ``metadata.labelspace``
(``{"5": "chair"}``; written by :func:`session_to_spark_dsg`), or the decimal string of the integer.
Per-node extras of this project travel in ``attributes.react_attributes``.
"""

from __future__ import annotations

import json
import logging
from collections import Counter
from collections.abc import Mapping
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from clients.errors import InvalidSessionError
from clients.session import (
    LAYER_BUILDINGS,
    LAYER_OBJECTS,
    LAYER_PLACES,
    LAYER_ROOMS,
    BoundingBox,
    CoveredRegion,
    Edge,
    FloatArray,
    Frame,
    ObjectNode,
    SceneNode,
    SessionData,
    decode_symbol,
    encode_symbol,
)
from clients.storable import finite_number

logger = logging.getLogger(__name__)

_UPPER_LAYERS = (LAYER_PLACES, LAYER_ROOMS, LAYER_BUILDINGS)
_TYPE_OF_LAYER = {
    LAYER_PLACES: "PlaceNodeAttributes",
    LAYER_ROOMS: "RoomNodeAttributes",
    LAYER_BUILDINGS: "SemanticNodeAttributes",
}
_IGNORED_TYPES = {"AgentNodeAttributes"}


def _expect(value: object, kind: type | tuple[type, ...], where: str) -> Any:
    if not isinstance(value, kind) or (isinstance(value, bool) and kind is not bool):
        names = kind.__name__ if isinstance(kind, type) else " or ".join(k.__name__ for k in kind)
        raise InvalidSessionError(f"{where}: expected {names}, got {value!r}"[:300])
    return value


def _vector(value: object, where: str) -> FloatArray:
    items = _expect(value, list, where)
    if len(items) != 3 or not all(finite_number(v) for v in items):
        raise InvalidSessionError(f"{where}: expected 3 finite numbers, got {value!r}"[:300])
    return np.array(items, dtype=np.float64)


def _label_map(data: Mapping[str, Any], label_names: Mapping[int, str] | None, source: str) -> dict[int, str]:
    if label_names is not None:
        return dict(label_names)
    metadata = data.get("metadata")
    if not isinstance(metadata, Mapping) or "labelspace" not in metadata:
        return {}
    labelspace = _expect(metadata["labelspace"], dict, f"{source}: metadata.labelspace")
    out: dict[int, str] = {}
    for key, name in labelspace.items():
        try:
            out[int(key)] = _expect(name, str, f"{source}: metadata.labelspace[{key!r}]")
        except ValueError as exc:
            raise InvalidSessionError(f"{source}: metadata.labelspace: key {key!r} is not an integer") from exc
    return out


def _bbox(attributes: Mapping[str, Any], where: str) -> BoundingBox | None:
    raw = attributes.get("bounding_box")
    if raw is None:
        return None
    box = _expect(raw, dict, f"{where}.bounding_box")
    if box.get("type") == "INVALID":
        return None
    if "min" in box and "max" in box:
        low = _vector(box["min"], f"{where}.bounding_box.min")
        return BoundingBox(low, _vector(box["max"], f"{where}.bounding_box.max"))
    # Older Hydra files (and the reference code) describe the box by centre and dimensions only.
    center = _vector(box.get("world_P_center"), f"{where}.bounding_box.world_P_center")
    dims = _vector(box.get("dimensions"), f"{where}.bounding_box.dimensions")
    return BoundingBox(center - dims / 2, center + dims / 2)


def object_classes(data: Mapping[str, Any], *, label_names: Mapping[int, str] | None = None) -> Counter[str]:
    """How many object nodes of each class the parsed graph holds, told apart as :func:`session_from_spark_dsg`
    does; a quick lenient pass (malformed nodes are skipped: the full read names them), so a reader can refuse
    an oversized session before building it."""
    try:
        labels = _label_map(data, label_names, "")
    except InvalidSessionError:
        labels = {}
    nodes = data.get("nodes") if isinstance(data, Mapping) else None
    counts: Counter[str] = Counter()
    for node in nodes if isinstance(nodes, list) else ():
        attributes = node.get("attributes") if isinstance(node, dict) else None
        if not isinstance(attributes, dict) or not isinstance(node.get("id"), int):
            continue
        node_type = attributes.get("type")
        if node_type is None and node.get("layer") == LAYER_OBJECTS:
            try:
                is_object = decode_symbol(node["id"])[0] == "O"
            except InvalidSessionError:
                continue
        else:
            is_object = node_type == "ObjectNodeAttributes"
        if is_object:
            label = attributes.get("semantic_label", 0)
            counts[label if isinstance(label, str) else labels.get(label, str(label))] += 1
    return counts


def session_from_spark_dsg(
    data: Mapping[str, Any],
    *,
    source: str,
    map_name: str,
    robot: str,
    session_id: str,
    started_at: datetime,
    label_names: Mapping[int, str] | None = None,
    frames: tuple[Frame, ...] = (),
    views: Mapping[str, tuple[Any, ...]] | None = None,
    covered_region: CoveredRegion | None = None,
) -> SessionData:
    """Build a session from parsed Spark-DSG JSON; ``source`` (a file name) prefixes every error message.

    Objects, places, rooms and buildings are kept with the edges between them; agent nodes and their edges
    are dropped. ``frames`` and ``views`` (symbol → tuple of :class:`clients.session.View`) let the dump
    reader attach the instance memory it read beside the graph.
    """
    _expect(data, dict, f"{source}: top level")
    labels = _label_map(data, label_names, source)
    nodes = _expect(data.get("nodes"), list, f"{source}: nodes")
    objects: list[ObjectNode] = []
    upper: dict[int, list[SceneNode]] = {layer: [] for layer in _UPPER_LAYERS}
    kept: set[str] = set()
    ignored = 0
    for index, raw in enumerate(nodes):
        where = f"{source}: nodes[{index}]"
        node = _expect(raw, dict, where)
        node_id = _expect(node.get("id"), int, f"{where}.id")
        layer = _expect(node.get("layer"), int, f"{where}.layer")
        attributes = _expect(node.get("attributes"), dict, f"{where}.attributes")
        try:
            symbol = decode_symbol(node_id)
        except InvalidSessionError as exc:
            raise InvalidSessionError(f"{where}.id: {exc}") from exc
        node_type = attributes.get("type")
        if node_type is not None:
            _expect(node_type, str, f"{where}.attributes.type")
        is_object = node_type == "ObjectNodeAttributes" or (
            node_type is None and layer == LAYER_OBJECTS and symbol[0] == "O"
        )
        if node_type in _IGNORED_TYPES or (not is_object and layer not in _UPPER_LAYERS):
            ignored += 1
            continue
        where = f"{where}.attributes"
        position = _vector(attributes.get("position"), f"{where}.position")
        raw_label = attributes.get("semantic_label", 0)
        label_id = _expect(raw_label, (int, str), f"{where}.semantic_label")
        if isinstance(label_id, int) and label_names is None and labels and label_id not in labels:
            # A labelspace that lacks a node's label is a broken file: guessing a name would invent a class.
            raise InvalidSessionError(
                f"{where}.semantic_label: {label_id} is not in the labelspace (ids {sorted(labels)[:20]})"[:300]
            )
        label = label_id if isinstance(label_id, str) else labels.get(label_id, str(label_id))
        extras = _expect(attributes.get("react_attributes", {}), dict, f"{where}.react_attributes")
        try:
            if is_object:
                objects.append(
                    ObjectNode(
                        symbol=symbol,
                        semantic_label=label,
                        position=position,
                        bbox=_bbox(attributes, where),
                        views=tuple((views or {}).get(symbol, ())),
                        attributes=extras,
                    )
                )
            else:
                upper[layer].append(SceneNode(layer, symbol, label, position, extras))
        except InvalidSessionError as exc:
            raise InvalidSessionError(f"{where}: {exc}") from exc
        kept.add(symbol)
    edges: list[Edge] = []
    for index, raw in enumerate(_expect(data.get("edges", []), list, f"{source}: edges")):
        where = f"{source}: edges[{index}]"
        edge = _expect(raw, dict, where)
        try:
            ends = [decode_symbol(_expect(edge.get(k), int, f"{where}.{k}")) for k in ("source", "target")]
        except InvalidSessionError as exc:
            raise InvalidSessionError(f"{where}: {exc}") from exc
        if not all(end in kept for end in ends):
            continue  # an edge to an agent pose (or to a node of a layer we do not keep)
        info = _expect(edge.get("info", {}), dict, f"{where}.info")
        weight = _expect(info.get("weight", 1.0), (int, float), f"{where}.info.weight")
        if not finite_number(weight):
            raise InvalidSessionError(f"{where}.info.weight: expected a finite number, got {weight!r}"[:300])
        try:
            edges.append(Edge(ends[0], ends[1], float(weight)))
        except InvalidSessionError as exc:
            raise InvalidSessionError(f"{where}: {exc}") from exc
    if ignored:
        logger.debug("%s: ignored %d nodes that are not objects, places, rooms or buildings", source, ignored)
    try:
        return SessionData(
            map_name=map_name,
            robot=robot,
            session_id=session_id,
            started_at=started_at,
            frames=frames,
            objects=tuple(objects),
            places=tuple(upper[LAYER_PLACES]),
            rooms=tuple(upper[LAYER_ROOMS]),
            buildings=tuple(upper[LAYER_BUILDINGS]),
            edges=tuple(edges),
            covered_region=covered_region,
        )
    except InvalidSessionError as exc:
        raise InvalidSessionError(f"{source}: {exc}") from exc


def read_spark_dsg(
    path: str | Path,
    *,
    map_name: str | None = None,
    robot: str = "hydra",
    session_id: str | None = None,
    started_at: datetime | None = None,
    label_names: Mapping[int, str] | None = None,
) -> SessionData:
    """Import a Spark-DSG JSON file (e.g. a Hydra ``dsg.json``) as a session without images.

    ``map_name`` and ``session_id`` default to the file's stem, ``started_at`` to its modification time
    (Hydra files carry no usable session start).
    """
    path = Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
        # RecursionError: JSON nested deeper than Python's parser goes.
        raise InvalidSessionError(f"{path}: cannot read Spark-DSG JSON: {exc}"[:500]) from exc
    if started_at is None:
        started_at = datetime.fromtimestamp(path.stat().st_mtime, tz=UTC)
    return session_from_spark_dsg(
        data,
        source=str(path),
        map_name=map_name or path.stem,
        robot=robot,
        session_id=session_id or path.stem,
        started_at=started_at,
        label_names=label_names,
    )


def label_ids(session: SessionData) -> dict[str, int]:
    """Integer ids for the session's semantic labels (sorted by name), as written to ``semantic_label``.

    Labels that already are decimal integers (imports of unlabelled Hydra files) keep their number.
    """
    nodes: tuple[ObjectNode | SceneNode, ...] = (*session.objects, *session.places, *session.rooms, *session.buildings)
    names = sorted({node.semantic_label for node in nodes})
    ids = {name: int(name) for name in names if name.isdecimal()}
    next_id = max(ids.values(), default=-1) + 1
    for name in names:
        if name not in ids:
            ids[name] = next_id
            next_id += 1
    return ids


def _box_json(bbox: BoundingBox | None) -> dict[str, Any]:
    identity = {"w": 1.0, "x": 0.0, "y": 0.0, "z": 0.0}
    if bbox is None:
        zero = [0.0, 0.0, 0.0]
        return {"type": "INVALID", "min": zero, "max": zero, "world_P_center": zero, "world_R_center": identity}
    return {
        "type": "AABB",
        "min": bbox.min.tolist(),
        "max": bbox.max.tolist(),
        "world_P_center": bbox.center.tolist(),
        "dimensions": bbox.dimensions.tolist(),
        "world_R_center": identity,
    }


def session_to_spark_dsg(session: SessionData) -> dict[str, Any]:
    """The session's graph as Spark-DSG JSON (same structure as Hydra's files), with a label space.

    Floats are written as Python floats, whose JSON repr round-trips exactly.
    """
    ids = label_ids(session)
    nodes: list[dict[str, Any]] = []
    for obj in session.objects:
        nodes.append(
            {
                "id": encode_symbol(obj.symbol),
                "layer": LAYER_OBJECTS,
                "attributes": {
                    "type": "ObjectNodeAttributes",
                    "name": obj.symbol,
                    "position": obj.position.tolist(),
                    "semantic_label": ids[obj.semantic_label],
                    "bounding_box": _box_json(obj.bbox),
                    "world_R_object": {"w": 1.0, "x": 0.0, "y": 0.0, "z": 0.0},
                    "registered": True,
                    "is_active": False,
                    # The reference code reads mesh_connections; we keep no mesh.
                    "mesh_connections": [],
                    "react_attributes": dict(obj.attributes),
                },
            }
        )
    for node in (*session.places, *session.rooms, *session.buildings):
        nodes.append(
            {
                "id": encode_symbol(node.symbol),
                "layer": node.layer,
                "attributes": {
                    "type": _TYPE_OF_LAYER[node.layer],
                    "name": node.symbol,
                    "position": node.position.tolist(),
                    "semantic_label": ids[node.semantic_label],
                    "bounding_box": _box_json(None),
                    "react_attributes": dict(node.attributes),
                },
            }
        )
    edges = [
        {
            "source": encode_symbol(edge.source),
            "target": encode_symbol(edge.target),
            "info": {"type": "EdgeAttributes", "weight": float(edge.weight), "weighted": True},
        }
        for edge in session.edges
    ]
    return {
        "directed": False,
        "multigraph": False,
        "layer_ids": [LAYER_OBJECTS, LAYER_PLACES, LAYER_ROOMS, LAYER_BUILDINGS],
        "mesh_layer_id": 1,
        "metadata": {"labelspace": {str(i): name for name, i in sorted(ids.items(), key=lambda kv: kv[1])}},
        "nodes": nodes,
        "edges": edges,
        "mesh_edges": [],
    }

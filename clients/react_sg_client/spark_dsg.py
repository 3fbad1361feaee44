"""Spark-DSG scene graphs ⇄ :class:`~react_sg_client.session.SessionData`, read and written with ``spark-dsg``.

Hydra writes its scene graph with Spark-DSG: JSON (``.json``; current files start with a ``SPARK_DSG_header``,
older ones have none and load with spark-dsg's "outdated encoding" warning) or binary (``.sparkdsg``). The
library parses and writes both; this module turns its graph into a session and back. Node ids are 64-bit symbols
(top byte the category character: ``O`` objects, ``p`` places, ``R`` rooms, ``B`` buildings, ``a`` agent poses).

Reading keeps objects (nodes with ``ObjectNodeAttributes``, on any layer), places, rooms and buildings (layers 3,
4, 5) and the edges between kept nodes. What real Hydra output holds and we do not use is tolerated, with one
warning per kind and file (not one per node): agent layers (dropped), a mesh (ignored), nodes of other layers
(dropped), negative place-edge weights (kept, weight 0: travel distance uses positions, never weights), zero
weights, objects without a bounding box or a semantic label (label ``unknown``). Oriented boxes (OBB, RAABB)
give the axis-aligned box of their corners and, when turned about the vertical only, their own sides as the
box's ``oriented_size``. Refused, naming the node or
edge: a missing or non-finite position, a duplicate node id, an edge to a node that is not in the graph.

Integer labels become names through, in order: an explicit ``label_names`` mapping, the graph's labelspace for
that layer (spark-dsg's ``set_labelspace``, written by :func:`session_to_dsg`), the ``metadata.labelspace`` of
files this project wrote before it used spark-dsg, or the decimal string of the integer.

What this project adds to a node lives in the node's spark-dsg metadata under ``react_sg`` (so spark-dsg load and
save keep it): ``attributes`` (the node's attributes), ``bounding_box`` (the exact float64 box and its oriented
sides; spark-dsg keeps boxes in single precision) and, in exports, the identity keys of :data:`IDENTITY_KEYS`
(``object_id``, ...), which the reader returns among the object's attributes.
"""

from __future__ import annotations

import json
import logging
import tempfile
from collections import Counter
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, NotRequired, TypedDict, Unpack

import numpy as np

from react_sg_client.errors import InvalidSessionError
from react_sg_client.extras import import_spark_dsg
from react_sg_client.session import (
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
from react_sg_client.storable import finite_number, storable_json

logger = logging.getLogger(__name__)

#: File name endings of the two encodings; anything else is told apart by its first byte.
JSON_SUFFIX = ".json"
BINARY_SUFFIX = ".sparkdsg"
#: Key of this project's entry in a node's (and the graph's) spark-dsg metadata.
METADATA_KEY = "react_sg"
#: Identity keys an export puts in an object node's metadata; the reader returns them among its attributes.
IDENTITY_KEYS = ("object_id", "state", "cluster_id", "room", "room_label", "first_session_id", "last_seen_session_id")
#: Label of objects whose file gives none.
UNKNOWN_LABEL = "unknown"

_UPPER_LAYERS = (LAYER_PLACES, LAYER_ROOMS, LAYER_BUILDINGS)
#: spark-dsg's attribute class of each upper layer's nodes, by class name (the library is imported lazily).
_ATTRIBUTES_OF_LAYER = {
    LAYER_PLACES: "PlaceNodeAttributes",
    LAYER_ROOMS: "RoomNodeAttributes",
    LAYER_BUILDINGS: "SemanticNodeAttributes",
}
_OBJECT_TYPES = {"ObjectNodeAttributes", "KhronosObjectAttributes"}
# Relative tolerance within which spark-dsg's single-precision box is "the same" as the exact one we stored.
_BOX_RTOL, _BOX_ATOL = 1e-6, 1e-5
# An oriented box whose z axis is this close to vertical (|R[2, 2]| within it of 1) is turned about z only.
_UPRIGHT_TOLERANCE = 1e-3


def _expect(value: object, kind: type | tuple[type, ...], where: str) -> Any:
    if not isinstance(value, kind) or (isinstance(value, bool) and kind is not bool):
        names = kind.__name__ if isinstance(kind, type) else " or ".join(k.__name__ for k in kind)
        raise InvalidSessionError(f"{where}: expected {names}, got {value!r}"[:300])
    return value


@dataclass
class _Tolerated:
    """What a file holds that we tolerate: counted per kind, logged once per kind at the end."""

    source: str
    kinds: dict[str, tuple[int, str]] = field(default_factory=dict)

    def note(self, kind: str, example: str) -> None:
        count, first = self.kinds.get(kind, (0, example))
        self.kinds[kind] = (count + 1, first)

    def log(self) -> None:
        for kind, (count, example) in self.kinds.items():
            logger.warning("%s: %d %s (first: %s)", self.source, count, kind, example)


# --- the JSON document, before spark-dsg sees it -------------------------------------------------------------


def _check_document(data: Mapping[str, Any], source: str) -> dict[int, dict[str, Any]]:
    """Refuse what spark-dsg would accept silently or report without naming the node or edge.

    Hand-written because the library cannot do it: it fills a missing position with zeros, stops at the first
    duplicate id or dangling edge with ``failed to add O(0)``, and says ``cannot decode matrix: [3, 1] from 2
    values`` for a bad position without saying whose. Returns the ``attributes.react_attributes`` of files this
    project wrote before it used spark-dsg (which the library drops on load), by node id.
    """
    _expect(data, dict, f"{source}: top level")
    nodes = _expect(data.get("nodes"), list, f"{source}: nodes")
    first_index: dict[int, int] = {}
    legacy: dict[int, dict[str, Any]] = {}
    for index, raw in enumerate(nodes):
        where = f"{source}: nodes[{index}]"
        node = _expect(raw, dict, where)
        node_id = _expect(node.get("id"), int, f"{where}.id")
        layer = _expect(node.get("layer"), int, f"{where}.layer")
        try:
            symbol = decode_symbol(node_id)
        except InvalidSessionError as exc:
            raise InvalidSessionError(f"{where}.id: {exc}") from exc
        if node_id in first_index:
            raise InvalidSessionError(f"{where}.id: duplicate node {symbol} (first at nodes[{first_index[node_id]}])")
        first_index[node_id] = index
        attributes = _expect(node.get("attributes"), dict, f"{where}.attributes")
        node_type = _expect(attributes.get("type"), str, f"{where}.attributes.type")
        partition = node.get("partition", 0)
        if node_type in _OBJECT_TYPES or (layer in _UPPER_LAYERS and partition == 0):
            position = _expect(attributes.get("position"), list, f"{where}.attributes.position")
            if len(position) != 3 or not all(finite_number(v) for v in position):
                raise InvalidSessionError(
                    f"{where}.attributes.position: node {symbol}: expected 3 finite numbers, got {position!r}"[:300]
                )
        if "react_attributes" in attributes:
            legacy[node_id] = _expect(attributes["react_attributes"], dict, f"{where}.attributes.react_attributes")
    for index, raw in enumerate(_expect(data.get("edges", []), list, f"{source}: edges")):
        where = f"{source}: edges[{index}]"
        edge = _expect(raw, dict, where)
        for end in ("source", "target"):
            node_id = _expect(edge.get(end), int, f"{where}.{end}")
            if node_id not in first_index:
                try:
                    name = decode_symbol(node_id)
                except InvalidSessionError:
                    name = str(node_id)
                raise InvalidSessionError(f"{where}.{end}: node {name} is not in the graph")
        info = _expect(edge.get("info", {}), dict, f"{where}.info")
        if "weight" in info and not finite_number(info["weight"]):
            raise InvalidSessionError(f"{where}.info.weight: expected a finite number, got {info['weight']!r}"[:300])
    return legacy


@contextmanager
def _as_file(content: bytes, suffix: str) -> Iterator[Path]:
    """``content`` in a temporary file ending in ``suffix``: spark-dsg reads and writes only named files."""
    with tempfile.TemporaryDirectory(prefix="react-sg-dsg-") as directory:
        path = Path(directory) / f"graph{suffix}"
        path.write_bytes(content)
        yield path


def _load(path: Path, source: str) -> Any:
    try:
        return import_spark_dsg().DynamicSceneGraph.load(str(path))
    except (RuntimeError, ValueError) as exc:  # the library's parse errors (nlohmann, msgpack, its own checks)
        raise InvalidSessionError(f"{source}: spark-dsg cannot load it: {exc}"[:500]) from exc


def _graph_of_document(data: Mapping[str, Any], source: str) -> tuple[Any, dict[int, dict[str, Any]]]:
    legacy = _check_document(data, source)
    try:
        text = json.dumps(data, allow_nan=False)
    except ValueError:  # NaN or infinity somewhere outside a position: name where
        storable_json(data, source)
        raise InvalidSessionError(f"{source}: not valid JSON (NaN or infinity)") from None
    except (TypeError, RecursionError) as exc:
        raise InvalidSessionError(f"{source}: not a JSON document: {exc}"[:300]) from exc
    # ASCII (json.dumps escapes the rest): a lone surrogate reaches the library as an escape it refuses.
    with _as_file(text.encode("ascii"), JSON_SUFFIX) as path:
        return _load(path, source), legacy


# --- spark-dsg graph → session --------------------------------------------------------------------------------


def object_classes(data: Mapping[str, Any]) -> Counter[str]:
    """How many object nodes of each class a parsed Spark-DSG JSON graph holds, by its raw ``semantic_label``.

    A quick lenient pass over the JSON (malformed nodes are skipped: the full read names them), so a reader can
    refuse an oversized session before the library builds it. Labels are named through the objects layer's
    labelspace (spark-dsg's ``metadata.labelspaces._l2p0``, else our older ``metadata.labelspace``), as the
    full read names them, so the counts compare with a map's objects by label.
    """
    metadata = data.get("metadata") if isinstance(data, Mapping) else None
    names: dict[int, str] = {}
    if isinstance(metadata, Mapping):
        spaces = metadata.get("labelspaces")
        pairs = spaces.get(f"_l{LAYER_OBJECTS}p0") if isinstance(spaces, Mapping) else None
        for pair in pairs if isinstance(pairs, list) else ():
            if isinstance(pair, list) and len(pair) == 2 and isinstance(pair[0], int) and isinstance(pair[1], str):
                names[pair[0]] = pair[1]
        legacy = metadata.get("labelspace")
        for key, name in legacy.items() if isinstance(legacy, Mapping) and not names else ():
            if isinstance(key, str) and key.isdigit() and isinstance(name, str):
                names[int(key)] = name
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
            label = attributes.get("semantic_label")
            counts[names.get(label, str(label)) if isinstance(label, int) else str(label)] += 1
    return counts


def _labelspaces(
    graph: Any, data_metadata: Mapping[str, Any], label_names: Mapping[int, str] | None, source: str
) -> Any:
    """``label(layer, id) -> name`` by the precedence the module docstring gives."""
    legacy: dict[int, str] = {}
    raw = data_metadata.get("labelspace")
    if raw is not None:
        for key, name in _expect(raw, dict, f"{source}: metadata.labelspace").items():
            try:
                legacy[int(key)] = _expect(name, str, f"{source}: metadata.labelspace[{key!r}]")
            except ValueError as exc:
                raise InvalidSessionError(f"{source}: metadata.labelspace: key {key!r} is not an integer") from exc
    spaces: dict[int, dict[int, str]] = {}
    for layer in (LAYER_OBJECTS, *_UPPER_LAYERS):
        spaces[layer] = dict(graph.get_labelspace(layer, 0).labels_to_names)

    def label(layer: int, value: int) -> str:
        if label_names is not None:
            return label_names.get(value, str(value))
        if value in spaces[layer]:
            return spaces[layer][value]
        if layer == LAYER_OBJECTS and (spaces[layer] or legacy) and value not in legacy:
            # A labelspace that lacks an object's label is a broken file: guessing a name would invent a class.
            known = sorted(spaces[layer] or legacy)[:20]
            raise InvalidSessionError(f"{source}: semantic_label {value} is not in the labelspace (ids {known})")
        return legacy.get(value, str(value))

    return label


def _box(attributes: Any, react: Mapping[str, Any], where: str) -> BoundingBox | None:
    box = attributes.bounding_box
    if not box.is_valid():
        return None
    # The world corners give the axis-aligned box of any box type (an OBB's min and max are its own frame's).
    corners = np.asarray(box.corners(), dtype=np.float64)
    low, high = corners.min(axis=0), corners.max(axis=0)
    oriented = _oriented_size(box)
    exact = react.get("bounding_box")
    if isinstance(exact, dict):
        try:
            mine = BoundingBox(
                np.asarray(exact.get("min")), np.asarray(exact.get("max")), exact.get("oriented_size", oriented)
            )
        except (InvalidSessionError, TypeError, ValueError):
            mine = None
        # The same box as the library's (up to its single precision): use our exact values. Anything else means
        # another tool changed the box after we wrote it, and the library's box wins.
        if (
            mine is not None
            and np.allclose(mine.min, low, _BOX_RTOL, _BOX_ATOL)
            and np.allclose(mine.max, high, _BOX_RTOL, _BOX_ATOL)
        ):
            return mine
    try:
        return BoundingBox(low, high, oriented)
    except InvalidSessionError as exc:
        raise InvalidSessionError(f"{where}.bounding_box: {exc}") from exc


def _oriented_size(box: Any) -> FloatArray | None:
    """An oriented box's own sides when it is turned about the vertical only (Hydra's OBB and RAABB), else None."""
    if not box.has_rotation():
        return None
    rotation = np.asarray(box.world_R_center, dtype=np.float64)
    if abs(abs(rotation[2, 2]) - 1.0) > _UPRIGHT_TOLERANCE:
        return None  # tilted: its sides are not a footprint and a height
    sides = np.asarray(box.dimensions, dtype=np.float64)
    return sides if bool(np.all(sides > 0)) else None


def _react_metadata(attributes: Any, where: str) -> dict[str, Any]:
    metadata = dict(attributes.metadata.get())
    react = metadata.get(METADATA_KEY, {})
    return dict(_expect(react, dict, f"{where}.metadata.{METADATA_KEY}"))


class DsgSessionFields(TypedDict):
    """What a Spark-DSG graph does not say about its session: the keywords of :func:`session_from_dsg` and
    :func:`session_from_spark_dsg` besides ``source``.

    ``label_names`` (label id → name) name the labels of a graph without a labelspace; ``frames`` and ``views``
    (symbol → tuple of :class:`react_sg_client.session.View`) are instance memory read beside the graph;
    ``covered_region`` the part of the map the session covered.
    """

    map_name: str
    robot: str
    session_id: str
    started_at: datetime
    label_names: NotRequired[Mapping[int, str] | None]
    frames: NotRequired[tuple[Frame, ...]]
    views: NotRequired[Mapping[str, tuple[Any, ...]] | None]
    covered_region: NotRequired[CoveredRegion | None]


def session_from_dsg(
    graph: Any,
    *,
    source: str,
    legacy_attributes: Mapping[int, Mapping[str, Any]] | None = None,
    **fields: Unpack[DsgSessionFields],
) -> SessionData:
    """Build a session from a loaded ``spark_dsg.DynamicSceneGraph``; ``source`` prefixes every error message.

    Nodes come in the library's order (by layer, then id); the graph is a set, and nothing downstream depends on
    the order. ``legacy_attributes`` (node id → attributes) are the ``react_attributes`` of older files.
    """
    try:
        return _session_from_dsg(graph, source=source, fields=fields, legacy_attributes=legacy_attributes)
    except InvalidSessionError:
        raise
    except (RuntimeError, ValueError) as exc:  # spark-dsg parses labelspaces and metadata only when asked
        raise InvalidSessionError(f"{source}: spark-dsg cannot read it: {exc}"[:500]) from exc


def _session_from_dsg(
    graph: Any,
    *,
    source: str,
    fields: DsgSessionFields,
    legacy_attributes: Mapping[int, Mapping[str, Any]] | None,
) -> SessionData:
    label_names, views = fields.get("label_names"), fields.get("views")
    tolerated = _Tolerated(source)
    no_label_value = int(import_spark_dsg().SemanticNodeAttributes.NO_SEMANTIC_LABEL)
    graph_metadata = dict(graph.metadata.get())
    label = _labelspaces(graph, graph_metadata, label_names, source)
    objects: list[ObjectNode] = []
    upper: dict[int, list[SceneNode]] = {layer: [] for layer in _UPPER_LAYERS}
    kept: set[int] = set()
    for node in graph.nodes:
        key = node.layer
        symbol = decode_symbol(int(node.id.value))
        where = f"{source}: node {symbol}"
        attributes = node.attributes
        kind = type(attributes).__name__
        is_object = kind in _OBJECT_TYPES
        if kind == "AgentNodeAttributes":
            tolerated.note("agent nodes dropped (an agent layer)", symbol)
            continue
        if not is_object and (key.layer not in _UPPER_LAYERS or key.partition != 0):
            tolerated.note("nodes of layers we do not keep dropped", f"{symbol} on layer {key}")
            continue
        position = np.array(attributes.position, dtype=np.float64)  # a copy: the binding returns a view
        if position.shape != (3,) or not np.all(np.isfinite(position)):
            raise InvalidSessionError(f"{where}: position must be 3 finite numbers, got {position.tolist()}")
        react = _react_metadata(attributes, where)
        extras = dict(_expect(react.get("attributes", {}), dict, f"{where}.metadata.{METADATA_KEY}.attributes"))
        extras = {**(legacy_attributes or {}).get(int(node.id.value), {}), **extras}
        raw_label = int(getattr(attributes, "semantic_label", no_label_value))
        no_label = raw_label == no_label_value
        try:
            if is_object:
                extras.update({k: react[k] for k in IDENTITY_KEYS if k in react})
                bbox = _box(attributes, react, where)
                if bbox is None:
                    tolerated.note("objects without a bounding box", symbol)
                if no_label:
                    tolerated.note(f"objects without a semantic label (labelled {UNKNOWN_LABEL!r})", symbol)
                objects.append(
                    ObjectNode(
                        symbol=symbol,
                        semantic_label=UNKNOWN_LABEL if no_label else label(LAYER_OBJECTS, raw_label),
                        position=position,
                        bbox=bbox,
                        views=tuple((views or {}).get(symbol, ())),
                        attributes=extras,
                    )
                )
            else:
                name = "" if no_label else label(key.layer, raw_label)
                upper[key.layer].append(SceneNode(key.layer, symbol, name, position, extras))
        except InvalidSessionError as exc:
            raise InvalidSessionError(f"{where}: {exc}") from exc
        kept.add(int(node.id.value))
    edges: list[Edge] = []
    for edge in graph.edges:
        if edge.source not in kept or edge.target not in kept:
            continue  # an edge to an agent pose (or to a node of a layer we do not keep)
        ends = decode_symbol(int(edge.source)), decode_symbol(int(edge.target))
        weight = float(edge.info.weight)
        if not np.isfinite(weight):
            raise InvalidSessionError(f"{source}: edge {ends[0]}–{ends[1]}: weight must be finite, got {weight}")
        if weight < 0:
            tolerated.note("edges with a negative weight kept with weight 0", f"{ends[0]}–{ends[1]}: {weight:g}")
            weight = 0.0
        elif weight == 0:
            tolerated.note("edges with weight 0", f"{ends[0]}–{ends[1]}")
        edges.append(Edge(ends[0], ends[1], weight))
    if graph.has_mesh():
        tolerated.note("mesh ignored", "the graph's mesh")
    tolerated.log()
    try:
        return SessionData(
            map_name=fields["map_name"],
            robot=fields["robot"],
            session_id=fields["session_id"],
            started_at=fields["started_at"],
            frames=fields.get("frames", ()),
            objects=tuple(objects),
            places=tuple(upper[LAYER_PLACES]),
            rooms=tuple(upper[LAYER_ROOMS]),
            buildings=tuple(upper[LAYER_BUILDINGS]),
            edges=tuple(edges),
            covered_region=fields.get("covered_region"),
        )
    except InvalidSessionError as exc:
        raise InvalidSessionError(f"{source}: {exc}") from exc


def session_from_spark_dsg(data: Mapping[str, Any], *, source: str, **fields: Unpack[DsgSessionFields]) -> SessionData:
    """Build a session from parsed Spark-DSG JSON (any version); ``source`` (a file name) prefixes every error.

    ``frames`` and ``views`` (symbol → tuple of :class:`react_sg_client.session.View`) let the dump reader attach the
    instance memory it read beside the graph.
    """
    graph, legacy = _graph_of_document(data, source)
    return session_from_dsg(graph, source=source, legacy_attributes=legacy, **fields)


def read_spark_dsg(
    path: str | Path,
    *,
    map_name: str | None = None,
    robot: str = "hydra",
    session_id: str | None = None,
    started_at: datetime | None = None,
    label_names: Mapping[int, str] | None = None,
) -> SessionData:
    """Import a Spark-DSG file, JSON of any version or binary ``.sparkdsg`` (told apart by content), as a session
    without images.

    ``map_name`` and ``session_id`` default to the file's stem, ``started_at`` to its modification time
    (Hydra files carry no usable session start).
    """
    path = Path(path)
    source = str(path)
    try:
        content = path.read_bytes()
        when = datetime.fromtimestamp(path.stat().st_mtime, tz=UTC)
    except OSError as exc:
        raise InvalidSessionError(f"{path}: cannot read Spark-DSG file: {exc}"[:500]) from exc
    names = DsgSessionFields(
        map_name=map_name or path.stem,
        robot=robot,
        session_id=session_id or path.stem,
        started_at=started_at or when,
        label_names=label_names,
    )
    if not content.lstrip().startswith(b"{"):  # JSON is an object; the binary encoding starts with its header
        if path.suffix.lower() == BINARY_SUFFIX:
            graph = _load(path, source)
        else:  # spark-dsg picks the encoding by the file's ending
            with _as_file(content, BINARY_SUFFIX) as copy:
                graph = _load(copy, source)
        return session_from_dsg(graph, source=source, **names)
    try:
        data = json.loads(content.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
        # RecursionError: JSON nested deeper than Python's parser goes.
        raise InvalidSessionError(f"{path}: cannot read Spark-DSG JSON: {exc}"[:500]) from exc
    return session_from_spark_dsg(data, source=source, **names)


# --- session → spark-dsg graph --------------------------------------------------------------------------------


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


def _react(attributes: Mapping[str, Any], extra: Mapping[str, Any] | None, bbox: BoundingBox | None) -> dict[str, Any]:
    entry: dict[str, Any] = {"attributes": dict(attributes), **(extra or {})}
    if bbox is not None:
        entry["bounding_box"] = {"min": bbox.min.tolist(), "max": bbox.max.tolist()}
        if bbox.oriented_size is not None:
            entry["bounding_box"]["oriented_size"] = bbox.oriented_size.tolist()
    return {METADATA_KEY: entry}


def session_to_dsg(
    session: SessionData,
    *,
    node_metadata: Mapping[str, Mapping[str, Any]] | None = None,
    graph_metadata: Mapping[str, Any] | None = None,
) -> Any:
    """The session's graph as a ``spark_dsg.DynamicSceneGraph``, with a labelspace for each layer.

    ``node_metadata`` (symbol → JSON) adds keys (an export's identities) to a node's ``react_sg`` metadata;
    ``graph_metadata`` is the graph's ``react_sg`` metadata.
    """
    spark_dsg = import_spark_dsg()
    ids = label_ids(session)
    extra = node_metadata or {}
    graph = spark_dsg.DynamicSceneGraph()
    for obj in session.objects:
        attrs = spark_dsg.ObjectNodeAttributes()
        attrs.name = obj.symbol
        attrs.position = obj.position
        attrs.semantic_label = ids[obj.semantic_label]
        attrs.registered = True
        attrs.is_active = False
        if obj.bbox is not None:
            attrs.bounding_box = spark_dsg.BoundingBox(obj.bbox.dimensions, obj.bbox.center)
        attrs.metadata.set(_react(obj.attributes, extra.get(obj.symbol), obj.bbox))
        graph.add_node(LAYER_OBJECTS, encode_symbol(obj.symbol), attrs)
    for node in (*session.places, *session.rooms, *session.buildings):
        attrs = getattr(spark_dsg, _ATTRIBUTES_OF_LAYER[node.layer])()
        attrs.name = node.symbol
        attrs.position = node.position
        attrs.semantic_label = ids[node.semantic_label]
        attrs.metadata.set(_react(node.attributes, extra.get(node.symbol), None))
        graph.add_node(node.layer, encode_symbol(node.symbol), attrs)
    for edge in session.edges:
        info = spark_dsg.EdgeAttributes()
        info.weight = float(edge.weight)
        info.weighted = True
        if not graph.insert_edge(encode_symbol(edge.source), encode_symbol(edge.target), info):
            logger.debug("edge %s–%s given twice; written once", edge.source, edge.target)
    labelspace = spark_dsg.Labelspace({i: name for name, i in ids.items()})
    for layer in (LAYER_OBJECTS, *_UPPER_LAYERS):
        graph.set_labelspace(labelspace, layer, 0)
    graph.metadata.add({METADATA_KEY: dict(graph_metadata or {})})
    return graph


def _suffix_of(path: Path) -> str:
    suffix = path.suffix.lower()
    if suffix not in (JSON_SUFFIX, BINARY_SUFFIX):
        raise InvalidSessionError(f"{path}: a Spark-DSG file ends in {JSON_SUFFIX} or {BINARY_SUFFIX}")
    return suffix


def write_dsg(graph: Any, path: str | Path) -> Path:
    """Save a spark-dsg graph as JSON (``.json``, with its header) or binary (``.sparkdsg``), by extension."""
    path = Path(path)
    _suffix_of(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    graph.save(str(path), include_mesh=False)
    return path


def write_spark_dsg(
    session: SessionData,
    path: str | Path,
    *,
    node_metadata: Mapping[str, Mapping[str, Any]] | None = None,
    graph_metadata: Mapping[str, Any] | None = None,
) -> Path:
    """Write the session's graph with spark-dsg, JSON or binary by the file's extension; returns the path."""
    return write_dsg(session_to_dsg(session, node_metadata=node_metadata, graph_metadata=graph_metadata), path)


def dsg_bytes(graph: Any, suffix: str) -> bytes:
    """What :func:`write_dsg` would write to a file ending in ``suffix``."""
    with tempfile.TemporaryDirectory(prefix="react-sg-dsg-") as directory:
        return write_dsg(graph, Path(directory) / f"graph{suffix}").read_bytes()


def session_to_spark_dsg(session: SessionData) -> dict[str, Any]:
    """The session's graph as Spark-DSG JSON in spark-dsg's current encoding (header included).

    Floats round-trip exactly (positions are doubles in spark-dsg; boxes also travel exactly in ``react_sg``).
    """
    document: dict[str, Any] = json.loads(dsg_bytes(session_to_dsg(session), JSON_SUFFIX))
    return document

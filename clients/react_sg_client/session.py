"""The in-memory model of one mapping session, shared by every reader, writer and producer in ``react_sg_client``.

A session is what one robot saw in one pass through one map: RGB frames with camera poses, the object layer
of its scene graph (each object with its masks on those frames), the places / rooms / buildings layers with
their edges, and optionally the region of the map it covered. The dump reader/writer (``react_sg_client.dump``), the
Spark-DSG importer (``react_sg_client.spark_dsg``), the simulator (``lab.sim``) and later the robot publisher
and the service's ingestion all speak this model.

Everything is a frozen dataclass over NumPy arrays. Construction validates shapes, dtypes, finiteness and
references (a view must point at an existing frame and have that frame's size; an edge must join existing
nodes), raising :class:`react_sg_client.errors.InvalidSessionError`; readers of untrusted files prefix the message
with the file and field. Classes holding arrays compare by identity (``eq=False``: NumPy arrays have no
single truth value); use :func:`session_differences` to compare two sessions by value.

Conventions: world frame z up, metres. ``world_T_camera`` maps camera coordinates to world coordinates in
the OpenCV camera convention (x right, y down, z forward). Node symbols follow Spark-DSG (``"O(12)"``:
category character and index), and are only unique inside one session.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from typing import Any, TypeVar

import numpy as np
from numpy.typing import NDArray

from react_sg_client.errors import InvalidSessionError
from react_sg_client.png import is_plain_rgb_png
from react_sg_client.storable import finite_number, storable_json, storable_text

FloatArray = NDArray[np.float64]
UInt8Array = NDArray[np.uint8]
BoolArray = NDArray[np.bool_]

#: Spark-DSG layer ids.
LAYER_OBJECTS = 2
LAYER_PLACES = 3
LAYER_ROOMS = 4
LAYER_BUILDINGS = 5

#: JSON-compatible attribute values (what an attribute dict may hold so that every writer can store it).
JsonValue = Any

_SYMBOL_RE = re.compile(r"^([!-~])\((\d+)\)$")
_INDEX_BITS = 56
_INDEX_MASK = (1 << _INDEX_BITS) - 1


def decode_symbol(node_id: int) -> str:
    """Turn a 64-bit Spark-DSG node id into its symbol: the top byte is the category character.

    ``decode_symbol(5692549928996306956) == "O(12)"``.
    """
    if not isinstance(node_id, int) or isinstance(node_id, bool) or not 0 <= node_id < 1 << 64:
        raise InvalidSessionError(f"node id: expected an unsigned 64-bit integer, got {node_id!r}")
    category = node_id >> _INDEX_BITS
    if not 0x21 <= category <= 0x7E:
        raise InvalidSessionError(f"node id {node_id}: top byte {category} is not a printable category character")
    return f"{chr(category)}({node_id & _INDEX_MASK})"


def encode_symbol(symbol: str) -> int:
    """Inverse of :func:`decode_symbol`: ``encode_symbol("O(12)") == (ord("O") << 56) | 12``."""
    match = _SYMBOL_RE.match(symbol) if isinstance(symbol, str) else None
    if match is None or int(match.group(2)) > _INDEX_MASK:
        raise InvalidSessionError(f"node symbol: expected e.g. 'O(12)', got {symbol!r}")
    return (ord(match.group(1)) << _INDEX_BITS) | int(match.group(2))


def _float_array(value: object, shape: tuple[int, ...], what: str) -> FloatArray:
    """Return ``value`` as a finite float64 array of ``shape`` (-1 = any length), or raise naming ``what``."""
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError, OverflowError) as exc:  # OverflowError: an int beyond float64
        raise InvalidSessionError(f"{what}: expected numbers of shape {shape}, got {value!r}"[:300]) from exc
    if array.ndim != len(shape) or any(want not in (-1, got) for want, got in zip(shape, array.shape, strict=True)):
        raise InvalidSessionError(f"{what}: expected shape {shape}, got {array.shape}")
    if not np.all(np.isfinite(array)):
        raise InvalidSessionError(f"{what}: expected finite numbers, got {array.tolist()!r}")
    return array


def _check_attributes(value: object, where: str) -> None:
    """Attributes are a mapping of JSON values every store holds (see :mod:`react_sg_client.storable`)."""
    if not isinstance(value, Mapping):
        raise InvalidSessionError(f"{where}: expected a mapping, got {type(value).__name__}")
    storable_json(dict(value), where)


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics of a frame, in pixels; images are ``height`` × ``width``."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    def __post_init__(self) -> None:
        if not (isinstance(self.width, int) and isinstance(self.height, int) and self.width > 0 and self.height > 0):
            raise InvalidSessionError(
                f"intrinsics: width/height must be positive ints, got {self.width!r}×{self.height!r}"
            )
        for name in ("fx", "fy", "cx", "cy"):
            value = getattr(self, name)
            if not finite_number(value):
                raise InvalidSessionError(f"intrinsics.{name}: expected a finite number, got {value!r}"[:300])
        if self.fx <= 0 or self.fy <= 0:
            raise InvalidSessionError(f"intrinsics: focal lengths must be positive, got fx={self.fx}, fy={self.fy}")

    def matrix(self) -> FloatArray:
        """The 3×3 camera matrix K."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])


@dataclass(frozen=True, eq=False)
class Frame:
    """One RGB image of the session (a *map view* in the paper).

    ``rgb`` has shape (H, W, 3), dtype uint8, with H × W equal to the intrinsics' size. ``world_T_camera``
    (4, 4) is the camera pose (OpenCV camera axes). ``stamp`` is seconds since the session started. Pose,
    intrinsics and stamp may be None (unknown): matching needs none of them, and the REACT reference layout
    does not guarantee them. ``png``: the PNG file ``rgb`` was decoded from, when a reader kept it so that a
    store can keep those bytes instead of encoding the pixels again; it must be a plain 8-bit RGB PNG of the
    frame's size (:func:`react_sg_client.png.is_plain_rgb_png`, checked here) that decodes to ``rgb`` exactly
    (the reader's word: checking that would cost the decode it saves).
    """

    id: int
    rgb: UInt8Array
    world_T_camera: FloatArray | None = None
    intrinsics: CameraIntrinsics | None = None
    stamp: float | None = None
    png: bytes | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        where = f"frame {self.id!r}"
        if not isinstance(self.id, int) or isinstance(self.id, bool) or self.id < 0:
            raise InvalidSessionError(f"{where}: id must be a non-negative int")
        rgb_ok = isinstance(self.rgb, np.ndarray) and self.rgb.dtype == np.uint8
        if self.intrinsics is not None:
            shape: tuple[int, ...] = (self.intrinsics.height, self.intrinsics.width, 3)
            rgb_ok = rgb_ok and self.rgb.shape == shape
        else:
            shape = (-1, -1, 3)
            rgb_ok = rgb_ok and self.rgb.ndim == 3 and self.rgb.shape[2] == 3 and self.rgb.size > 0
        if not rgb_ok:
            got = (getattr(self.rgb, "shape", None), getattr(self.rgb, "dtype", type(self.rgb)))
            raise InvalidSessionError(f"{where}.rgb: expected uint8 array of shape {shape}, got {got}")
        if self.world_T_camera is not None:
            pose = _float_array(self.world_T_camera, (4, 4), f"{where}.world_T_camera")
            if not np.allclose(pose[3], [0.0, 0.0, 0.0, 1.0]):
                raise InvalidSessionError(
                    f"{where}.world_T_camera: last row must be [0, 0, 0, 1], got {pose[3].tolist()}"
                )
            object.__setattr__(self, "world_T_camera", pose)
        if self.stamp is not None and not finite_number(self.stamp):
            raise InvalidSessionError(f"{where}.stamp: expected a finite number, got {self.stamp!r}"[:300])
        if self.png is not None and not is_plain_rgb_png(self.png, self.rgb.shape[1], self.rgb.shape[0]):
            raise InvalidSessionError(
                f"{where}.png: expected the bytes of a plain 8-bit RGB PNG of "
                f"{self.rgb.shape[1]}x{self.rgb.shape[0]} pixels"
            )


@dataclass(frozen=True, eq=False)
class View:
    """One mask of one object on one frame (an *instance view*): ``mask`` (H, W) bool, the frame's size."""

    frame_id: int
    mask: BoolArray

    def __post_init__(self) -> None:
        if not isinstance(self.mask, np.ndarray) or self.mask.dtype != np.bool_ or self.mask.ndim != 2:
            got = (getattr(self.mask, "shape", None), getattr(self.mask, "dtype", type(self.mask)))
            raise InvalidSessionError(f"view on frame {self.frame_id!r}: mask must be a 2-D bool array, got {got}")

    @property
    def pixel_count(self) -> int:
        """Number of mask pixels."""
        return int(np.count_nonzero(self.mask))

    def box(self) -> tuple[int, int, int, int]:
        """Pixel box of the mask as ``(row_min, col_min, row_max, col_max)``, inclusive; raises if empty."""
        rows = np.flatnonzero(self.mask.any(axis=1))
        cols = np.flatnonzero(self.mask.any(axis=0))
        if rows.size == 0:
            raise InvalidSessionError(f"view on frame {self.frame_id}: mask is empty")
        return int(rows[0]), int(cols[0]), int(rows[-1]), int(cols[-1])


@dataclass(frozen=True, eq=False)
class BoundingBox:
    """Axis-aligned box in world coordinates; ``min`` and ``max`` have shape (3,), ``min <= max``.

    ``oriented_size`` (3,), optional, is the object's own box where the mapper fits one (Hydra's OBB): the
    sides of its footprint rectangle turned with the object, then its height, all > 0. The axis-aligned sides
    change as an object turns; these do not, so the matcher can compare shapes with them.
    """

    min: FloatArray
    max: FloatArray
    oriented_size: FloatArray | None = None

    def __post_init__(self) -> None:
        low = _float_array(self.min, (3,), "bounding_box.min")
        high = _float_array(self.max, (3,), "bounding_box.max")
        if np.any(low > high):
            raise InvalidSessionError(f"bounding_box: min {low.tolist()} exceeds max {high.tolist()}")
        object.__setattr__(self, "min", low)
        object.__setattr__(self, "max", high)
        if self.oriented_size is not None:
            sides = _float_array(self.oriented_size, (3,), "bounding_box.oriented_size")
            if np.any(sides <= 0):
                raise InvalidSessionError(f"bounding_box.oriented_size: sides must be > 0, got {sides.tolist()}")
            object.__setattr__(self, "oriented_size", sides)

    @property
    def center(self) -> FloatArray:
        """Centre of the box, shape (3,)."""
        return (self.min + self.max) / 2.0

    @property
    def dimensions(self) -> FloatArray:
        """Edge lengths of the box, shape (3,)."""
        return self.max - self.min


@dataclass(frozen=True, eq=False)
class ObjectNode:
    """One object node (layer 2) of the session's graph with its instance memory.

    ``position`` has shape (3,). ``views`` are the object's masks, at most one per frame. ``attributes`` holds
    JSON-compatible extras (captions, VLM features as lists, ...) that writers store verbatim.
    """

    symbol: str
    semantic_label: str
    position: FloatArray
    bbox: BoundingBox | None = None
    views: tuple[View, ...] = ()
    attributes: Mapping[str, JsonValue] = field(default_factory=dict)

    def __post_init__(self) -> None:
        encode_symbol(self.symbol)
        if not isinstance(self.semantic_label, str) or not self.semantic_label:
            raise InvalidSessionError(f"object {self.symbol}: semantic_label must be a non-empty string")
        storable_text(self.semantic_label, f"object {self.symbol}.semantic_label")
        _check_attributes(self.attributes, f"object {self.symbol}.attributes")
        object.__setattr__(self, "position", _float_array(self.position, (3,), f"object {self.symbol}.position"))
        object.__setattr__(self, "views", tuple(self.views))
        frame_ids = [view.frame_id for view in self.views]
        if len(set(frame_ids)) != len(frame_ids):
            raise InvalidSessionError(f"object {self.symbol}: more than one view on the same frame")


@dataclass(frozen=True, eq=False)
class SceneNode:
    """A node of the places (3), rooms (4) or buildings (5) layer; ``position`` has shape (3,)."""

    layer: int
    symbol: str
    semantic_label: str
    position: FloatArray
    attributes: Mapping[str, JsonValue] = field(default_factory=dict)

    def __post_init__(self) -> None:
        encode_symbol(self.symbol)
        if self.layer not in (LAYER_PLACES, LAYER_ROOMS, LAYER_BUILDINGS):
            raise InvalidSessionError(f"node {self.symbol}: layer must be 3, 4 or 5, got {self.layer!r}")
        storable_text(self.semantic_label, f"node {self.symbol}.semantic_label")
        _check_attributes(self.attributes, f"node {self.symbol}.attributes")
        object.__setattr__(self, "position", _float_array(self.position, (3,), f"node {self.symbol}.position"))


@dataclass(frozen=True)
class Edge:
    """An undirected edge between two node symbols of the session, with a non-negative weight."""

    source: str
    target: str
    weight: float = 1.0

    def __post_init__(self) -> None:
        if not finite_number(self.weight) or self.weight < 0:
            raise InvalidSessionError(f"edge {self.source}–{self.target}: weight must be finite and ≥ 0")


@dataclass(frozen=True, eq=False)
class CoveredRegion:
    """The part of the map floor the session observed: a simple polygon in world x, y, shape (K, 2), K ≥ 3.

    The service hands it to the matcher (``matcher.CoveredRegion(polygons=...)``), which owns the inside test.
    """

    polygon: FloatArray

    def __post_init__(self) -> None:
        polygon = _float_array(self.polygon, (-1, 2), "covered_region.polygon")
        if polygon.shape[0] < 3:
            raise InvalidSessionError(f"covered_region.polygon: needs at least 3 vertices, got {polygon.shape[0]}")
        object.__setattr__(self, "polygon", polygon)


@dataclass(frozen=True, eq=False)
class SessionData:
    """One robot's pass through one map: frames, the object layer with views, the upper layers and edges.

    ``started_at`` is timezone-aware. Symbols are unique across all layers; every view's frame exists and has
    the view's size; every edge joins two nodes of the session.
    """

    map_name: str
    robot: str
    session_id: str
    started_at: datetime
    frames: tuple[Frame, ...] = ()
    objects: tuple[ObjectNode, ...] = ()
    places: tuple[SceneNode, ...] = ()
    rooms: tuple[SceneNode, ...] = ()
    buildings: tuple[SceneNode, ...] = ()
    edges: tuple[Edge, ...] = ()
    covered_region: CoveredRegion | None = None

    def __post_init__(self) -> None:
        for name in ("map_name", "robot", "session_id"):
            value = getattr(self, name)
            if not isinstance(value, str) or not value:
                raise InvalidSessionError(f"session.{name}: must be a non-empty string, got {value!r}"[:300])
            storable_text(value, f"session.{name}")
        if not isinstance(self.started_at, datetime) or self.started_at.utcoffset() is None:
            raise InvalidSessionError(f"session.started_at: must be a timezone-aware datetime, got {self.started_at!r}")
        try:
            self.started_at.astimezone(UTC)  # what every store does with it
        except OverflowError:
            raise InvalidSessionError(
                f"session.started_at: {self.started_at.isoformat()} is beyond the years 1..9999 in UTC"
            ) from None
        for name in ("frames", "objects", "places", "rooms", "buildings", "edges"):
            object.__setattr__(self, name, tuple(getattr(self, name)))
        frames: dict[int, Frame] = {}
        for frame in self.frames:
            if frame.id in frames:
                raise InvalidSessionError(f"session.frames: duplicate frame id {frame.id}")
            frames[frame.id] = frame
        layers = ((LAYER_PLACES, self.places), (LAYER_ROOMS, self.rooms), (LAYER_BUILDINGS, self.buildings))
        for layer, scene_nodes in layers:
            for scene_node in scene_nodes:
                if scene_node.layer != layer:
                    raise InvalidSessionError(
                        f"node {scene_node.symbol}: listed on layer {layer} but has layer {scene_node.layer}"
                    )
        symbols: set[str] = set()
        all_nodes: tuple[ObjectNode | SceneNode, ...] = (*self.objects, *self.places, *self.rooms, *self.buildings)
        for node in all_nodes:
            if node.symbol in symbols:
                raise InvalidSessionError(f"session: duplicate node symbol {node.symbol}")
            symbols.add(node.symbol)
        for obj in self.objects:
            for view in obj.views:
                seen_on = frames.get(view.frame_id)
                if seen_on is None:
                    raise InvalidSessionError(f"object {obj.symbol}: view on unknown frame {view.frame_id}")
                if view.mask.shape != seen_on.rgb.shape[:2]:
                    raise InvalidSessionError(
                        f"object {obj.symbol}: mask on frame {view.frame_id} has shape {view.mask.shape}, "
                        f"frame has {seen_on.rgb.shape[:2]}"
                    )
        for edge in self.edges:
            for end in (edge.source, edge.target):
                if end not in symbols:
                    raise InvalidSessionError(f"edge {edge.source}–{edge.target}: unknown node {end}")

    def frame(self, frame_id: int) -> Frame:
        """The frame with this id; raises KeyError when there is none."""
        for frame in self.frames:
            if frame.id == frame_id:
                return frame
        raise KeyError(frame_id)

    def object(self, symbol: str) -> ObjectNode:
        """The object node with this symbol; raises KeyError when there is none."""
        for obj in self.objects:
            if obj.symbol == symbol:
                return obj
        raise KeyError(symbol)

    @property
    def view_count(self) -> int:
        """Total number of views over all objects."""
        return sum(len(obj.views) for obj in self.objects)


NodeT = TypeVar("NodeT", "ObjectNode", "SceneNode")


def _differ_arrays(a: NDArray[Any] | None, b: NDArray[Any] | None) -> bool:
    if a is None or b is None:
        return a is not b
    return a.shape != b.shape or a.dtype != b.dtype or not np.array_equal(a, b)


def _node_differences(where: str, a: ObjectNode | SceneNode, b: ObjectNode | SceneNode) -> list[str]:
    out = []
    if a.semantic_label != b.semantic_label:
        out.append(f"{where}: semantic_label {a.semantic_label!r} != {b.semantic_label!r}")
    if _differ_arrays(a.position, b.position):
        out.append(f"{where}: position {a.position.tolist()} != {b.position.tolist()}")
    if dict(a.attributes) != dict(b.attributes):
        out.append(f"{where}: attributes differ")
    return out


def _by_symbol(nodes: Sequence[NodeT]) -> list[NodeT]:
    return sorted(nodes, key=lambda node: node.symbol)


def _edge_multiset(edges: Sequence[Edge]) -> list[tuple[tuple[str, str], float]]:
    return sorted((tuple(sorted((e.source, e.target))), e.weight) for e in edges)  # type: ignore[misc]


def session_differences(a: SessionData, b: SessionData) -> list[str]:
    """Everything that differs between two sessions, compared by value (arrays exactly); empty when equal.

    Nodes are compared by symbol and edges as undirected ends with a weight, in any order: a graph's nodes and
    edges are sets, and graph libraries (spark-dsg) store them in an order of their own.
    """
    out: list[str] = []
    for name in ("map_name", "robot", "session_id", "started_at"):
        if getattr(a, name) != getattr(b, name):
            out.append(f"{name}: {getattr(a, name)!r} != {getattr(b, name)!r}")
    if [f.id for f in a.frames] != [f.id for f in b.frames]:
        out.append("frame ids differ")
    else:
        for fa, fb in zip(a.frames, b.frames, strict=True):
            if _differ_arrays(fa.rgb, fb.rgb):
                out.append(f"frame {fa.id}: rgb differs")
            if _differ_arrays(fa.world_T_camera, fb.world_T_camera):
                out.append(f"frame {fa.id}: world_T_camera differs")
            if fa.intrinsics != fb.intrinsics or fa.stamp != fb.stamp:
                out.append(f"frame {fa.id}: intrinsics or stamp differ")
    if sorted(o.symbol for o in a.objects) != sorted(o.symbol for o in b.objects):
        out.append("object symbols differ")
    else:
        for oa, ob in zip(_by_symbol(a.objects), _by_symbol(b.objects), strict=True):
            out += _node_differences(f"object {oa.symbol}", oa, ob)
            box_a = None if oa.bbox is None else (oa.bbox.min, oa.bbox.max, oa.bbox.oriented_size)
            box_b = None if ob.bbox is None else (ob.bbox.min, ob.bbox.max, ob.bbox.oriented_size)
            if (box_a is None) != (box_b is None) or (
                box_a is not None and box_b is not None and any(map(_differ_arrays, box_a, box_b))
            ):
                out.append(f"object {oa.symbol}: bbox differs")
            if [v.frame_id for v in oa.views] != [v.frame_id for v in ob.views]:
                out.append(f"object {oa.symbol}: view frames differ")
            elif any(_differ_arrays(va.mask, vb.mask) for va, vb in zip(oa.views, ob.views, strict=True)):
                out.append(f"object {oa.symbol}: a mask differs")
    for layer in ("places", "rooms", "buildings"):
        nodes_a: Sequence[SceneNode] = getattr(a, layer)
        nodes_b: Sequence[SceneNode] = getattr(b, layer)
        if sorted(n.symbol for n in nodes_a) != sorted(n.symbol for n in nodes_b):
            out.append(f"{layer} symbols differ")
        else:
            for na, nb in zip(_by_symbol(nodes_a), _by_symbol(nodes_b), strict=True):
                out += _node_differences(f"{layer[:-1]} {na.symbol}", na, nb)
    if _edge_multiset(a.edges) != _edge_multiset(b.edges):
        out.append("edges differ")
    region_a = None if a.covered_region is None else a.covered_region.polygon
    region_b = None if b.covered_region is None else b.covered_region.polygon
    if _differ_arrays(region_a, region_b):
        out.append("covered_region differs")
    return out

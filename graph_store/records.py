"""Plain values going into and out of the graph store: frozen dataclasses (and one keyword set), never ORM rows.

Positions are ``(x, y, z)`` tuples of floats; vectors are float32 NumPy arrays of shape (d,).
"""

from __future__ import annotations

import uuid
from collections.abc import Mapping
from dataclasses import dataclass, field
from datetime import datetime
from typing import Any, TypedDict

import numpy as np
from numpy.typing import NDArray

from graph_store.models import DecisionKindDb, ObjectStateDb, Provenance, SessionStatus

Vector = NDArray[np.float32]
Position = tuple[float, float, float]


@dataclass(frozen=True)
class ModelInfo:
    """An embedding model version and the dimension of its vectors."""

    id: int
    name: str
    version: str
    dim: int
    card: Mapping[str, Any]


@dataclass(frozen=True)
class MapInfo:
    """A map and the parameters its sessions are matched with."""

    id: uuid.UUID
    name: str
    description: str
    visual_threshold: float
    embedding_model: ModelInfo | None
    applied_sessions: int
    created_at: datetime
    #: Default maximum travel distance of its sessions (metres); None: no gate.
    max_travel_distance: float | None = None
    #: Retention: keep the frame images of its last this many applied sessions; None: keep every frame.
    retention_sessions: int | None = None


@dataclass(frozen=True)
class SessionInfo:
    """A mapping session of one robot on one map."""

    id: uuid.UUID
    map_id: uuid.UUID
    robot: str
    external_id: str
    status: SessionStatus
    started_at: datetime
    ended_at: datetime | None
    applied_at: datetime | None
    sequence: int | None
    parameters: Mapping[str, Any]
    covered_region: list[Any] | None
    error: str | None
    #: The latest zenoh object-layer snapshot stored (0: none).
    snapshot_sequence: int


@dataclass(frozen=True)
class FrameRecord:
    """One captured RGB frame, already encoded (PNG or JPEG bytes)."""

    external_id: str
    width: int
    height: int
    media_type: str
    image: bytes
    captured_at: datetime | None = None
    camera_pose: tuple[float, ...] | None = None


@dataclass(frozen=True)
class ViewPixels:
    """One stored view's frame (encoded) and mask; ``frame_reduced`` once retention kept only its masked pixels."""

    view_id: int
    width: int
    height: int
    mask_box: tuple[int, int, int, int]
    mask: bytes
    image: bytes
    frame_reduced: bool


@dataclass(frozen=True)
class ViewRecord:
    """One mask of an observation on a frame; ``mask`` is bit-packed over ``mask_box`` = (x0, y0, x1, y1)."""

    frame_external_id: str
    mask_box: tuple[int, int, int, int]
    mask: bytes
    embedding: Vector | None = None


@dataclass(frozen=True)
class ObservationRecord:
    """One object node of a session as stored: class, geometry, node embedding and its views."""

    symbol: str
    semantic_label: str
    position: Position
    bbox_min: Position | None = None
    bbox_max: Position | None = None
    # The box's own sides (footprint rectangle turned with the object, then height) where the mapper fit one.
    bbox_oriented_size: Position | None = None
    embedding: Vector | None = None
    view_count: int = 0
    attributes: Mapping[str, Any] = field(default_factory=dict)
    views: tuple[ViewRecord, ...] = ()
    object_id: uuid.UUID | None = None


@dataclass(frozen=True)
class SceneNodeRecord:
    """A non-object node of a session's graph (places 3, rooms 4, buildings 5)."""

    layer: int
    symbol: str
    position: Position
    semantic_label: str | None = None
    attributes: Mapping[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class EdgeRecord:
    """An edge between two node symbols of one session's graph."""

    source: str
    target: str
    weight: float | None = None
    attributes: Mapping[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class SessionGraph:
    """A session's whole 3D scene graph: object nodes, the other layers, and edges."""

    observations: tuple[ObservationRecord, ...]
    nodes: tuple[SceneNodeRecord, ...]
    edges: tuple[EdgeRecord, ...]


@dataclass(frozen=True)
class AttributeWrite:
    """An attribute to store with a change set. Exactly one owner: an observation, an object or a cluster.

    ``observation_symbol`` targets the object the observation is recognised as; ``cluster_key`` the cluster a
    ``ClusterUpdate`` with that key becomes.
    """

    key: str
    value: Any = None
    vector: Vector | None = None
    provenance: Provenance = Provenance.MEASURED
    observation_symbol: str | None = None
    object_id: uuid.UUID | None = None
    cluster_key: str | None = None


@dataclass(frozen=True)
class AttributeInfo:
    """A stored attribute with its provenance."""

    id: int
    key: str
    value: Any
    vector: Vector | None
    provenance: Provenance
    source_session_id: uuid.UUID | None
    object_id: uuid.UUID | None
    cluster_id: uuid.UUID | None
    created_at: datetime


@dataclass(frozen=True)
class AppliedChangeSet:
    """What applying a change set created: its row, the session's place in the map's order, new identities."""

    change_set_id: int
    session_id: uuid.UUID
    sequence: int
    object_ids: Mapping[str, uuid.UUID]
    cluster_ids: Mapping[str, uuid.UUID]


@dataclass(frozen=True)
class ObjectInfo:
    """One object of a map as it stands now, or as of a past time or session."""

    id: uuid.UUID
    map_id: uuid.UUID
    cluster_id: uuid.UUID
    semantic_label: str
    state: ObjectStateDb
    position: Position
    view_count: int
    first_session_id: uuid.UUID
    last_seen_session_id: uuid.UUID


class ObjectQuery(TypedDict, total=False):
    """Which of a map's objects a list keeps, and which page: the keywords of ``queries.list_objects`` and
    ``queries.list_where`` (a key left out, or None, filters nothing).

    ``states`` any of these; ``region`` a box ``((x0, y0, z0), (x1, y1, z1))``; ``room`` a room symbol or
    label (of the object's last sighting); ``as_of`` a time or ``as_of_session`` an applied session: the map
    as it was then; ``limit`` and ``offset`` a page in object-id order.
    """

    semantic_label: str | None
    states: tuple[ObjectStateDb, ...] | None
    room: str | None
    region: tuple[Position, Position] | None
    as_of: datetime | None
    as_of_session: uuid.UUID | None
    limit: int | None
    offset: int


@dataclass(frozen=True)
class ObjectRoom:
    """The room an object was in when last seen, and the session whose graph has that room."""

    session_id: uuid.UUID
    room: SceneNodeRecord


@dataclass(frozen=True)
class WhereInfo:
    """Where an object is now: the object, the room it was last seen in, when that sighting was applied, and
    how many sessions its map has applied (so how many came since)."""

    object: ObjectInfo
    room: SceneNodeRecord | None
    last_seen_sequence: int | None
    last_seen_at: datetime | None
    map_applied_sessions: int


@dataclass(frozen=True)
class HistoryEntry:
    """An object's state and position after one applied session."""

    session_id: uuid.UUID
    sequence: int
    state: ObjectStateDb
    position: Position
    observation_symbol: str | None
    recorded_at: datetime


@dataclass(frozen=True)
class ChangeSetInfo:
    """Summary of an applied change set."""

    id: int
    session_id: uuid.UUID
    map_id: uuid.UUID
    sequence: int
    visual_threshold: float
    visual_scale: float | None
    embedding_model_id: int | None
    matched_count: int
    absent_count: int
    new_count: int
    unobserved_count: int
    total_travel_distance: float
    applied_at: datetime


@dataclass(frozen=True)
class Neighbour:
    """A nearest-neighbour hit: the row's id and its L2 distance to the query vector."""

    id: uuid.UUID | int
    distance: float


@dataclass(frozen=True)
class DecisionInfo:
    """One audited decision of an applied change set."""

    kind: DecisionKindDb
    observation_symbol: str | None
    object_id: uuid.UUID | None
    visual_distance: float | None
    travel_distance: float | None
    cost: float | None
    reason: str
    size_difference: float | None = None
    unmatched_cost: float | None = None
    nearest_travel_distance: float | None = None
    novelty: float | None = None


@dataclass(frozen=True)
class ClusterInfo:
    """A live cluster of a map and its members."""

    id: uuid.UUID
    semantic_label: str
    view_count: int
    member_ids: tuple[uuid.UUID, ...]
    embedding: Vector | None

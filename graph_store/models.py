"""SQLAlchemy 2 models: the persistent scene graph (the README's Storage section lists the tables).

Vectors live in dimensionless ``vector`` columns next to an ``*_dim`` column, because the embedding dimension is
a property of the model a map uses and maps with different dimensions share these tables. View embeddings, a
row per view and most of a map's vectors, are stored at half precision (dimensionless ``halfvec``): half the
bytes, and what a view search ranks by (``graph_store.vectors``). HNSW indexes are
partial expression indexes, one per dimension (``graph_store.vectors`` creates them when a dimension first
appears); their names start with ``ix_hnsw_`` so that migrations leave them alone.
"""

from __future__ import annotations

import enum
import uuid
from datetime import datetime
from typing import Any

from pgvector.sqlalchemy import HALFVEC, Vector
from sqlalchemy import (
    BigInteger,
    Boolean,
    CheckConstraint,
    DateTime,
    Enum,
    Float,
    ForeignKey,
    Index,
    Integer,
    LargeBinary,
    MetaData,
    SmallInteger,
    String,
    Text,
    UniqueConstraint,
    func,
)
from sqlalchemy.dialects.postgresql import ARRAY, JSONB, UUID
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column

# Deterministic constraint names keep Alembic autogenerate and downgrades exact.
NAMING_CONVENTION = {
    "ix": "ix_%(column_0_label)s",
    "uq": "uq_%(table_name)s_%(column_0_N_name)s",
    "ck": "ck_%(table_name)s_%(constraint_name)s",
    "fk": "fk_%(table_name)s_%(column_0_name)s_%(referred_table_name)s",
    "pk": "pk_%(table_name)s",
}

HNSW_INDEX_PREFIX = "ix_hnsw_"


class Base(DeclarativeBase):
    """Declarative base with the naming convention."""

    metadata = MetaData(naming_convention=NAMING_CONVENTION)


class SessionStatus(enum.StrEnum):
    """Life cycle of a mapping session."""

    OPEN = "open"
    APPLIED = "applied"
    FAILED = "failed"


class ObjectStateDb(enum.StrEnum):
    """Stored object state; the same values as ``matcher.ObjectState``."""

    PRESENT = "present"
    ABSENT = "absent"
    UNOBSERVED = "unobserved"


class Provenance(enum.StrEnum):
    """Where an attribute value comes from."""

    MEASURED = "measured"
    TRANSFERRED = "transferred"
    INHERITED = "inherited"


class DecisionKindDb(enum.StrEnum):
    """Stored decision kind; the same values as ``matcher.DecisionKind``."""

    MATCHED = "matched"
    ABSENT = "absent"
    NEW = "new"
    UNOBSERVED = "unobserved"


class Role(enum.StrEnum):
    """API key roles, from least to most privileged."""

    READER = "reader"
    ROBOT = "robot"
    ADMIN = "admin"


def _enum(cls: type[enum.Enum], name: str) -> Enum:
    return Enum(cls, name=name, values_callable=lambda members: [m.value for m in members])


def _now() -> Any:
    return func.now()


class EmbeddingModel(Base):
    """One version of an embedding model; every stored vector names the model that made it."""

    __tablename__ = "embedding_model"
    __table_args__ = (UniqueConstraint("name", "version"),)

    id: Mapped[int] = mapped_column(BigInteger, primary_key=True)
    name: Mapped[str] = mapped_column(String(200))
    version: Mapped[str] = mapped_column(String(200))
    dim: Mapped[int] = mapped_column(Integer, CheckConstraint("dim > 0", name="dim_positive"))
    card: Mapped[dict[str, Any]] = mapped_column(JSONB, default=dict)
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), server_default=_now())


class Map(Base):
    """One place mapped again and again."""

    __tablename__ = "map"

    id: Mapped[uuid.UUID] = mapped_column(UUID(as_uuid=True), primary_key=True, default=uuid.uuid4)
    name: Mapped[str] = mapped_column(String(200), unique=True)
    description: Mapped[str] = mapped_column(Text, default="")
    embedding_model_id: Mapped[int | None] = mapped_column(ForeignKey("embedding_model.id"))
    visual_threshold: Mapped[float] = mapped_column(Float)
    # Default gate of the map's sessions (metres; None: no gate); a session's own value wins.
    max_travel_distance: Mapped[float | None] = mapped_column(Float)
    # Count of applied sessions; the next applied change set gets sequence = this + 1.
    applied_sessions: Mapped[int] = mapped_column(Integer, default=0)
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), server_default=_now())
    # Retention: the last this many applied sessions keep their whole frames (None: every session does).
    retention_sessions: Mapped[int | None] = mapped_column(
        Integer, CheckConstraint("retention_sessions >= 0", name="retention_sessions_non_negative")
    )


class Robot(Base):
    """A robot that maps; sessions belong to one."""

    __tablename__ = "robot"

    id: Mapped[uuid.UUID] = mapped_column(UUID(as_uuid=True), primary_key=True, default=uuid.uuid4)
    name: Mapped[str] = mapped_column(String(200), unique=True)
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), server_default=_now())


class MappingSession(Base):
    """One robot's pass through a map (table ``session``)."""

    __tablename__ = "session"
    __table_args__ = (
        UniqueConstraint("map_id", "robot_id", "external_id"),
        UniqueConstraint("map_id", "sequence"),
    )

    id: Mapped[uuid.UUID] = mapped_column(UUID(as_uuid=True), primary_key=True, default=uuid.uuid4)
    map_id: Mapped[uuid.UUID] = mapped_column(ForeignKey("map.id", ondelete="CASCADE"), index=True)
    robot_id: Mapped[uuid.UUID] = mapped_column(ForeignKey("robot.id"), index=True)
    external_id: Mapped[str] = mapped_column(String(200))
    status: Mapped[SessionStatus] = mapped_column(_enum(SessionStatus, "session_status"), default=SessionStatus.OPEN)
    started_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), server_default=_now())
    ended_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True))
    applied_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True))
    # Position of this session in the map's applied order (1, 2, ...); None until applied.
    sequence: Mapped[int | None] = mapped_column(Integer)
    parameters: Mapped[dict[str, Any]] = mapped_column(JSONB, default=dict)
    error: Mapped[str | None] = mapped_column(Text)
    # Region the robot covered, as a list of axis-aligned boxes; objects outside are "unobserved".
    covered_region: Mapped[list[Any] | None] = mapped_column(JSONB)
    # Sequence number of the latest object-layer snapshot stored from a zenoh stream (0: none). Kept with the
    # layer so that after a restart an end counts it, and an older snapshot replayed late is still ignored.
    snapshot_sequence: Mapped[int] = mapped_column(Integer, default=0, server_default="0")


class Frame(Base):
    """One RGB image of the scene, as captured (encoded PNG/JPEG bytes)."""

    __tablename__ = "frame"
    __table_args__ = (UniqueConstraint("session_id", "external_id"),)

    id: Mapped[int] = mapped_column(BigInteger, primary_key=True)
    session_id: Mapped[uuid.UUID] = mapped_column(ForeignKey("session.id", ondelete="CASCADE"))
    external_id: Mapped[str] = mapped_column(String(200))
    captured_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True))
    width: Mapped[int] = mapped_column(Integer)
    height: Mapped[int] = mapped_column(Integer)
    media_type: Mapped[str] = mapped_column(String(50))
    image: Mapped[bytes] = mapped_column(LargeBinary)
    # Set when retention reduced ``image`` to the pixels under its views' masks (a PNG, black elsewhere): all
    # that views, galleries, embedding and training read of a frame. The whole frame is gone from then on.
    image_reduced_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True))
    # world_T_camera, row-major 4x4.
    camera_pose: Mapped[list[float] | None] = mapped_column(ARRAY(Float))


class Observation(Base):
    """One object node (Spark-DSG layer 2) of one session."""

    __tablename__ = "observation"
    __table_args__ = (UniqueConstraint("session_id", "symbol"),)

    id: Mapped[int] = mapped_column(BigInteger, primary_key=True)
    session_id: Mapped[uuid.UUID] = mapped_column(ForeignKey("session.id", ondelete="CASCADE"))
    symbol: Mapped[str] = mapped_column(String(100))
    semantic_label: Mapped[str] = mapped_column(String(200))
    x: Mapped[float] = mapped_column(Float)
    y: Mapped[float] = mapped_column(Float)
    z: Mapped[float] = mapped_column(Float)
    bbox_min: Mapped[list[float] | None] = mapped_column(ARRAY(Float))
    bbox_max: Mapped[list[float] | None] = mapped_column(ARRAY(Float))
    # The box's own sides (footprint turned with the object, then height) where the mapper fit an oriented box.
    bbox_oriented_size: Mapped[list[float] | None] = mapped_column(ARRAY(Float))
    view_count: Mapped[int] = mapped_column(Integer, default=0)
    embedding: Mapped[Any | None] = mapped_column(Vector())
    embedding_dim: Mapped[int | None] = mapped_column(Integer)
    attributes: Mapped[dict[str, Any]] = mapped_column(JSONB, default=dict)
    # The object this observation was recognised as; set when the session's change set is applied.
    object_id: Mapped[uuid.UUID | None] = mapped_column(ForeignKey("object.id"), index=True)


class View(Base):
    """One mask of one observation on one frame: the crop that gets embedded."""

    __tablename__ = "view"
    __table_args__ = (UniqueConstraint("observation_id", "frame_id"),)

    id: Mapped[int] = mapped_column(BigInteger, primary_key=True)
    observation_id: Mapped[int] = mapped_column(ForeignKey("observation.id", ondelete="CASCADE"))
    frame_id: Mapped[int] = mapped_column(ForeignKey("frame.id", ondelete="CASCADE"), index=True)
    # The map of the observation's session, kept on the row so that each map's views can have an index of their
    # own (a partial index can only name the row's columns: graph_store.vectors.ensure_view_index).
    map_id: Mapped[uuid.UUID] = mapped_column(ForeignKey("map.id", ondelete="CASCADE"), index=True)
    # Mask cropped to its box (x0, y0, x1, y1 in frame pixels, exclusive end), bit-packed row-major.
    mask_box: Mapped[list[int]] = mapped_column(ARRAY(Integer))
    mask: Mapped[bytes] = mapped_column(LargeBinary)
    # Half precision (values within ±65,504, refused beyond by graph_store.sessions): node medians are taken of
    # these rounded values, the same in every path that writes them (graph_store.vectors.as_stored_view).
    embedding: Mapped[Any | None] = mapped_column(HALFVEC())
    embedding_dim: Mapped[int | None] = mapped_column(Integer)
    embedding_model_id: Mapped[int | None] = mapped_column(ForeignKey("embedding_model.id"))


class SceneNode(Base):
    """A non-object node of a session's graph: places (3), rooms (4), buildings (5) or other layers."""

    __tablename__ = "scene_node"
    __table_args__ = (UniqueConstraint("session_id", "symbol"),)

    id: Mapped[int] = mapped_column(BigInteger, primary_key=True)
    session_id: Mapped[uuid.UUID] = mapped_column(ForeignKey("session.id", ondelete="CASCADE"))
    layer: Mapped[int] = mapped_column(SmallInteger)
    symbol: Mapped[str] = mapped_column(String(100))
    semantic_label: Mapped[str | None] = mapped_column(String(200))
    x: Mapped[float] = mapped_column(Float)
    y: Mapped[float] = mapped_column(Float)
    z: Mapped[float] = mapped_column(Float)
    attributes: Mapped[dict[str, Any]] = mapped_column(JSONB, default=dict)


class SceneEdge(Base):
    """An edge of a session's graph between two node symbols (objects included)."""

    __tablename__ = "scene_edge"
    __table_args__ = (UniqueConstraint("session_id", "source", "target"),)

    id: Mapped[int] = mapped_column(BigInteger, primary_key=True)
    session_id: Mapped[uuid.UUID] = mapped_column(ForeignKey("session.id", ondelete="CASCADE"))
    source: Mapped[str] = mapped_column(String(100))
    target: Mapped[str] = mapped_column(String(100))
    weight: Mapped[float | None] = mapped_column(Float)
    attributes: Mapped[dict[str, Any]] = mapped_column(JSONB, default=dict)


class Cluster(Base):
    """Identical-looking objects of one map that share attributes and a mean embedding."""

    __tablename__ = "cluster"

    id: Mapped[uuid.UUID] = mapped_column(UUID(as_uuid=True), primary_key=True, default=uuid.uuid4)
    map_id: Mapped[uuid.UUID] = mapped_column(ForeignKey("map.id", ondelete="CASCADE"), index=True)
    semantic_label: Mapped[str] = mapped_column(String(200))
    embedding: Mapped[Any | None] = mapped_column(Vector())
    embedding_dim: Mapped[int | None] = mapped_column(Integer)
    view_count: Mapped[int] = mapped_column(Integer, default=0)
    # Set when a later session showed this cluster to be the same kind as another one.
    merged_into_id: Mapped[uuid.UUID | None] = mapped_column(ForeignKey("cluster.id"))
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), server_default=_now())
    updated_session_id: Mapped[uuid.UUID | None] = mapped_column(ForeignKey("session.id"))


class MapObjectRow(Base):
    """One physical object with a stable identity across sessions (table ``object``)."""

    __tablename__ = "object"
    __table_args__ = (Index("ix_object_map_id_semantic_label", "map_id", "semantic_label"),)

    id: Mapped[uuid.UUID] = mapped_column(UUID(as_uuid=True), primary_key=True, default=uuid.uuid4)
    map_id: Mapped[uuid.UUID] = mapped_column(ForeignKey("map.id", ondelete="CASCADE"), index=True)
    cluster_id: Mapped[uuid.UUID] = mapped_column(ForeignKey("cluster.id"), index=True)
    semantic_label: Mapped[str] = mapped_column(String(200))
    state: Mapped[ObjectStateDb] = mapped_column(_enum(ObjectStateDb, "object_state"))
    x: Mapped[float] = mapped_column(Float)
    y: Mapped[float] = mapped_column(Float)
    z: Mapped[float] = mapped_column(Float)
    embedding: Mapped[Any | None] = mapped_column(Vector())
    embedding_dim: Mapped[int | None] = mapped_column(Integer)
    view_count: Mapped[int] = mapped_column(Integer, default=0)
    # Side lengths (x, y, z) of the bounding box it was last seen with: react-sg's size cue compares them.
    extent: Mapped[list[float] | None] = mapped_column(ARRAY(Float))
    # That box's own sides when the mapper fit an oriented box (observation.bbox_oriented_size).
    oriented_size: Mapped[list[float] | None] = mapped_column(ARRAY(Float))
    first_session_id: Mapped[uuid.UUID] = mapped_column(ForeignKey("session.id"))
    last_seen_session_id: Mapped[uuid.UUID] = mapped_column(ForeignKey("session.id"))
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), server_default=_now())
    updated_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), server_default=_now())


class PositionHistory(Base):
    """Where an object stood (and in which state) after each applied session of its map."""

    __tablename__ = "position_history"
    # An object's entries in session order, covering what "as of" and the history read: the latest entry up to a
    # session is one index-only probe, and an object's whole history one index-only range scan, however many
    # sessions the map has seen.
    __table_args__ = (
        Index(
            "ix_position_history_object_id_sequence",
            "object_id",
            "sequence",
            postgresql_include=["state", "x", "y", "z", "session_id", "observation_symbol", "recorded_at"],
        ),
    )

    object_id: Mapped[uuid.UUID] = mapped_column(ForeignKey("object.id", ondelete="CASCADE"), primary_key=True)
    session_id: Mapped[uuid.UUID] = mapped_column(
        ForeignKey("session.id", ondelete="CASCADE"), primary_key=True, index=True
    )
    sequence: Mapped[int] = mapped_column(Integer)
    state: Mapped[ObjectStateDb] = mapped_column(_enum(ObjectStateDb, "object_state"))
    x: Mapped[float] = mapped_column(Float)
    y: Mapped[float] = mapped_column(Float)
    z: Mapped[float] = mapped_column(Float)
    observation_id: Mapped[int | None] = mapped_column(ForeignKey("observation.id", ondelete="SET NULL"))
    # The observation's symbol, kept on the entry so that reading a history needs no probe per entry into the
    # observation table (an observation of an applied session never changes its symbol).
    observation_symbol: Mapped[str | None] = mapped_column(String(100))
    recorded_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), server_default=_now())


class Attribute(Base):
    """A named attribute of an object or of a cluster: a JSON value and/or a vector, with provenance."""

    __tablename__ = "attribute"
    __table_args__ = (
        CheckConstraint("(object_id IS NULL) <> (cluster_id IS NULL)", name="one_owner"),
        CheckConstraint("value IS NOT NULL OR vector IS NOT NULL", name="has_value"),
        Index("ix_attribute_object_id_key", "object_id", "key"),
        Index("ix_attribute_cluster_id_key", "cluster_id", "key"),
    )

    id: Mapped[int] = mapped_column(BigInteger, primary_key=True)
    map_id: Mapped[uuid.UUID] = mapped_column(ForeignKey("map.id", ondelete="CASCADE"), index=True)
    object_id: Mapped[uuid.UUID | None] = mapped_column(ForeignKey("object.id", ondelete="CASCADE"))
    cluster_id: Mapped[uuid.UUID | None] = mapped_column(ForeignKey("cluster.id", ondelete="CASCADE"))
    key: Mapped[str] = mapped_column(String(200))
    value: Mapped[Any | None] = mapped_column(JSONB)
    vector: Mapped[Any | None] = mapped_column(Vector())
    vector_dim: Mapped[int | None] = mapped_column(Integer)
    provenance: Mapped[Provenance] = mapped_column(_enum(Provenance, "provenance"))
    source_session_id: Mapped[uuid.UUID | None] = mapped_column(ForeignKey("session.id", ondelete="SET NULL"))
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), server_default=_now())


class ChangeSetRow(Base):
    """The applied result of matching one session against its map (table ``change_set``)."""

    __tablename__ = "change_set"

    id: Mapped[int] = mapped_column(BigInteger, primary_key=True)
    session_id: Mapped[uuid.UUID] = mapped_column(ForeignKey("session.id", ondelete="CASCADE"), unique=True)
    map_id: Mapped[uuid.UUID] = mapped_column(ForeignKey("map.id", ondelete="CASCADE"), index=True)
    sequence: Mapped[int] = mapped_column(Integer)
    visual_threshold: Mapped[float] = mapped_column(Float)
    # σ of viewpoint whitening when it ran (then γ and every V are in units of σ); None: raw distances.
    visual_scale: Mapped[float | None] = mapped_column(Float)
    embedding_model_id: Mapped[int | None] = mapped_column(ForeignKey("embedding_model.id"))
    matched_count: Mapped[int] = mapped_column(Integer)
    absent_count: Mapped[int] = mapped_column(Integer)
    new_count: Mapped[int] = mapped_column(Integer)
    unobserved_count: Mapped[int] = mapped_column(Integer)
    total_travel_distance: Mapped[float] = mapped_column(Float)
    parameters: Mapped[dict[str, Any]] = mapped_column(JSONB, default=dict)
    applied_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), server_default=_now())


class Decision(Base):
    """One audited decision of a change set: what was matched to what, and the numbers behind it."""

    __tablename__ = "decision"

    id: Mapped[int] = mapped_column(BigInteger, primary_key=True)
    change_set_id: Mapped[int] = mapped_column(ForeignKey("change_set.id", ondelete="CASCADE"), index=True)
    kind: Mapped[DecisionKindDb] = mapped_column(_enum(DecisionKindDb, "decision_kind"))
    observation_id: Mapped[int | None] = mapped_column(ForeignKey("observation.id", ondelete="SET NULL"))
    object_id: Mapped[uuid.UUID | None] = mapped_column(ForeignKey("object.id", ondelete="CASCADE"), index=True)
    visual_distance: Mapped[float | None] = mapped_column(Float)
    travel_distance: Mapped[float | None] = mapped_column(Float)
    cost: Mapped[float | None] = mapped_column(Float)
    reason: Mapped[str] = mapped_column(Text, default="")
    # react-sg's cues (NULL in paper mode or where nothing was compared): see matcher.Decision.
    size_difference: Mapped[float | None] = mapped_column(Float)
    unmatched_cost: Mapped[float | None] = mapped_column(Float)
    nearest_travel_distance: Mapped[float | None] = mapped_column(Float)
    novelty: Mapped[float | None] = mapped_column(Float)


class ApiKey(Base):
    """An API key, stored only as a hash; scoped to a map (or all maps) and a role."""

    __tablename__ = "api_key"

    id: Mapped[uuid.UUID] = mapped_column(UUID(as_uuid=True), primary_key=True, default=uuid.uuid4)
    name: Mapped[str] = mapped_column(String(200))
    # The first characters of the token, kept in clear so a key can be found and shown without its secret.
    prefix: Mapped[str] = mapped_column(String(32), unique=True)
    secret_hash: Mapped[str] = mapped_column(String(200))
    role: Mapped[Role] = mapped_column(_enum(Role, "api_role"))
    map_id: Mapped[uuid.UUID | None] = mapped_column(ForeignKey("map.id", ondelete="CASCADE"))
    robot_id: Mapped[uuid.UUID | None] = mapped_column(ForeignKey("robot.id", ondelete="CASCADE"))
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), server_default=_now())
    expires_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True))
    revoked_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True))


class IdentityLabel(Base):
    """A person's answer to "are these two objects the same kind?": the ground truth the map's model trains on.

    One row per unordered pair (stored with ``object_a_id < object_b_id``); answering again replaces the answer.
    """

    __tablename__ = "identity_label"
    __table_args__ = (
        UniqueConstraint("object_a_id", "object_b_id"),
        CheckConstraint("object_a_id < object_b_id", name="ordered_pair"),
    )

    id: Mapped[int] = mapped_column(BigInteger, primary_key=True)
    map_id: Mapped[uuid.UUID] = mapped_column(ForeignKey("map.id", ondelete="CASCADE"), index=True)
    object_a_id: Mapped[uuid.UUID] = mapped_column(ForeignKey("object.id", ondelete="CASCADE"))
    object_b_id: Mapped[uuid.UUID] = mapped_column(ForeignKey("object.id", ondelete="CASCADE"), index=True)
    same: Mapped[bool] = mapped_column(Boolean)
    # V between the two objects when the question was asked: audits how loose the proposal γ was.
    visual_distance: Mapped[float | None] = mapped_column(Float)
    # Name of the API key that answered (None with auth off).
    labelled_by: Mapped[str | None] = mapped_column(String(200))
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), server_default=_now())
    updated_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), server_default=_now())

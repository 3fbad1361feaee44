"""HTTP API schemas, shared by the service (which answers with them) and the planner client (which reads them).

Families follow ``XCreate`` (what a client sends) and ``XRead`` (what the API returns); lists come wrapped as
``{"data": [...], "count": n}``.
"""

from __future__ import annotations

import math
import uuid
from collections.abc import Sequence
from datetime import datetime
from typing import Annotated, Any, Generic, Literal, TypeVar

from pydantic import AfterValidator, BaseModel, ConfigDict, Field, model_validator

from react_sg_client.storable import map_name, storable_json

T = TypeVar("T")

#: A vector component as pgvector stores it (float32): larger magnitudes would become infinities.
Float32 = Annotated[float, Field(ge=-3.4e38, le=3.4e38)]

ObjectStateName = Literal["present", "absent", "unobserved"]
ProvenanceName = Literal["measured", "transferred", "inherited"]
#: The frame every stored position is in: the map's, the frame its sessions' scene graphs share (robots that map
#: one place register their sessions to it before sending them).
MAP_FRAME = "map"
#: An axis-aligned box ``((x0, y0, z0), (x1, y1, z1))`` in metres, as the objects' ``region`` filter takes it.
Region = tuple[tuple[float, float, float], tuple[float, float, float]]


def parse_region(text: str) -> Region:
    """The box of a ``region=x0,y0,z0,x1,y1,z1`` filter (metres); raises ValueError naming the value."""
    try:
        numbers = [float(v) for v in text.split(",")]
    except ValueError:
        numbers = []
    if len(numbers) != 6 or not all(math.isfinite(n) for n in numbers):
        raise ValueError(f"region must be 6 finite numbers 'x0,y0,z0,x1,y1,z1', got {text!r}")
    return (numbers[0], numbers[1], numbers[2]), (numbers[3], numbers[4], numbers[5])


def region_text(region: Region | Sequence[float]) -> str:
    """The ``region`` filter's text of a box given as two corners or six numbers (inverse of parse_region)."""
    flat: list[float] = []
    for item in region:
        if isinstance(item, Sequence):
            flat.extend(float(v) for v in item)
        else:
            flat.append(float(item))
    if len(flat) != 6:
        raise ValueError(f"region must be x0,y0,z0,x1,y1,z1, got {len(flat)} numbers")
    return ",".join(repr(v) for v in flat)


class Strict(BaseModel):
    """Inputs refuse unknown fields (a typo is an error rather than silently ignored), NaN, infinities and NUL text.

    The last two reach PostgreSQL otherwise, which refuses them in ``jsonb``, ``vector`` and ``text`` columns.
    """

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)

    @model_validator(mode="before")
    @classmethod
    def _storable(cls, data: Any) -> Any:
        # Covers the free-form fields too (an attribute's JSON value), which no field constraint reaches.
        return storable_json(data, "", others=True)


class ListRead(BaseModel, Generic[T]):
    """A list envelope."""

    data: list[T]
    count: int


class MapCreate(Strict):
    """A new map."""

    name: Annotated[str, AfterValidator(map_name)] = Field(
        description="1 to 200 of A-Z, a-z, 0-9, '_', '.', '-'; not '.' or '..'"
    )
    description: str = Field(default="", max_length=2000)
    visual_threshold: float | None = Field(default=None, gt=0, le=100, description="γ; default: the service's")
    max_travel_distance: float | None = Field(
        default=None, gt=0, description="metres; the default gate of its sessions; None: no gate"
    )


class ModelRead(BaseModel):
    """An embedding model version."""

    name: str
    version: str
    dim: int


class MapRead(BaseModel):
    """A map."""

    id: uuid.UUID
    name: str
    description: str
    visual_threshold: float
    max_travel_distance: float | None
    embedding_model: ModelRead | None
    applied_sessions: int
    created_at: datetime


class RetentionUpdate(Strict):
    """A map's retention policy: how many of its latest applied sessions keep their whole frames."""

    keep_sessions: int | None = Field(
        ge=0,
        le=2**31 - 1,
        description="the last this many applied sessions keep their whole frames; older ones keep only the pixels "
        "under their views' masks; null: keep every frame whole",
    )


class RetentionRead(BaseModel):
    """A map's retention policy and what its frames hold now."""

    keep_sessions: int | None
    applied_sessions: int
    frames_kept: int = Field(description="frames kept whole")
    frames_dropped: int = Field(description="frames reduced to the pixels under their views' masks")
    frame_bytes: int = Field(description="bytes of the whole frames")
    kept_bytes: int = Field(description="bytes of the reduced frames")
    frames_due: int = Field(description="whole frames the policy reduces on its next application")


class RetentionRunRead(BaseModel):
    """What one application of a map's retention policy dropped."""

    keep_sessions: int | None
    frames_dropped: int = Field(description="frames reduced to the pixels under their views' masks")
    bytes_dropped: int = Field(description="bytes freed: the whole frames less the reduced ones")
    kept_bytes: int = Field(description="bytes of the reduced frames that replaced them")


class SessionRead(BaseModel):
    """A mapping session."""

    id: uuid.UUID
    map_id: uuid.UUID
    robot: str
    external_id: str
    status: Literal["open", "applied", "failed"]
    started_at: datetime
    applied_at: datetime | None
    sequence: int | None
    error: str | None


class MatchedRead(BaseModel):
    """An object recognised again, maybe moved; the audit fields say why (None where a cue was not used).

    ``size_difference`` is the relative size mismatch of the pair, ``unmatched_cost`` what an Absent (or a
    New) would have cost in metres, ``reason`` the matcher's sentence.
    """

    object_id: uuid.UUID
    observation: str
    travel_distance: float
    visual_distance: float | None
    size_difference: float | None = None
    unmatched_cost: float | None = None
    novelty: float | None = None
    reason: str | None = None


class NewRead(BaseModel):
    """An object seen for the first time, and why it was not matched (audit fields None where unused).

    ``nearest_travel_distance`` is how far the nearest candidate object was, ``size_difference`` how much it
    differed in size, ``unmatched_cost`` what a New cost in the assignment (metres), ``novelty`` how far its
    views stood out from its session cluster's (over the cluster's median; above the ratio: a variant).
    """

    object_id: uuid.UUID | None
    observation: str
    visual_distance: float | None = None
    size_difference: float | None = None
    unmatched_cost: float | None = None
    nearest_travel_distance: float | None = None
    novelty: float | None = None
    reason: str | None = None


class ChangeSetRead(BaseModel):
    """The change set of a session: Matched, Absent, New (and Unobserved), with the numbers behind them."""

    session_id: uuid.UUID
    provisional: bool
    sequence: int | None
    visual_threshold: float
    visual_scale: float | None = Field(
        default=None,
        description="σ when viewpoint whitening ran: then visual_threshold and every visual_distance are in units of σ",
    )
    matched: list[MatchedRead]
    absent: list[uuid.UUID]
    new: list[NewRead]
    unobserved: list[uuid.UUID]
    total_travel_distance: float


class RoomRead(BaseModel):
    """A room of the scene graph."""

    symbol: str
    semantic_label: str | None


class ObjectRead(BaseModel):
    """One object of a map, now or as of a past moment."""

    id: uuid.UUID
    cluster_id: uuid.UUID
    semantic_label: str
    state: ObjectStateName
    position: tuple[float, float, float]
    frame: str = Field(default=MAP_FRAME, description="the coordinate frame of position (metres)")
    last_seen_session_id: uuid.UUID


class WhereRead(BaseModel):
    """Where an object is now (or was, as of a past moment): position, room, when it was last seen and how many
    of the map's sessions came after that sighting. HTTP's where-is and zenoh's where and find answer it."""

    object: ObjectRead
    room: RoomRead | None
    last_seen_at: datetime | None
    sessions_since_seen: int


class HistoryEntryRead(BaseModel):
    """The verdict of one applied session on one object."""

    session_id: uuid.UUID
    sequence: int
    state: ObjectStateName
    position: tuple[float, float, float]
    frame: str = Field(default=MAP_FRAME, description="the coordinate frame of position (metres)")
    observation: str | None
    recorded_at: datetime


class AttributeCreate(Strict):
    """An attribute to attach to an object (or, with ``shared``, to its whole cluster)."""

    key: str = Field(min_length=1, max_length=200)
    value: Any = None
    vector: list[Float32] | None = Field(default=None, min_length=1, max_length=4096)
    shared: bool = Field(default=False, description="attach to the object's cluster: members inherit it")


class AttributeRead(BaseModel):
    """An attribute with where it came from."""

    key: str
    value: Any
    vector: list[float] | None
    provenance: ProvenanceName
    source_session_id: uuid.UUID | None
    created_at: datetime


class ClusterRead(BaseModel):
    """A cluster of identical-looking objects and its image library."""

    id: uuid.UUID
    semantic_label: str
    view_count: int
    members: list[uuid.UUID]
    views: list[int]


class SearchCreate(Strict):
    """A nearest-neighbour query: a visual embedding, or a named attribute vector."""

    vector: list[Float32] = Field(min_length=1, max_length=4096)
    k: int = Field(default=10, ge=1, le=1000)
    attribute: str | None = Field(default=None, description="attribute key; None searches visual embeddings")


class NeighbourRead(BaseModel):
    """A search hit."""

    object_id: uuid.UUID
    distance: float


class TrainingCreate(Strict):
    """Train the map its own embedding model on identity groups, then switch the map to it."""

    groups: list[list[uuid.UUID]] | None = Field(
        default=None, description="object ids per identity; default: confirmed label groups, else the map's clusters"
    )
    epochs: int = Field(default=5, ge=1, le=200)
    input_size: int = Field(default=160, ge=32, le=512)
    embedding_dim: int = Field(default=128, ge=8, le=2000)
    seed: int = 0
    val_fraction: float = Field(default=0.2, ge=0, lt=1, description="share of each identity's views held out")
    objective: Literal["view", "node"] = Field(
        default="view",
        description="view: triplets of single views (the paper's); node: only a head, on the frozen backbone, "
        "taught on node embeddings (medians of each object's views), which separates look-alike kinds better",
    )
    visual_threshold: float | None = Field(
        default=None,
        gt=0,
        le=2,
        description="γ the map switches to; default: the trained model's suggestion, else the map's current γ",
    )


class TrainingRead(BaseModel):
    """A map's training job."""

    state: Literal["training", "embedding", "switching", "done", "failed"]
    progress: float
    groups: int
    started_at: datetime
    finished_at: datetime | None
    model_version: str | None
    visual_threshold: float | None
    error: str | None


# Identity labelling: people confirm which objects are the same kind; the map's model trains on the groups.


class LabelCreate(Strict):
    """A person's answer on a pair of objects of one class: the same kind (identical-looking), or not."""

    object_a_id: uuid.UUID
    object_b_id: uuid.UUID
    same: bool


class LabelRead(BaseModel):
    """A stored answer (``object_a_id < object_b_id``; answering a pair again replaces its answer)."""

    id: int
    object_a_id: uuid.UUID
    object_b_id: uuid.UUID
    same: bool
    visual_distance: float | None = Field(description="V between the two objects' embeddings when answered")
    labelled_by: str | None = Field(description="name of the API key that answered; None with auth off")
    created_at: datetime
    updated_at: datetime


class LabelProposalRead(BaseModel):
    """A pair worth asking about, with a few of each object's masked views (ids for ``/views/{id}.png``)."""

    object_a: ObjectRead
    object_b: ObjectRead
    visual_distance: float
    views_a: list[int]
    views_b: list[int]


class LabelProposalsRead(BaseModel):
    """Proposed pairs, closest first, and the loose γ they were picked with."""

    data: list[LabelProposalRead]
    count: int
    max_distance: float = Field(description="pairs have V <= this: the map's γ times the requested factor")


class LabelGroupRead(BaseModel):
    """Objects confirmed to be the same kind: one identity for training (a single object stands alone)."""

    semantic_label: str
    object_ids: list[uuid.UUID]


class LabelGroupsRead(BaseModel):
    """The confirmed groups of a map (components of "same" answers, plus singletons), and contradictions."""

    data: list[LabelGroupRead]
    count: int
    labels: int = Field(description="answers the groups are built from")
    conflicts: list[tuple[uuid.UUID, uuid.UUID]] = Field(
        description='pairs answered "different" that "same" answers put in one group; look at them again'
    )

"""The zenoh wire: versioned, validated messages, the key layout, and the one zenoh config builder.

Every message is a pydantic model with ``extra="forbid"`` and a ``schema_version`` (this module speaks
:data:`SCHEMA_VERSION`); decoding raises :class:`WireError`, whose message names the offending field and
value and whose ``code`` is the :class:`ErrorCode` a service answers with.

Encoding. A message travels as UTF-8 JSON in the sample payload, with one exception: a frame's image is
large and already compressed, so a :class:`FrameMessage` travels as the raw PNG/JPEG bytes in the payload
and its JSON header (everything but the image) in the sample's *attachment* — no base64 inflation of
the bulk of the traffic. Small binary fields (bit-packed masks) are base64 strings inside the JSON. Masks
use exactly the encoding of :mod:`react_sg_client.masks` (box + packed bits), so nothing re-encodes them between the
robot, the store and the viewer. Images are capped at :data:`MAX_IMAGE_BYTES`, snapshots at
:data:`MAX_SNAPSHOT_BYTES`.

Key layout under a configurable prefix (default ``react``), see :class:`Keys`::

    {prefix}/{map}/sessions/{robot}/{session}/open      put   SessionOpen
    {prefix}/{map}/sessions/{robot}/{session}/frames    put   FrameMessage (payload image, attachment header)
    {prefix}/{map}/sessions/{robot}/{session}/objects   put   ObjectLayerSnapshot
    {prefix}/{map}/sessions/{robot}/{session}/end       get   SessionEnd → ChangeSetReply (final) | ErrorReply
    {prefix}/{map}/changes/{robot}/{session}            sub   ChangeSetReply (provisional, then final) | ErrorReply
    {prefix}/{map}/events                               sub   MapEvents (moved / returned / absent / new)
    {prefix}/{map}/sessions/{session_id}/changes        get   ChangeSetReply | ErrorReply (by the session's UUID)
    {prefix}/{map}/where/{object_id}                    get   WhereReply | ErrorReply
    {prefix}/{map}/where?label=chair[;state=present]    get   WhereReply | ErrorReply (HTTP's object filters)

The change-set key carries the robot as well as the session because a session id is the robot's own name
for its pass: only map × robot × session is unique. Inbound puts must be sent with
``CongestionControl.BLOCK``: the default drops samples under load.

Auth. Every inbound message carries the sender's API key: in the ``token`` field of :class:`SessionOpen`,
:class:`FrameHeader` (so a frame's token travels in its attachment and is checked before the image is
decoded) and :class:`SessionEnd`; as the :class:`Credentials` attachment of an :class:`ObjectLayerSnapshot`
(:func:`encode_snapshot`), so a service checks it before reading a body of up to 128 MiB; a where or change-set
query sends :class:`Credentials` as its payload (never in the selector, which routers may log). No message relies on an
earlier one's token, so a revoked key stops working in the middle of a session. Refusals use codes
``unauthorized`` (no usable key) and ``forbidden`` (a key without the right). See docs/wire.md.
"""

from __future__ import annotations

import base64
import binascii
import io
import json
import re
import uuid
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from datetime import datetime
from enum import StrEnum
from typing import TYPE_CHECKING, Annotated, Any, Literal, TypeVar
from urllib.parse import quote, unquote

import numpy as np
from PIL import Image
from pydantic import (
    AfterValidator,
    AwareDatetime,
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    JsonValue,
    PlainSerializer,
    TypeAdapter,
    ValidationError,
    field_validator,
    model_validator,
)

from react_sg_client.errors import ClientError
from react_sg_client.extras import require_zenoh
from react_sg_client.masks import encode_mask
from react_sg_client.schemas import ChangeSetRead, Region, WhereRead, parse_region, region_text
from react_sg_client.session import Frame, SessionData
from react_sg_client.storable import storable_json, storable_text

if TYPE_CHECKING:
    import zenoh

SCHEMA_VERSION = 1
#: Largest encoded frame image (a 4K PNG fits; a robot should send 320×240–1280×720 JPEG/PNG).
MAX_IMAGE_BYTES = 16 * 1024 * 1024
#: Largest object-layer snapshot payload (JSON): ~20,000 objects with a few views each.
MAX_SNAPSHOT_BYTES = 128 * 1024 * 1024
#: Largest payload of any other message.
MAX_MESSAGE_BYTES = 1024 * 1024
MAX_OBJECTS = 20_000
MAX_VIEWS_PER_OBJECT = 1_000
MAX_NODES = 100_000
MAX_EDGES = 500_000
MAX_DIMENSION = 16_384

#: A map, robot or session name: one zenoh key chunk (no ``/ * $ ? #``, no leading ``@``, no spaces).
NAME_PATTERN = r"^[A-Za-z0-9_.\-+=:,][A-Za-z0-9_.\-+=:,@]{0,127}$"
FRAME_PATTERN = r"^[A-Za-z0-9_.\-:]{1,128}$"
SYMBOL_PATTERN = r"^[!-~]\(\d{1,17}\)$"

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
JPEG_MAGIC = b"\xff\xd8\xff"

SessionPart = Literal["open", "frames", "objects", "end"]
SESSION_PARTS: tuple[SessionPart, ...] = ("open", "frames", "objects", "end")


class ErrorCode(StrEnum):
    """Why a message was refused; the ``code`` of an :class:`ErrorReply`."""

    INVALID_MESSAGE = "invalid_message"
    UNSUPPORTED_VERSION = "unsupported_version"
    INVALID_KEY = "invalid_key"
    UNKNOWN_SESSION = "unknown_session"
    SESSION_CLOSED = "session_closed"
    INCOMPLETE = "incomplete"
    NOT_FOUND = "not_found"
    UNAUTHORIZED = "unauthorized"
    FORBIDDEN = "forbidden"
    OVERLOADED = "overloaded"
    INTERNAL = "internal"


class WireError(ClientError, ValueError):
    """A message or key that does not follow this schema; ``code`` says which kind of refusal it is."""

    def __init__(self, message: str, code: ErrorCode = ErrorCode.INVALID_MESSAGE) -> None:
        super().__init__(message)
        self.code = code


# --------------------------------------------------------------------------------------------- bytes


def encode_base64(data: bytes) -> str:
    """Standard base64 (RFC 4648, padded, no line breaks) of ``data``."""
    return base64.b64encode(data).decode("ascii")


def decode_base64(text: str) -> bytes:
    """Inverse of :func:`encode_base64`; raises ``ValueError`` on anything that is not strict base64."""
    try:
        return base64.b64decode(text, validate=True)
    except (binascii.Error, ValueError) as exc:
        raise ValueError(f"not valid base64 ({exc})") from None


def _base64_input(value: object) -> object:
    return decode_base64(value) if isinstance(value, str) else value


#: Bytes that are base64 text in JSON and ``bytes`` in Python.
Base64Bytes = Annotated[
    bytes, BeforeValidator(_base64_input), PlainSerializer(encode_base64, return_type=str, when_used="json")
]
Name = Annotated[str, Field(pattern=NAME_PATTERN)]
FrameId = Annotated[str, Field(pattern=FRAME_PATTERN)]
Symbol = Annotated[str, Field(pattern=SYMBOL_PATTERN)]


def _storable_text(value: str) -> str:
    return storable_text(value, "", max_length=None)


def _storable_attributes(value: dict[str, Any]) -> dict[str, Any]:
    # NaN, infinities and NUL text parse as JsonValue but no store holds them.
    storable_json(value, "")
    return value


Label = Annotated[str, Field(min_length=1, max_length=128), AfterValidator(_storable_text)]
#: JSON attributes of a node, as every store holds them: finite numbers, text without NUL.
Attributes = Annotated[dict[str, JsonValue], Field(max_length=256), AfterValidator(_storable_attributes)]
Vec3 = tuple[float, float, float]
Point2 = tuple[float, float]
Polygon = Annotated[list[Point2], Field(min_length=3, max_length=10_000)]
#: The sender's API key (``rsg_<prefix>_<secret>``); None when the service runs without auth.
Token = Annotated[str | None, Field(max_length=512, repr=False, description="the sender's API key")]
ObjectStateName = Literal["present", "absent", "unobserved"]


class _Strict(BaseModel):
    """Unknown fields, NaN and infinities are refused; values are immutable once validated."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False, ser_json_inf_nan="strings")


class WireMessage(_Strict):
    """A top-level message: carries the schema version it was written in."""

    schema_version: int = SCHEMA_VERSION

    @field_validator("schema_version")
    @classmethod
    def _known_version(cls, value: int) -> int:
        if value != SCHEMA_VERSION:
            raise ValueError(f"this peer speaks schema version {SCHEMA_VERSION}, the message has {value}")
        return value


# --------------------------------------------------------------------------------------------- inbound


class SessionParameters(_Strict):
    """Per-session overrides of the map's matching parameters (None: the map's value)."""

    visual_threshold: float | None = Field(default=None, gt=0, description="γ")
    max_travel_distance: float | None = Field(default=None, gt=0, description="metres; None: no gate")
    planar: bool | None = Field(default=None, description="travel distance in the floor plane only")
    method: Literal["paper", "react-sg"] | None = Field(
        default=None, description="'paper': the paper's method exactly; 'react-sg' (default): with the extra cues"
    )
    unmatched_cost: float | None = Field(
        default=None, gt=0, le=1e6, description="metres an Absent (or a New) costs in the travel assignment"
    )
    size_tolerance: float | None = Field(
        default=None, gt=0, le=10, description="relative size difference above which two boxes are not one object"
    )
    novelty_ratio: float | None = Field(
        default=None, gt=1, le=100, description="view novelty over its cluster's median above which it is a variant"
    )


class SessionOpen(WireMessage):
    """A robot starts a session: sent once on ``.../open`` before anything else (resending is harmless)."""

    map: Name
    robot: Name
    session: Name
    started_at: AwareDatetime
    with_images: bool = Field(default=True, description="False: positions and classes only, no frames")
    covered_region: list[Polygon] | None = Field(
        default=None, max_length=100, description="floor polygons (world x, y) the session covers"
    )
    parameters: SessionParameters = SessionParameters()
    token: Token = None


class FrameHeader(WireMessage):
    """Everything about a frame but its pixels: the JSON attachment of a ``.../frames`` sample."""

    frame: FrameId
    media_type: Literal["image/png", "image/jpeg"]
    width: int = Field(ge=1, le=MAX_DIMENSION)
    height: int = Field(ge=1, le=MAX_DIMENSION)
    stamp: float | None = Field(default=None, description="seconds since the session started")
    captured_at: AwareDatetime | None = None
    camera_pose: tuple[float, ...] | None = Field(
        default=None, min_length=16, max_length=16, description="world_T_camera, row-major 4×4, OpenCV axes"
    )
    token: Token = None


class FrameMessage(FrameHeader):
    """One captured frame; ``image`` is the encoded PNG or JPEG (at most :data:`MAX_IMAGE_BYTES`)."""

    image: bytes = Field(min_length=8, max_length=MAX_IMAGE_BYTES)

    @model_validator(mode="after")
    def _image_matches_header(self) -> FrameMessage:
        magic = PNG_MAGIC if self.media_type == "image/png" else JPEG_MAGIC
        if not self.image.startswith(magic):
            raise ValueError(f"image: the bytes do not start like {self.media_type} (got {self.image[:8]!r})")
        try:
            with Image.open(io.BytesIO(self.image)) as image:
                size = image.size
                # Decode now: a truncated image accepted here would only fail later, inside embedding.
                image.load()
        except Exception as exc:  # PIL raises many types on corrupt data
            raise ValueError(f"image: not a readable {self.media_type} ({exc})") from None
        if size != (self.width, self.height):
            raise ValueError(f"image: is {size[0]}×{size[1]}, header says {self.width}×{self.height}")
        return self


class ViewMessage(_Strict):
    """One mask of an object on a frame: box ``(x0, y0, x1, y1)`` (end exclusive) and packed bits inside it."""

    frame: FrameId
    box: tuple[int, int, int, int]
    mask: Base64Bytes = Field(max_length=MAX_DIMENSION * MAX_DIMENSION // 8)

    @model_validator(mode="after")
    def _bits_fill_box(self) -> ViewMessage:
        x0, y0, x1, y1 = self.box
        if not (0 <= x0 < x1 <= MAX_DIMENSION and 0 <= y0 < y1 <= MAX_DIMENSION):
            raise ValueError(f"box: expected 0 <= x0 < x1 and 0 <= y0 < y1, got {list(self.box)}")
        expected = ((x1 - x0) * (y1 - y0) + 7) // 8
        if len(self.mask) != expected:
            raise ValueError(f"mask: box {list(self.box)} needs {expected} bytes of packed bits, got {len(self.mask)}")
        return self


class BoxMessage(_Strict):
    """Axis-aligned world box, ``min <= max``; ``oriented_size``: the object's own box sides, when measured."""

    min: Vec3
    max: Vec3
    oriented_size: Vec3 | None = None

    @model_validator(mode="after")
    def _ordered(self) -> BoxMessage:
        if any(lo > hi for lo, hi in zip(self.min, self.max, strict=True)):
            raise ValueError(f"min {list(self.min)} exceeds max {list(self.max)}")
        if self.oriented_size is not None and any(side <= 0 for side in self.oriented_size):
            raise ValueError(f"oriented_size {list(self.oriented_size)} must be > 0")
        return self


class ObjectMessage(_Strict):
    """One object node (layer 2) with the views seen so far."""

    symbol: Symbol
    semantic_label: Label
    position: Vec3
    bbox: BoxMessage | None = None
    views: list[ViewMessage] = Field(default_factory=list, max_length=MAX_VIEWS_PER_OBJECT)
    attributes: Attributes = Field(default_factory=dict)

    @model_validator(mode="after")
    def _one_view_per_frame(self) -> ObjectMessage:
        frames = [v.frame for v in self.views]
        if len(set(frames)) != len(frames):
            raise ValueError(f"views: more than one view of {self.symbol} on the same frame")
        return self


class NodeMessage(_Strict):
    """A place (3), room (4) or building (5) node."""

    layer: Literal[3, 4, 5]
    symbol: Symbol
    semantic_label: Annotated[str, Field(max_length=128), AfterValidator(_storable_text)] = ""
    position: Vec3
    attributes: Attributes = Field(default_factory=dict)


class EdgeMessage(_Strict):
    """An undirected edge between two node symbols of the session."""

    source: Symbol
    target: Symbol
    weight: float = Field(default=1.0, ge=0)


class ObjectLayerSnapshot(WireMessage):
    """The session's whole object layer as it stands now, plus the upper layers and edges.

    ``sequence`` counts the robot's snapshots from 1; a snapshot replaces every earlier one, and one whose
    sequence is not above the latest received is a duplicate.
    """

    sequence: int = Field(ge=1)
    objects: list[ObjectMessage] = Field(default_factory=list, max_length=MAX_OBJECTS)
    places: list[NodeMessage] = Field(default_factory=list, max_length=MAX_NODES)
    rooms: list[NodeMessage] = Field(default_factory=list, max_length=MAX_NODES)
    buildings: list[NodeMessage] = Field(default_factory=list, max_length=MAX_NODES)
    edges: list[EdgeMessage] = Field(default_factory=list, max_length=MAX_EDGES)
    token: Token = None

    @model_validator(mode="after")
    def _consistent(self) -> ObjectLayerSnapshot:
        for name, layer in (("places", 3), ("rooms", 4), ("buildings", 5)):
            for index, node in enumerate(getattr(self, name)):
                if node.layer != layer:
                    raise ValueError(f"{name}.{index}.layer: expected {layer}, got {node.layer}")
        symbols: set[str] = set()
        every = [o.symbol for o in self.objects] + [n.symbol for n in (*self.places, *self.rooms, *self.buildings)]
        for symbol in every:
            if symbol in symbols:
                raise ValueError(f"duplicate node symbol {symbol}")
            symbols.add(symbol)
        for index, edge in enumerate(self.edges):
            for end in (edge.source, edge.target):
                if end not in symbols:
                    raise ValueError(f"edges.{index}: unknown node {end}")
        return self


class SessionEnd(WireMessage):
    """The robot is done: the payload of the ``.../end`` query.

    ``frame_count`` and ``snapshot_sequence`` say what the robot sent, so the service applies the session only
    once it has stored all of it (and answers ``incomplete`` when something never arrived).
    """

    ended_at: AwareDatetime | None = None
    frame_count: int = Field(default=0, ge=0)
    snapshot_sequence: int = Field(default=0, ge=0)
    token: Token = None


class Credentials(WireMessage):
    """The payload of a where query: who asks (a reader key of the map at least, when auth is on)."""

    token: Token = None


# --------------------------------------------------------------------------------------------- outbound


class ChangeSetReply(WireMessage):
    """A session's change set in its zenoh envelope: provisional while the session is open, final once applied.

    ``change_set`` is exactly what HTTP's ``GET /maps/{map}/sessions/{id}/changes`` answers; the envelope adds
    who sent the session, whether this end applied it, which snapshot a provisional one reflects, and the
    session's refused messages.
    """

    kind: Literal["change_set"] = "change_set"
    map: Name
    # As the session was named: a session uploaded over HTTP may have a name no zenoh key chunk could carry.
    robot: Annotated[str, Field(min_length=1, max_length=200)]
    session: Annotated[str, Field(min_length=1, max_length=200)]
    final: bool
    applied_now: bool | None = Field(default=None, description="an end's reply only: False when applied earlier")
    snapshot_sequence: int | None = Field(default=None, description="provisional only: the snapshot it reflects")
    change_set: ChangeSetRead
    warnings: list[str] = Field(default_factory=list, description="messages of this session that were refused")


class ErrorReply(WireMessage):
    """A refusal: a query's error reply, or published on a session's change-set key when a put was refused."""

    kind: Literal["error"] = "error"
    code: ErrorCode
    detail: str
    key: str | None = None


def _region_input(value: object) -> object:
    return parse_region(value) if isinstance(value, str) else value


class WhereQuery(_Strict):
    """What a ``.../where`` query asks: one object by id, or the objects a filter keeps.

    The filters are HTTP's ``GET /maps/{map}/objects`` ones, with the same names and meanings: ``label``, ``state``
    (one or more), ``room`` (symbol or label), ``region`` (``x0,y0,z0,x1,y1,z1``), ``as_of`` (a time),
    ``as_of_session`` (a session id), ``limit``, ``offset``. See :func:`find_parameters`.
    """

    object_id: uuid.UUID | None = None
    label: Label | None = None
    state: list[ObjectStateName] | None = Field(default=None, max_length=3)
    room: Annotated[str, Field(min_length=1, max_length=200), AfterValidator(_storable_text)] | None = None
    region: Annotated[Region, BeforeValidator(_region_input)] | None = None
    as_of: datetime | None = None
    as_of_session: uuid.UUID | None = None
    limit: int = Field(default=1000, ge=1, le=100_000)
    offset: int = Field(default=0, ge=0, le=2**63 - 1)


class WhereReply(WireMessage):
    """The answer to a where query: HTTP's where-is records (one for an object id), in object-id order."""

    kind: Literal["where"] = "where"
    map: Name
    objects: list[WhereRead]


class ObjectEvent(_Strict):
    """Something that happened to one object when a session was applied."""

    kind: Literal["moved", "returned", "absent", "new"]
    object_id: uuid.UUID
    semantic_label: str
    position: Vec3
    previous_position: Vec3 | None = None
    travel_distance: float | None = None


class MapEvents(WireMessage):
    """Everything that changed on a map when one session was applied, published on ``{map}/events``."""

    kind: Literal["events"] = "events"
    map: Name
    robot: Name
    session: Name
    sequence: int
    events: list[ObjectEvent]


# --------------------------------------------------------------------------------------------- codecs

M = TypeVar("M", bound=BaseModel)
SessionReply = Annotated[ChangeSetReply | ErrorReply, Field(discriminator="kind")]
_SESSION_REPLY: TypeAdapter[ChangeSetReply | ErrorReply] = TypeAdapter(SessionReply)


#: The most characters of an offending value an error message quotes.
SHOWN_INPUT_CHARS = 80


def shown_input(value: object) -> str:
    """An offending value as error messages quote it: its repr, cut to SHOWN_INPUT_CHARS with ``...``."""
    shown = repr(value)
    return shown if len(shown) <= SHOWN_INPUT_CHARS else shown[: SHOWN_INPUT_CHARS - 3] + "..."


def _describe(exc: ValidationError, what: str) -> WireError:
    """A WireError naming every offending field (dotted path) and value."""
    parts = []
    code = ErrorCode.INVALID_MESSAGE
    for error in exc.errors(include_url=False)[:5]:
        location = ".".join(str(p) for p in error["loc"])
        if location == "schema_version":
            code = ErrorCode.UNSUPPORTED_VERSION
        shown = shown_input(error.get("input"))
        message = str(error["msg"]).removeprefix("Value error, ")
        parts.append(f"{what}.{location}: {message} (got {shown})" if location else f"{what}: {message}")
    more = exc.error_count() - len(parts)
    return WireError("; ".join(parts) + (f"; and {more} more" if more > 0 else ""), code)


def encode(message: BaseModel) -> bytes:
    """The JSON payload of a message."""
    return message.model_dump_json().encode()


def decode(model: type[M], payload: bytes, *, limit: int = MAX_MESSAGE_BYTES) -> M:
    """Parse and validate a JSON payload as ``model``; raises :class:`WireError` naming the bad field."""
    what = model.__name__
    if len(payload) > limit:
        raise WireError(f"{what}: payload of {len(payload)} bytes exceeds the limit of {limit}")
    try:
        return model.model_validate_json(payload)
    except ValidationError as exc:
        raise _describe(exc, what) from None


def decode_snapshot(payload: bytes, attachment: bytes | None = None) -> ObjectLayerSnapshot:
    """Parse an object-layer snapshot (larger limit than other messages), its token from ``attachment`` if given."""
    snapshot = decode(ObjectLayerSnapshot, payload, limit=MAX_SNAPSHOT_BYTES)
    if attachment is None:
        return snapshot
    return snapshot.model_copy(update={"token": decode_credentials(attachment, "ObjectLayerSnapshot").token})


def encode_snapshot(snapshot: ObjectLayerSnapshot) -> tuple[bytes, bytes]:
    """``(payload, attachment)`` of a snapshot sample: the layer's JSON without the token, and its Credentials.

    The token travels in the attachment so that a service checks the sender before it reads a body of up to
    :data:`MAX_SNAPSHOT_BYTES`.
    """
    return snapshot.model_dump_json(exclude={"token"}).encode(), encode(Credentials(token=snapshot.token))


def decode_credentials(attachment: bytes | None, what: str) -> Credentials:
    """The :class:`Credentials` a sample carries as its attachment (``what`` names the message); raises WireError."""
    if attachment is None:
        raise WireError(
            f"{what}: the sender's token must travel as the sample's attachment (Credentials JSON), and there is none",
            ErrorCode.UNAUTHORIZED,
        )
    return decode(Credentials, attachment)


def encode_frame(message: FrameMessage) -> tuple[bytes, bytes]:
    """``(payload, attachment)`` of a frame sample: the image bytes, and the JSON header."""
    return message.image, message.model_dump_json(exclude={"image"}).encode()


def decode_frame_header(attachment: bytes | None) -> FrameHeader:
    """The JSON header of a frame sample (its attachment), without touching the image; raises WireError."""
    if attachment is None:
        raise WireError("FrameMessage: the JSON header must travel as the sample's attachment, and there is none")
    return decode(FrameHeader, attachment)


def decode_frame(payload: bytes, attachment: bytes | None) -> FrameMessage:
    """Inverse of :func:`encode_frame`; raises :class:`WireError`."""
    return frame_with_image(decode_frame_header(attachment), payload)


def frame_with_image(header: FrameHeader, payload: bytes) -> FrameMessage:
    """The frame of an already decoded header and its image payload (validated: magic, size, decodable)."""
    if len(payload) > MAX_IMAGE_BYTES:
        raise WireError(f"FrameMessage.image: {len(payload)} bytes exceeds the limit of {MAX_IMAGE_BYTES}")
    try:
        return FrameMessage(**dict(header), image=payload)
    except ValidationError as exc:
        raise _describe(exc, "FrameMessage") from None


def decode_session_reply(payload: bytes) -> ChangeSetReply | ErrorReply:
    """Parse what arrives on a change-set key or as an end reply."""
    try:
        return _SESSION_REPLY.validate_json(payload)
    except ValidationError as exc:
        raise _describe(exc, "SessionReply") from None


def where_query(object_id: str | None, parameters: Mapping[str, str | Sequence[str]]) -> WhereQuery:
    """Validate a where query from its key's object id chunk and its selector parameters (name → value or values,
    as :func:`parse_parameters` gives them)."""
    given: dict[str, Any] = {}
    for name, value in parameters.items():
        values = [value] if isinstance(value, str) else list(value)
        if name == "state":
            given[name] = list(values)
        elif len(values) > 1:
            raise WireError(f"WhereQuery.{name}: given {len(values)} times, expected once (got {list(values)!r})")
        else:
            given[name] = values[0]
    if object_id is not None:
        given["object_id"] = object_id
    try:
        return WhereQuery.model_validate(given)
    except ValidationError as exc:
        raise _describe(exc, "WhereQuery") from None


def find_parameters(
    *,
    label: str | None = None,
    state: str | Sequence[str] | None = None,
    room: str | None = None,
    region: Region | Sequence[float] | None = None,
    as_of: datetime | None = None,
    as_of_session: uuid.UUID | str | None = None,
    limit: int = 1000,
    offset: int = 0,
) -> str:
    """The selector parameters of a find (``limit=1000;label=chair;state=present|absent``), values
    percent-encoded as in a URL (``;``, ``=`` and ``|`` are the selector's own)."""
    pairs = [("limit", str(limit)), ("offset", str(offset))]
    if label is not None:
        pairs.append(("label", label))
    states = [state] if isinstance(state, str) else list(state or ())
    if states:
        pairs.append(("state", "|".join(quote(s, safe="") for s in states)))
    if room is not None:
        pairs.append(("room", room))
    if region is not None:
        pairs.append(("region", region_text(region)))
    if as_of is not None:
        pairs.append(("as_of", as_of.isoformat()))
    if as_of_session is not None:
        pairs.append(("as_of_session", str(uuid.UUID(str(as_of_session)))))
    return ";".join(f"{name}={value if name == 'state' else quote(value, safe='')}" for name, value in pairs)


def parse_parameters(text: str) -> dict[str, list[str]]:
    """A selector's parameters by name (repeated names and ``|``-separated values collect), zenoh's own ``_x``
    ones left out; values are percent-decoded (inverse of :func:`find_parameters`)."""
    out: dict[str, list[str]] = {}
    for pair in text.split(";"):
        if not pair:
            continue
        name, _, value = pair.partition("=")
        if name.startswith("_"):
            continue
        out.setdefault(name, []).extend(unquote(v) for v in value.split("|"))
    return out


# --------------------------------------------------------------------------------------------- keys


@dataclass(frozen=True)
class SessionKey:
    """The parts of an inbound session key."""

    map: str
    robot: str
    session: str
    part: SessionPart


_NAME_RE = re.compile(NAME_PATTERN)


def _check_name(value: str, what: str) -> str:
    if not _NAME_RE.match(value):
        raise WireError(f"{what}: {value!r} is not a valid key chunk (letters, digits, _ . - + = : , @)")
    return value


@dataclass(frozen=True)
class Keys:
    """The key layout under ``prefix`` (one or more chunks, e.g. ``react`` or ``site-a/react``)."""

    prefix: str = "react"

    def __post_init__(self) -> None:
        chunks = self.prefix.split("/")
        for chunk in chunks:
            _check_name(chunk, "zenoh prefix")

    def session(self, map_name: str, robot: str, session: str, part: SessionPart) -> str:
        """An inbound key of one session."""
        names = (_check_name(map_name, "map"), _check_name(robot, "robot"), _check_name(session, "session"))
        return f"{self.prefix}/{names[0]}/sessions/{names[1]}/{names[2]}/{part}"

    def inbound(self) -> str:
        """What the service subscribes to: open, frames and objects of every session of every map."""
        return f"{self.prefix}/*/sessions/*/*/*"

    def end_queries(self) -> str:
        """What the service's end-of-session queryable serves."""
        return f"{self.prefix}/*/sessions/*/*/end"

    def changes(self, map_name: str, robot: str, session: str) -> str:
        """Where a session's provisional and final change sets (and refusals) are published."""
        return f"{self.prefix}/{map_name}/changes/{robot}/{session}"

    def events(self, map_name: str) -> str:
        """Where a map's object events are published."""
        return f"{self.prefix}/{map_name}/events"

    def where(self, map_name: str, object_id: uuid.UUID | str | None = None) -> str:
        """The where-is key of a map, or of one of its objects."""
        base = f"{self.prefix}/{_check_name(map_name, 'map')}/where"
        return base if object_id is None else f"{base}/{object_id}"

    def where_queries(self) -> str:
        """What the service's where-is queryable serves (``**`` also matches the bare ``.../where``)."""
        return f"{self.prefix}/*/where/**"

    def change_set(self, map_name: str, session_id: uuid.UUID | str) -> str:
        """The change-set query of a session by its id (as HTTP's ``/maps/{map}/sessions/{id}/changes``)."""
        return f"{self.prefix}/{_check_name(map_name, 'map')}/sessions/{session_id}/changes"

    def change_set_queries(self) -> str:
        """What the service's change-set queryable serves."""
        return f"{self.prefix}/*/sessions/*/changes"

    def _chunks(self, key: str) -> list[str]:
        head = self.prefix + "/"
        if not key.startswith(head):
            raise WireError(f"key {key!r} is not under prefix {self.prefix!r}", ErrorCode.INVALID_KEY)
        return key[len(head) :].split("/")

    def parse_session(self, key: str) -> SessionKey:
        """``{map}/sessions/{robot}/{session}/{part}`` of an inbound key; raises WireError (``invalid_key``)."""
        chunks = self._chunks(key)
        if len(chunks) != 5 or chunks[1] != "sessions" or chunks[4] not in SESSION_PARTS:
            raise WireError(
                f"key {key!r}: expected {self.prefix}/MAP/sessions/ROBOT/SESSION/(open|frames|objects|end)",
                ErrorCode.INVALID_KEY,
            )
        map_name, robot, session = chunks[0], chunks[2], chunks[3]
        try:
            for value, what in ((map_name, "map"), (robot, "robot"), (session, "session")):
                _check_name(value, what)
        except WireError as exc:
            raise WireError(f"key {key!r}: {exc}", ErrorCode.INVALID_KEY) from None
        part = next(p for p in SESSION_PARTS if p == chunks[4])
        return SessionKey(map_name, robot, session, part)

    def parse_change_set(self, key: str) -> tuple[str, uuid.UUID]:
        """``(map, session id)`` of a change-set query key; raises WireError (``invalid_key``)."""
        chunks = self._chunks(key)
        if len(chunks) != 4 or chunks[1] != "sessions" or chunks[3] != "changes":
            raise WireError(
                f"key {key!r}: expected {self.prefix}/MAP/sessions/SESSION_ID/changes", ErrorCode.INVALID_KEY
            )
        try:
            _check_name(chunks[0], "map")
            return chunks[0], uuid.UUID(chunks[2])
        except (WireError, ValueError) as exc:
            raise WireError(f"key {key!r}: {exc}", ErrorCode.INVALID_KEY) from None

    def parse_where(self, key: str) -> tuple[str, str | None]:
        """``(map, object id chunk or None)`` of a where key; raises WireError (``invalid_key``)."""
        chunks = self._chunks(key)
        if len(chunks) not in (2, 3) or chunks[1] != "where":
            raise WireError(f"key {key!r}: expected {self.prefix}/MAP/where[/OBJECT_ID]", ErrorCode.INVALID_KEY)
        try:
            _check_name(chunks[0], "map")
        except WireError as exc:
            raise WireError(f"key {key!r}: {exc}", ErrorCode.INVALID_KEY) from None
        return chunks[0], chunks[2] if len(chunks) == 3 else None


# --------------------------------------------------------------------------------------------- zenoh config


def zenoh_config(
    *,
    mode: Literal["peer", "client", "router"] = "peer",
    listen: Sequence[str] = (),
    connect: Sequence[str] = (),
    multicast_scouting: bool = False,
    config_file: str | None = None,
    user: str | None = None,
    password: str | None = None,
    credentials_file: str | None = None,
    max_message_bytes: int | None = None,
) -> zenoh.Config:
    """The one zenoh config builder: a config file (or zenoh's defaults), then these settings on top.

    Multicast scouting is off unless asked for: on a robot network it finds peers nobody configured, and in
    tests it lets parallel runs see each other. ``user`` and ``password`` are this peer's zenoh credentials
    (``transport/auth/usrpwd``); ``credentials_file`` is the dictionary (``user:password`` lines) of who may
    connect to it, so a peer that has one refuses every session without credentials in it: such a peer
    receives nothing. ``max_message_bytes`` caps one message as zenoh receives it (``transport/link/rx``).
    None leaves the file's (or zenoh's) value.
    """
    require_zenoh("a zenoh config")
    import zenoh

    config = zenoh.Config.from_file(config_file) if config_file else zenoh.Config()
    config.insert_json5("mode", json.dumps(mode))
    config.insert_json5("listen/endpoints", json.dumps(list(listen)))
    config.insert_json5("connect/endpoints", json.dumps(list(connect)))
    config.insert_json5("scouting/multicast/enabled", json.dumps(multicast_scouting))
    if (user is None) != (password is None):
        raise ClientError("zenoh credentials need both a user and a password")
    if user is not None:
        config.insert_json5("transport/auth/usrpwd/user", json.dumps(user))
        config.insert_json5("transport/auth/usrpwd/password", json.dumps(password))
    if credentials_file is not None:
        config.insert_json5("transport/auth/usrpwd/dictionary_file", json.dumps(credentials_file))
    if max_message_bytes is not None:
        config.insert_json5("transport/link/rx/max_message_size", json.dumps(max_message_bytes))
    return config


# --------------------------------------------------------------------------------------------- from a session


def encode_png(rgb: np.ndarray[Any, np.dtype[np.uint8]]) -> bytes:
    """Lossless PNG bytes of an (H, W, 3) uint8 image (the service stores frames with this function too)."""
    buffer = io.BytesIO()
    Image.fromarray(rgb, mode="RGB").save(buffer, format="PNG", compress_level=6)
    return buffer.getvalue()


def frame_key(frame_id: int) -> str:
    """The wire (and store) id of a session frame: its number as text, as ``react_sg_client.dump`` numbers them."""
    return str(frame_id)


def session_open(
    data: SessionData, *, parameters: SessionParameters | None = None, token: str | None = None
) -> SessionOpen:
    """The opening message of a session."""
    region = None if data.covered_region is None else [[(float(x), float(y)) for x, y in data.covered_region.polygon]]
    return SessionOpen(
        map=data.map_name,
        robot=data.robot,
        session=data.session_id,
        started_at=data.started_at,
        with_images=bool(data.frames),
        covered_region=region,
        parameters=parameters or SessionParameters(),
        token=token,
    )


def frame_message(frame: Frame, *, token: str | None = None) -> FrameMessage:
    """A session frame as it travels (PNG: the file it was read from, when its reader kept it)."""
    height, width = frame.rgb.shape[:2]
    return FrameMessage(
        frame=frame_key(frame.id),
        media_type="image/png",
        width=int(width),
        height=int(height),
        stamp=None if frame.stamp is None else float(frame.stamp),
        camera_pose=None if frame.world_T_camera is None else tuple(frame.world_T_camera.reshape(-1).tolist()),
        image=frame.png if frame.png is not None else encode_png(frame.rgb),
        token=token,
    )


def object_layer_snapshot(
    data: SessionData, *, sequence: int, up_to_frame: int | None = None, token: str | None = None
) -> ObjectLayerSnapshot:
    """The object layer as the robot knew it after frame ``up_to_frame`` (None: the whole session).

    Objects with no view yet are left out (objects of a session without images are always in); upper layers
    are sent whole, with the edges whose ends are present.
    """
    objects = []
    for obj in data.objects:
        seen = [v for v in obj.views if up_to_frame is None or v.frame_id <= up_to_frame]
        if up_to_frame is not None and obj.views and not seen:
            continue  # not seen yet
        # Empty masks are dropped exactly as the service's converter drops them, so online equals offline.
        views = [v for v in seen if v.pixel_count > 0]
        encoded = []
        for view in views:
            box, packed = encode_mask(view.mask)
            encoded.append(ViewMessage(frame=frame_key(view.frame_id), box=box, mask=packed))
        bbox = None
        if obj.bbox is not None:
            oriented = None if obj.bbox.oriented_size is None else _vec3(obj.bbox.oriented_size)
            bbox = BoxMessage(min=_vec3(obj.bbox.min), max=_vec3(obj.bbox.max), oriented_size=oriented)
        objects.append(
            ObjectMessage(
                symbol=obj.symbol,
                semantic_label=obj.semantic_label,
                position=_vec3(obj.position),
                bbox=bbox,
                views=encoded,
                attributes=dict(obj.attributes),
            )
        )
    nodes = {
        name: [
            NodeMessage(
                layer=n.layer,
                symbol=n.symbol,
                semantic_label=n.semantic_label,
                position=_vec3(n.position),
                attributes=dict(n.attributes),
            )
            for n in getattr(data, name)
        ]
        for name in ("places", "rooms", "buildings")
    }
    present = {o.symbol for o in objects} | {n.symbol for layer in nodes.values() for n in layer}
    edges = [
        EdgeMessage(source=e.source, target=e.target, weight=e.weight)
        for e in data.edges
        if e.source in present and e.target in present
    ]
    return ObjectLayerSnapshot(sequence=sequence, objects=objects, edges=edges, token=token, **nodes)


def _vec3(values: Any) -> Vec3:
    return (float(values[0]), float(values[1]), float(values[2]))

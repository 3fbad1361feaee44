"""The zenoh ingestion worker: robots stream sessions in; change sets, events and where-is answers go out.

Threads, each draining its own zenoh ``FifoChannel`` (nothing runs in a zenoh callback):

- *gate* — every put on ``{prefix}/*/sessions/*/*/*`` in arrival order, checked only for what is cheap: the
  key, the sender's token (from the open message, a frame's header or a snapshot's attachment: never from a
  body of megabytes) and the sizes. A refused put costs no decoding; an admitted one goes to its robot's lane
  (:mod:`service.lanes`, bounded by count and bytes; a full lane refuses with ``overloaded``).
- *intake* (``intake_threads``) — the lanes, robot by robot, each robot's messages in arrival order: opens
  sessions, stores frames and object-layer snapshots as they arrive (so a restart loses nothing; an open
  session in the database keeps accepting messages after one), then marks the session for a provisional run.
  One robot's lane is handled by one thread at a time, which keeps its frames ahead of the snapshot that
  references them (zenoh delivers one peer's puts in order); a robot whose messages are slow holds up only
  its own lane.
- *provisional* — re-runs matching on each marked session and publishes the provisional change set on
  ``{prefix}/{map}/changes/{robot}/{session}``. Snapshots queued while a run is going coalesce into one run
  on the latest stored layer.
- *end* — answers ``.../end`` queries: waits until the session's announced frames and snapshots are stored
  (for as long as messages of the session are still queued or being stored, then ``end_wait_s`` more),
  applies it in one transaction (``Ingestor.finish``), replies with the final change set, publishes it on the
  change-set key and the object events on ``{prefix}/{map}/events``. A repeated end gets the stored result.
- *where* (a few threads on one channel) — answer ``{prefix}/{map}/where/{object_id}`` and
  ``{prefix}/{map}/where?label=...`` queries, each on its own, so one slow answer does not hold up the rest.

A bad message is logged, counted (:class:`StreamStats`), kept as a warning of its session (returned with the
final change set) and answered: an error reply to a query, an :class:`~react_sg_client.wire.ErrorReply` on the
session's change-set key for a put. No message stops a worker.

With auth on, every message's token is checked (:mod:`service.stream_auth`) before anything of it is decoded,
stored or looked up; a refused message changes nothing, is not kept as a warning of the session it names and
is not published on its change-set key (its sender may not be that session's robot): a refused query is
answered to its querier only, a refused put is logged and counted. An unexpected failure is logged with an
incident id and answered ``internal`` with that id only, never the exception's text (it may quote SQL).
:class:`StreamCollector` exports the counters to Prometheus.
"""

from __future__ import annotations

import collections
import contextlib
import logging
import math
import threading
import time
import uuid
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from types import TracebackType
from typing import Any, Literal, TypeVar

import numpy as np
import zenoh
from prometheus_client.core import CounterMetricFamily, Metric
from prometheus_client.registry import Collector, CollectorRegistry
from sqlalchemy.orm import Session, sessionmaker

from graph_store import maps, queries, sessions
from graph_store.errors import ConflictError, InvalidDataError, NotFoundError, StoreError
from graph_store.models import DecisionKindDb, ObjectStateDb, SessionStatus
from graph_store.records import (
    EdgeRecord,
    FrameRecord,
    ObjectInfo,
    ObservationRecord,
    SceneNodeRecord,
    SessionInfo,
    ViewRecord,
)
from matcher import ChangeSet
from react_sg_client.errors import InvalidSessionError
from react_sg_client.session import CoveredRegion as SessionRegion
from react_sg_client.wire import (
    MAX_IMAGE_BYTES,
    MAX_MESSAGE_BYTES,
    MAX_SNAPSHOT_BYTES,
    ChangeSetReply,
    Credentials,
    ErrorCode,
    ErrorReply,
    FrameHeader,
    Keys,
    MapEvents,
    MatchedEntry,
    NewEntry,
    ObjectEvent,
    ObjectLayerSnapshot,
    ObjectWhere,
    RoomRef,
    SessionEnd,
    SessionKey,
    SessionOpen,
    WhereQuery,
    WhereReply,
    WireError,
    decode,
    decode_credentials,
    decode_frame_header,
    decode_snapshot,
    encode,
    frame_with_image,
    where_query,
)
from service.convert import region_json
from service.ingest import Ingestor, IngestOutcome
from service.lanes import Lanes
from service.settings import ZenohSettings
from service.stream_auth import StreamAuth

logger = logging.getLogger(__name__)

_JOIN_TIMEOUT_S = 10.0
# Where-is queries come at planners' rates and each waits on a few database round trips. One thread answering
# them in turn queued them up while four robots streamed (30 queries/s from three planners: p50 0.1-0.6 s; four
# threads: about 30 ms, benchmarks/reliability.py), so a few drain the one channel (its receive is thread-safe).
_WHERE_THREADS = 4
_MAX_WARNINGS = 20
#: Refusals that are never published on a session's change-set key: their sender may not be its robot.
_AUTH_CODES = frozenset({ErrorCode.UNAUTHORIZED, ErrorCode.FORBIDDEN})
#: The most a message of each part may weigh (payload; a frame's header and a snapshot's credentials travel in
#: the attachment, at most MAX_MESSAGE_BYTES).
_PART_LIMITS = {"open": MAX_MESSAGE_BYTES, "frames": MAX_IMAGE_BYTES, "objects": MAX_SNAPSHOT_BYTES}
T = TypeVar("T")
SessionName = tuple[str, str, str]


@dataclass
class StreamStats:
    """What the worker has seen since it started; read with :meth:`snapshot` (thread-safe)."""

    received: collections.Counter[str] = field(default_factory=collections.Counter)
    refused: collections.Counter[str] = field(default_factory=collections.Counter)
    duplicates: int = 0
    frames_stored: int = 0
    snapshots_stored: int = 0
    provisional_runs: int = 0
    sessions_applied: int = 0
    _lock: threading.Lock = field(default_factory=threading.Lock, repr=False)

    def add(self, name: str, count: int = 1) -> None:
        """Increase a plain counter."""
        with self._lock:
            setattr(self, name, getattr(self, name) + count)

    def count(self, counter: str, key: str) -> None:
        """Increase ``received[key]`` or ``refused[key]``."""
        with self._lock:
            getattr(self, counter)[str(key)] += 1

    def snapshot(self) -> dict[str, Any]:
        """A consistent copy of every counter."""
        with self._lock:
            return {
                "received": dict(self.received),
                "refused": dict(self.refused),
                "duplicates": self.duplicates,
                "frames_stored": self.frames_stored,
                "snapshots_stored": self.snapshots_stored,
                "provisional_runs": self.provisional_runs,
                "sessions_applied": self.sessions_applied,
            }


class StreamCollector(Collector):
    """Prometheus view of a worker's :class:`StreamStats`, read at each scrape (``react_stream_*``)."""

    def __init__(self, stats: StreamStats) -> None:
        self._stats = stats

    def collect(self) -> Iterator[Metric]:
        """One counter family per statistic; received by session part or query, refused by error code."""
        snapshot = self._stats.snapshot()
        received = CounterMetricFamily(
            "react_stream_messages_received", "zenoh messages received, by key part", labels=["part"]
        )
        for part, count in sorted(snapshot["received"].items()):
            received.add_metric([part], count)
        yield received
        refused = CounterMetricFamily(
            "react_stream_messages_refused", "zenoh messages refused, by error code", labels=["code"]
        )
        for code, count in sorted(snapshot["refused"].items()):
            refused.add_metric([code], count)
        yield refused
        for name, help_text in (
            ("duplicates", "repeated or stale zenoh messages ignored"),
            ("frames_stored", "frames stored from zenoh"),
            ("snapshots_stored", "object-layer snapshots stored from zenoh"),
            ("provisional_runs", "provisional change sets computed and published"),
            ("sessions_applied", "sessions applied at the end of a zenoh stream"),
        ):
            yield CounterMetricFamily(f"react_stream_{name}", help_text, value=snapshot[name])


@dataclass
class _SessionState:
    """What this process knows of an open session beyond the database: progress for the end barrier."""

    id: uuid.UUID
    map_id: uuid.UUID
    frames: set[str] = field(default_factory=set)
    frames_refused: int = 0
    snapshot_stored: int = 0
    snapshot_handled: int = 0
    closed: bool = False
    warnings: collections.deque[str] = field(default_factory=lambda: collections.deque(maxlen=_MAX_WARNINGS))
    lock: threading.Lock = field(default_factory=threading.Lock, repr=False)


@dataclass(frozen=True)
class _Admitted:
    """A put the gate let through: its key, its size in bytes, and what the intake does with it."""

    key: str
    where: SessionKey
    size: int
    handle: Callable[[], None]


def snapshot_records(
    snapshot: ObjectLayerSnapshot,
) -> tuple[list[ObservationRecord], list[SceneNodeRecord], list[EdgeRecord]]:
    """A validated snapshot as the store's records (the same records ``service.convert`` makes of a dump)."""
    observations = [
        ObservationRecord(
            symbol=o.symbol,
            semantic_label=o.semantic_label,
            position=o.position,
            bbox_min=None if o.bbox is None else o.bbox.min,
            bbox_max=None if o.bbox is None else o.bbox.max,
            view_count=len(o.views),
            attributes=dict(o.attributes),
            views=tuple(ViewRecord(frame_external_id=v.frame, mask_box=v.box, mask=v.mask) for v in o.views),
        )
        for o in snapshot.objects
    ]
    nodes = [
        SceneNodeRecord(
            layer=n.layer,
            symbol=n.symbol,
            position=n.position,
            semantic_label=n.semantic_label,
            attributes=dict(n.attributes),
        )
        for n in (*snapshot.places, *snapshot.rooms, *snapshot.buildings)
    ]
    edges = [EdgeRecord(source=e.source, target=e.target, weight=e.weight) for e in snapshot.edges]
    return observations, nodes, edges


def _store_error_code(exc: StoreError) -> ErrorCode:
    if isinstance(exc, ConflictError):
        return ErrorCode.SESSION_CLOSED
    if isinstance(exc, NotFoundError):
        return ErrorCode.NOT_FOUND
    if isinstance(exc, InvalidDataError):
        return ErrorCode.INVALID_MESSAGE
    return ErrorCode.INTERNAL


def _query_parameters(query: zenoh.Query) -> dict[str, str]:
    """The selector parameters of a query (``label=chair;state=present``), without zenoh's own ``_x`` ones."""
    out: dict[str, str] = {}
    for pair in str(query.parameters).split(";"):
        if not pair:
            continue
        name, _, value = pair.partition("=")
        if not name.startswith("_"):
            out[name] = value
    return out


class StreamWorker:
    """The zenoh side of the service; use as a context manager (``with StreamWorker(...):``)."""

    def __init__(self, ingestor: Ingestor, db: sessionmaker[Session], settings: ZenohSettings, *, auth: bool) -> None:
        self._ingestor = ingestor
        self._db = db
        self._settings = settings
        # None: auth is off (a lab bench, tests) and every message is trusted.
        self._auth = StreamAuth(db, ttl_s=settings.token_cache_s) if auth else None
        self._keys = Keys(settings.prefix)
        self.stats = StreamStats()
        self._states: dict[tuple[str, str, str], _SessionState] = {}
        self._states_lock = threading.Lock()
        # Woken when a session's progress moves (end barrier) or a provisional run is wanted.
        self._progress = threading.Condition()
        self._dirty: dict[uuid.UUID, tuple[SessionKey, int]] = {}
        # Admitted messages per session not yet handled (queued in a lane or being stored), under _progress:
        # an end waits while its session has some, however long storing them takes (the first open of a map
        # waits for the embedding model, say).
        self._pending: collections.Counter[SessionName] = collections.Counter()
        self._lanes: Lanes[tuple[str, str], _Admitted] = self._new_lanes()
        # What arrived and waits for the gate: one lane, bounded by channel_capacity samples and gate_bytes.
        self._gate: Lanes[None, zenoh.Sample] = self._new_gate()
        self._stopping = threading.Event()
        self._stack: contextlib.ExitStack | None = None
        self._session: zenoh.Session | None = None
        self._entities: list[Any] = []
        self._threads: list[threading.Thread] = []

    @property
    def settings(self) -> ZenohSettings:
        """The zenoh settings the worker runs with."""
        return self._settings

    @property
    def session(self) -> zenoh.Session:
        """The worker's open zenoh session (the viewer's live feed listens to its publications on it)."""
        assert self._session is not None, "the stream worker is not running"
        return self._session

    # ------------------------------------------------------------------------------------- lifecycle

    def __enter__(self) -> StreamWorker:
        self.start()
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, traceback: TracebackType | None
    ) -> None:
        self.stop()

    def start(self) -> None:
        """Open the zenoh session, declare the subscriber and queryables, start the threads."""
        stack = contextlib.ExitStack()
        try:
            session = stack.enter_context(zenoh.open(self._settings.config()))
            capacity = self._settings.channel_capacity
            self._gate = self._new_gate()
            # A callback, not a FifoChannel: it only measures the sample and queues it (never blocks, never calls
            # zenoh), so what waits for the gate is bounded in bytes as well as in count.
            inbound = session.declare_subscriber(self._keys.inbound(), self._arrive)
            ends = session.declare_queryable(self._keys.end_queries(), zenoh.handlers.FifoChannel(capacity))
            wheres = session.declare_queryable(self._keys.where_queries(), zenoh.handlers.FifoChannel(capacity))
        except BaseException:
            stack.close()
            raise
        self._stack, self._session = stack, session
        self._entities = [inbound, ends, wheres]
        self._stopping.clear()
        self._lanes = self._new_lanes()
        self._threads = [
            threading.Thread(target=self._gate_loop, name="zenoh-gate"),
            *(
                threading.Thread(target=self._intake_loop, name=f"zenoh-intake-{i}")
                for i in range(self._settings.intake_threads)
            ),
            threading.Thread(target=self._drain, args=(ends.handler, self._on_end), name="zenoh-end"),
            threading.Thread(target=self._provisional_loop, name="zenoh-provisional"),
        ]
        self._threads += [
            threading.Thread(target=self._drain, args=(wheres.handler, self._on_where), name=f"zenoh-where-{i}")
            for i in range(_WHERE_THREADS)
        ]
        for thread in self._threads:
            thread.start()
        logger.info(
            "zenoh worker up: %s mode, listening on %s, connecting to %s, prefix %r, auth %s",
            self._settings.mode,
            self._settings.listen,
            self._settings.connect,
            self._settings.prefix,
            "on" if self._auth is not None else "off",
        )

    def stop(self) -> None:
        """Stop taking messages, let the threads finish what they hold, close the zenoh session."""
        if self._stack is None:
            return
        self._stopping.set()
        with self._progress:
            self._progress.notify_all()
        # Undeclaring closes each FifoChannel, which ends the thread draining it; closed lanes end the intake
        # threads once they have stored what was admitted.
        for entity in self._entities:
            entity.undeclare()
        self._gate.close()
        self._lanes.close()
        for thread in self._threads:
            thread.join(_JOIN_TIMEOUT_S)
            if thread.is_alive():
                logger.warning("zenoh worker thread %s did not stop within %.0f s", thread.name, _JOIN_TIMEOUT_S)
        self._stack.close()
        self._stack, self._session, self._entities, self._threads = None, None, [], []
        logger.info("zenoh worker stopped: %s", self.stats.snapshot())

    def _drain(self, handler: zenoh.Handler[T], handle: Callable[[T], None]) -> None:
        while True:
            try:
                item = handler.recv()
            except zenoh.ZError:
                return  # the channel closed: stop() undeclared its entity
            try:
                handle(item)
            except Exception:
                # Handlers answer what they expect; this is the last line that keeps the thread alive.
                self._internal("handling a message")

    def _new_gate(self) -> Lanes[None, zenoh.Sample]:
        return Lanes(
            max_messages=self._settings.channel_capacity,
            max_bytes=self._settings.gate_bytes,
            total_bytes=self._settings.gate_bytes,
        )

    def _arrive(self, sample: zenoh.Sample) -> None:
        """zenoh's callback for every inbound put: queue it for the gate, or drop it when the gate is full."""
        size = len(sample.payload) + (0 if sample.attachment is None else len(sample.attachment))
        full = self._gate.offer(None, sample, size)
        if full is not None:
            # Only logged and counted: a callback must not publish. A robot whose message this was learns it from
            # its end (incomplete), and resends.
            self.stats.count("refused", ErrorCode.OVERLOADED)
            logger.warning("dropped %s before the gate: %s", sample.key_expr, full)

    def _gate_loop(self) -> None:
        while (taken := self._gate.take()) is not None:
            _, sample, size = taken
            try:
                self._admit(sample)
            except Exception:
                self._internal("at the gate")  # the last line that keeps the gate alive
            finally:
                self._gate.done(None, size)

    def _new_lanes(self) -> Lanes[tuple[str, str], _Admitted]:
        return Lanes(
            max_messages=self._settings.robot_queue_messages,
            max_bytes=self._settings.robot_queue_bytes,
            total_bytes=self._settings.queue_bytes,
        )

    # ------------------------------------------------------------------------------------- helpers

    def _put(
        self, key: str, payload: bytes, congestion: zenoh.CongestionControl = zenoh.CongestionControl.BLOCK
    ) -> None:
        assert self._session is not None
        # Change sets and events must reach their subscribers: never let zenoh drop them under load.
        self._session.put(key, payload, congestion_control=congestion)

    def _internal(self, what: str) -> str:
        """Log the exception being handled with a new incident id; returns the detail to answer (the id only).

        The exception's text stays in the log: a driver's message may quote SQL, table names or paths.
        """
        incident = uuid.uuid4().hex[:12]
        logger.exception("zenoh worker: incident %s: unexpected error %s", incident, what)
        self.stats.count("refused", ErrorCode.INTERNAL)
        return f"internal error (incident {incident}); the service's log has the details"

    def _state(self, where: SessionKey, *, open_message: SessionOpen | None = None) -> _SessionState | None:
        """This process's state of the session, from memory or the database; None: it was applied already.

        Raises WireError ``unknown_session`` when the session was never opened, ``session_closed`` when failed.
        """
        name = (where.map, where.robot, where.session)
        with self._states_lock:
            found = self._states.get(name)
        if found is not None:
            return None if found.closed else found
        info: SessionInfo | None
        if open_message is not None:
            info = self._open(open_message)
        else:
            with self._db.begin() as db:
                map_info = maps.find_map_by_name(db, name=where.map)
                info = (
                    None
                    if map_info is None
                    else sessions.find_session(db, map_id=map_info.id, robot=where.robot, external_id=where.session)
                )
            if info is None:
                raise WireError(
                    f"session {where.session!r} of robot {where.robot!r} on map {where.map!r} was never opened: "
                    f"put a SessionOpen on .../open first",
                    ErrorCode.UNKNOWN_SESSION,
                )
        if info.status is SessionStatus.FAILED:
            raise WireError(f"session {where.session!r} failed earlier: {info.error}", ErrorCode.SESSION_CLOSED)
        state = _SessionState(
            id=info.id,
            map_id=info.map_id,
            closed=info.status is SessionStatus.APPLIED,
            snapshot_stored=info.snapshot_sequence,
            snapshot_handled=info.snapshot_sequence,
        )
        if not state.closed:
            # Frames and the snapshot stored before this process started (a restart) count toward the end
            # barrier, so the robot need not resend them.
            with self._db.begin() as db:
                state.frames = sessions.list_frame_ids(db, session_id=info.id)
        with self._states_lock:
            state = self._states.setdefault(name, state)
        return None if state.closed else state

    def _open(self, message: SessionOpen) -> SessionInfo:
        region = None
        if message.covered_region is not None:
            try:
                region = [
                    entry
                    for polygon in message.covered_region
                    for entry in region_json(SessionRegion(np.asarray(polygon, dtype=np.float64))) or []
                ]
            except InvalidSessionError as exc:
                raise WireError(f"SessionOpen.covered_region: {exc}") from None
        return self._ingestor.open_session(
            map_name=message.map,
            robot=message.robot,
            external_id=message.session,
            started_at=message.started_at,
            with_images=message.with_images,
            covered_region=region,
            parameters=message.parameters.model_dump(exclude_none=True),
        )

    def _refuse(
        self,
        key: str,
        where: SessionKey | None,
        code: ErrorCode,
        detail: str,
        *,
        counted: bool = True,
        publish: bool = True,
        congestion: zenoh.CongestionControl = zenoh.CongestionControl.BLOCK,
    ) -> ErrorReply:
        """Log, count and remember a refusal; publish it on the session's change-set key when there is one.

        Auth refusals are neither remembered nor published: whoever sent them may not be the session's robot,
        and a stranger must not make the service talk on a robot's keys (a query's refusal goes to its querier).
        ``counted=False``: the caller counted it already (an internal error); ``publish=False``: log and count only.
        """
        logger.warning("refused %s: %s: %s", key, code.value, detail)
        if counted:
            self.stats.count("refused", code)
        reply = ErrorReply(code=code, detail=detail, key=key)
        if where is not None and publish and code not in _AUTH_CODES:
            with self._states_lock:
                state = self._states.get((where.map, where.robot, where.session))
            if state is not None:
                state.warnings.append(f"{key}: {code.value}: {detail}")
            with contextlib.suppress(WireError):
                self._put(self._keys.changes(where.map, where.robot, where.session), encode(reply), congestion)
        return reply

    def _notify(self) -> None:
        with self._progress:
            self._progress.notify_all()

    def _check_writer(self, where: SessionKey, token: str | None) -> None:
        """Raise WireError unauthorized / forbidden unless ``token`` may write this session (auth on)."""
        if self._auth is not None:
            self._auth.session_writer(token, map_name=where.map, robot=where.robot)

    # ------------------------------------------------------------------------------------- intake

    def _admit(self, sample: zenoh.Sample) -> None:
        """The gate: check a put's key, sender and size without decoding its body, then queue it on its lane."""
        key = str(sample.key_expr)
        where: SessionKey | None = None
        try:
            where = self._keys.parse_session(key)
            self.stats.count("received", where.part)
            admitted = self._screen(key, where, sample)
        except WireError as exc:
            # With auth on, what the gate refuses has no known sender (its token is missing, wrong, or in a body
            # that does not parse): it is only logged and counted. Published without blocking: the gate must not
            # wait on anybody's subscriber.
            self._refuse(
                key, where, exc.code, str(exc), publish=self._auth is None, congestion=zenoh.CongestionControl.DROP
            )
            return
        name = (where.map, where.robot, where.session)
        with self._progress:
            self._pending[name] += 1
        full = self._lanes.offer((where.map, where.robot), admitted, admitted.size)
        if full is not None:
            self._settle(name)
            detail = f"dropped, not stored: {full}; send it again (an end answers incomplete until it is stored)"
            self._refuse(key, where, ErrorCode.OVERLOADED, detail, congestion=zenoh.CongestionControl.DROP)

    def _screen(self, key: str, where: SessionKey, sample: zenoh.Sample) -> _Admitted:
        """What the intake will do with an admitted put; raises WireError for a refusal (nothing decoded)."""
        size = len(sample.payload) + (0 if sample.attachment is None else len(sample.attachment))
        if where.part == "end":
            raise WireError("end of session is a query (get) answered with the change set, not a put")
        limit = _PART_LIMITS[where.part]
        what = {"open": "SessionOpen", "frames": "FrameMessage", "objects": "ObjectLayerSnapshot"}[where.part]
        if sample.attachment is not None and len(sample.attachment) > MAX_MESSAGE_BYTES:
            raise WireError(
                f"{what}: attachment of {len(sample.attachment)} bytes exceeds the limit of {MAX_MESSAGE_BYTES}"
            )
        attachment = None if sample.attachment is None else sample.attachment.to_bytes()
        if where.part == "open":
            # The only message whose token is in its body: small (MAX_MESSAGE_BYTES), so it is decoded here.
            if len(sample.payload) > limit:
                raise WireError(f"{what}: payload of {len(sample.payload)} bytes exceeds the limit of {limit}")
            message = decode(SessionOpen, sample.payload.to_bytes(), limit=limit)
            self._check_open(where, message)
            return _Admitted(key, where, size, lambda: self._handle_open(where, message))
        if where.part == "frames":
            try:
                header = decode_frame_header(attachment)
            except WireError as exc:
                if self._auth is not None:
                    raise  # an unreadable header has no token: a stranger's garbage must not touch the barrier
                # Without auth the bad frame is the robot's own: it counts toward its end barrier.
                bad_header = exc
                return _Admitted(key, where, 0, lambda: self._refused_frame(where, bad_header))
            self._check_writer(where, header.token)
            if len(sample.payload) > limit:
                # The robot's own frame (its token passed): it counts toward its end barrier, its bytes are not kept.
                too_big = WireError(f"{what}.image: {len(sample.payload)} bytes exceeds the limit of {limit}")
                return _Admitted(key, where, 0, lambda: self._refused_frame(where, too_big))
            return _Admitted(key, where, size, lambda: self._handle_frame(where, header, sample.payload))
        if self._auth is not None:
            self._check_writer(where, decode_credentials(attachment, what).token)
        if len(sample.payload) > limit:
            raise WireError(f"{what}: payload of {len(sample.payload)} bytes exceeds the limit of {limit}")
        return _Admitted(key, where, size, lambda: self._decode_and_store(where, sample.payload))

    def _decode_and_store(self, where: SessionKey, payload: zenoh.ZBytes) -> None:
        self._handle_snapshot(where, decode_snapshot(payload.to_bytes()))

    def _intake_loop(self) -> None:
        """Handle admitted messages, lane by lane, until the lanes close."""
        while (taken := self._lanes.take()) is not None:
            lane, admitted, size = taken
            where = admitted.where
            try:
                admitted.handle()
            except WireError as exc:
                self._refuse(admitted.key, where, exc.code, str(exc))
            except StoreError as exc:
                self._refuse(admitted.key, where, _store_error_code(exc), str(exc))
            except Exception:
                detail = self._internal(f"storing {admitted.key}")
                self._refuse(admitted.key, where, ErrorCode.INTERNAL, detail, counted=False)
            finally:
                self._lanes.done(lane, size)
                self._settle((where.map, where.robot, where.session))

    def _settle(self, name: SessionName) -> None:
        """One admitted message of the session is handled (or was not queued after all)."""
        with self._progress:
            self._pending[name] -= 1
            if self._pending[name] <= 0:
                del self._pending[name]
            self._progress.notify_all()

    def _check_open(self, where: SessionKey, message: SessionOpen) -> None:
        for field_name, in_key in (("map", where.map), ("robot", where.robot), ("session", where.session)):
            if getattr(message, field_name) != in_key:
                raise WireError(
                    f"SessionOpen.{field_name}: {getattr(message, field_name)!r} differs from the key's {in_key!r}"
                )
        self._check_writer(where, message.token)

    def _handle_open(self, where: SessionKey, message: SessionOpen) -> None:
        state = self._state(where, open_message=message)
        self._notify()
        if state is None:
            self.stats.add("duplicates")
            logger.info("open of %s/%s/%s: already applied, nothing to do", where.map, where.robot, where.session)
        else:
            logger.info("session %s/%s/%s open as %s", where.map, where.robot, where.session, state.id)

    def _handle_frame(self, where: SessionKey, header: FrameHeader, payload: zenoh.ZBytes) -> None:
        state = self._state(where)
        if state is None:
            self.stats.add("duplicates")
            return
        try:
            message = frame_with_image(header, payload.to_bytes())
        except WireError:
            self._count_refused_frame(where)
            raise
        record = FrameRecord(
            external_id=message.frame,
            width=message.width,
            height=message.height,
            media_type=message.media_type,
            image=message.image,
            captured_at=message.captured_at,
            camera_pose=message.camera_pose,
        )
        stored = self._ingestor.add_frames(state.id, [record])
        self.stats.add("frames_stored" if stored else "duplicates")
        with self._progress:
            state.frames.add(message.frame)
            self._progress.notify_all()

    def _refused_frame(self, where: SessionKey, exc: WireError) -> None:
        self._count_refused_frame(where)
        raise exc

    def _count_refused_frame(self, where: SessionKey) -> None:
        try:
            state = self._state(where)
        except (WireError, StoreError):
            return  # no session to count it for; the refusal itself says why
        if state is not None:
            with self._progress:
                state.frames_refused += 1
                self._progress.notify_all()

    def _handle_snapshot(self, where: SessionKey, snapshot: ObjectLayerSnapshot) -> None:
        state = self._state(where)
        if state is None or snapshot.sequence <= state.snapshot_stored:
            self.stats.add("duplicates")
            return
        try:
            observations, nodes, edges = snapshot_records(snapshot)
            if not self._ingestor.replace_layers(
                state.id, observations, nodes, edges, snapshot_sequence=snapshot.sequence
            ):
                self.stats.add("duplicates")  # another replica stored this one or a newer one first
                return
            state.snapshot_stored = snapshot.sequence
            self.stats.add("snapshots_stored")
            with self._progress:
                # Only the latest stored layer matters: an older pending run is replaced, not queued.
                self._dirty[state.id] = (where, snapshot.sequence)
        finally:
            with self._progress:
                state.snapshot_handled = max(state.snapshot_handled, snapshot.sequence)
                self._progress.notify_all()

    # ------------------------------------------------------------------------------------- provisional

    def _provisional_loop(self) -> None:
        while True:
            with self._progress:
                while not self._dirty and not self._stopping.is_set():
                    self._progress.wait()
                if self._stopping.is_set():
                    return
                batch, self._dirty = self._dirty, {}
            for session_id, (where, sequence) in batch.items():
                try:
                    self._run_provisional(session_id, where, sequence)
                except Exception:
                    detail = self._internal(f"in the provisional run of {session_id}")
                    self._refuse(
                        self._keys.session(where.map, where.robot, where.session, "objects"),
                        where,
                        ErrorCode.INTERNAL,
                        f"provisional matching failed: {detail}",
                        counted=False,
                    )

    def _run_provisional(self, session_id: uuid.UUID, where: SessionKey, sequence: int) -> None:
        state = self._state(where)
        if state is None:
            return
        with state.lock:
            if state.closed:
                return
            with self._db.begin() as db:
                if sessions.get_session(db, session_id=session_id).status is not SessionStatus.OPEN:
                    return  # another replica applied it meanwhile
            started = time.perf_counter()
            change_set = self._ingestor.provisional(session_id)
        self.stats.add("provisional_runs")
        reply = self._change_set_reply(where, session_id, change_set, final=False, snapshot_sequence=sequence)
        self._put(self._keys.changes(where.map, where.robot, where.session), encode(reply))
        logger.info(
            "provisional change set of %s (snapshot %d) in %.0f ms: %d matched, %d absent, %d new",
            session_id,
            sequence,
            1000 * (time.perf_counter() - started),
            len(change_set.matched),
            len(change_set.absent),
            len(change_set.new),
        )

    def _change_set_reply(
        self,
        where: SessionKey,
        session_id: uuid.UUID,
        change_set: ChangeSet,
        *,
        final: bool,
        snapshot_sequence: int | None = None,
        outcome: IngestOutcome | None = None,
        warnings: Sequence[str] = (),
    ) -> ChangeSetReply:
        applied = None if outcome is None or outcome.result is None else outcome.result.applied
        new_ids = {} if applied is None else dict(applied.object_ids)
        return ChangeSetReply(
            map=where.map,
            robot=where.robot,
            session=where.session,
            session_uuid=session_id,
            final=final,
            applied_now=None if outcome is None else outcome.applied_now,
            sequence=None if applied is None else applied.sequence,
            snapshot_sequence=snapshot_sequence,
            visual_threshold=change_set.visual_threshold,
            matched=[
                MatchedEntry(
                    observation=m.observation_id,
                    object_id=uuid.UUID(m.object_id),
                    travel_distance=m.travel_distance,
                    visual_distance=m.visual_distance,
                )
                for m in change_set.matched
            ],
            absent=[uuid.UUID(a) for a in change_set.absent],
            new=[
                NewEntry(observation=n.observation_id, object_id=new_ids.get(n.observation_id), cluster=n.cluster_key)
                for n in change_set.new
            ],
            unobserved=[uuid.UUID(u) for u in change_set.unobserved],
            total_travel_distance=change_set.total_travel_distance,
            warnings=list(warnings),
        )

    # ------------------------------------------------------------------------------------- end

    def _on_end(self, query: zenoh.Query) -> None:
        with query:
            key = str(query.key_expr)
            where: SessionKey | None = None
            try:
                where = self._keys.parse_session(key)
                self.stats.count("received", "end")
                payload = b"{}" if query.payload is None else query.payload.to_bytes()
                end = decode(SessionEnd, payload)
                self._check_writer(where, end.token)
                reply, events = self._handle_end(where, end)
            except WireError as exc:
                query.reply_err(encode(self._refuse(key, where, exc.code, str(exc))))
                return
            except StoreError as exc:
                query.reply_err(encode(self._refuse(key, where, _store_error_code(exc), str(exc))))
                return
            except Exception:
                # The session stays open: a transient failure (database, model) must not lose it; the robot
                # may end again.
                detail = self._internal(f"applying the session of {key}")
                query.reply_err(encode(self._refuse(key, where, ErrorCode.INTERNAL, detail, counted=False)))
                return
            # Published before replying, so a robot that got its reply knows its change-set subscribers have it.
            self._put(self._keys.changes(where.map, where.robot, where.session), encode(reply))
            if events is not None:
                self._put(self._keys.events(where.map), encode(events))
            query.reply(query.key_expr, encode(reply))

    def _handle_end(self, where: SessionKey, end: SessionEnd) -> tuple[ChangeSetReply, MapEvents | None]:
        name = (where.map, where.robot, where.session)
        state = self._arrived_state(where)
        if state is None:
            with self._states_lock:
                known = self._states[name]
            return self._stored_reply(where, known.id), None
        self._await_progress(state, end, where)
        with state.lock:
            with self._db.begin() as db:
                before = {o.id: o for o in queries.list_objects(db, map_id=state.map_id)}
            outcome = self._ingestor.finish(state.id)
            state.closed = True
            with self._progress:
                self._dirty.pop(state.id, None)
                state.frames.clear()  # only the end barrier needed them
        if outcome.result is None:
            return self._stored_reply(where, state.id), None
        self.stats.add("sessions_applied")
        reply = self._change_set_reply(
            where, state.id, outcome.result.change_set, final=True, outcome=outcome, warnings=list(state.warnings)
        )
        return reply, self._events(where, reply, before)

    def _arrived_state(self, where: SessionKey) -> _SessionState | None:
        """The session's state, waiting for an opening still queued or being stored (see :meth:`_wait_idle`)."""
        refusal: list[WireError] = []

        def arrived() -> bool:
            try:
                found.append(self._state(where))
            except WireError as exc:
                if exc.code is not ErrorCode.UNKNOWN_SESSION:
                    raise
                refusal[:] = [exc]
                return False
            return True

        found: list[_SessionState | None] = []
        if not self._wait_idle(where, arrived, locked=False):
            raise refusal[0]
        return found[0]

    def _await_progress(self, state: _SessionState, end: SessionEnd, where: SessionKey) -> None:
        """Wait until what the robot says it sent has been handled; raise ``incomplete`` when it never comes."""

        def complete() -> bool:
            frames = len(state.frames) + state.frames_refused
            return frames >= end.frame_count and state.snapshot_handled >= end.snapshot_sequence

        if self._wait_idle(where, complete, locked=True):
            return
        raise WireError(
            f"received {len(state.frames)} of {end.frame_count} frames and snapshot {state.snapshot_handled} of "
            f"{end.snapshot_sequence}, and nothing more came within {self._settings.end_wait_s:.0f} s: resend "
            f"them, then end again",
            ErrorCode.INCOMPLETE,
        )

    def _wait_idle(self, where: SessionKey, ready: Callable[[], bool], *, locked: bool) -> bool:
        """Wait until ``ready()``; False once the session has been idle for ``end_wait_s``.

        Idle: none of the session's messages is queued in a lane or being stored. While some are, the wait goes
        on however long they take (a map's first open waits for the embedding model, a busy database is slow):
        they are what the end waits for. ``locked``: ``ready`` reads only memory and may run under the lock
        (else it may query the database, and runs outside it, once per wake-up).
        """
        name = (where.map, where.robot, where.session)
        idle_since = time.monotonic()
        while True:
            if not locked and ready():
                return True
            with self._progress:
                if locked and ready():
                    return True
                now = time.monotonic()
                if self._pending[name] > 0:
                    idle_since = now
                left = self._settings.end_wait_s - (now - idle_since)
                if left <= 0 or self._stopping.is_set():
                    return False
                self._progress.wait(min(left, 0.2))

    def _stored_reply(self, where: SessionKey, session_id: uuid.UUID) -> ChangeSetReply:
        """The final change set of a session applied earlier, rebuilt from its audit record."""
        with self._db.begin() as db:
            info = sessions.get_session(db, session_id=session_id)
            summary = queries.get_change_set(db, session_id=session_id)
            decisions = queries.list_decisions(db, session_id=session_id)
        matched, new, absent, unobserved = [], [], [], []
        for d in decisions:
            if d.kind is DecisionKindDb.MATCHED and d.object_id is not None and d.observation_symbol is not None:
                matched.append(
                    MatchedEntry(
                        observation=d.observation_symbol,
                        object_id=d.object_id,
                        travel_distance=d.travel_distance or 0.0,
                        visual_distance=d.visual_distance,
                    )
                )
            elif d.kind is DecisionKindDb.NEW and d.observation_symbol is not None:
                new.append(NewEntry(observation=d.observation_symbol, object_id=d.object_id))
            elif d.kind is DecisionKindDb.ABSENT and d.object_id is not None:
                absent.append(d.object_id)
            elif d.kind is DecisionKindDb.UNOBSERVED and d.object_id is not None:
                unobserved.append(d.object_id)
        return ChangeSetReply(
            map=where.map,
            robot=where.robot,
            session=where.session,
            session_uuid=session_id,
            final=True,
            applied_now=False,
            sequence=info.sequence,
            visual_threshold=summary.visual_threshold,
            matched=matched,
            absent=absent,
            new=new,
            unobserved=unobserved,
            total_travel_distance=summary.total_travel_distance,
        )

    def _events(self, where: SessionKey, reply: ChangeSetReply, before: dict[uuid.UUID, ObjectInfo]) -> MapEvents:
        """Object events of an applied session, from the map as it was just before and just after it.

        ``before`` is read under the session's lock just before applying; another replica applying a session
        of the same map in between would only make an event's previous position stale, never lose one.
        """
        with self._db.begin() as db:
            map_info = maps.find_map_by_name(db, name=where.map)
            assert map_info is not None  # the session was just applied to it
            after = {o.id: o for o in queries.list_objects(db, map_id=map_info.id)}
        events: list[ObjectEvent] = []
        for m in reply.matched:
            now, was = after.get(m.object_id), before.get(m.object_id)
            kind: Literal["moved", "returned"]
            if now is None:
                continue
            if was is not None and was.state is not ObjectStateDb.PRESENT:
                kind = "returned"
            elif was is not None and math.dist(was.position, now.position) > self._settings.min_move_distance:
                kind = "moved"
            else:
                continue
            events.append(
                ObjectEvent(
                    kind=kind,
                    object_id=m.object_id,
                    semantic_label=now.semantic_label,
                    position=now.position,
                    previous_position=None if was is None else was.position,
                    travel_distance=m.travel_distance,
                )
            )
        for object_id in reply.absent:
            was = before.get(object_id)
            if was is not None:
                events.append(
                    ObjectEvent(
                        kind="absent", object_id=object_id, semantic_label=was.semantic_label, position=was.position
                    )
                )
        for n in reply.new:
            now = None if n.object_id is None else after.get(n.object_id)
            if now is not None:
                events.append(
                    ObjectEvent(kind="new", object_id=now.id, semantic_label=now.semantic_label, position=now.position)
                )
        return MapEvents(
            map=where.map, robot=where.robot, session=where.session, sequence=reply.sequence or 0, events=events
        )

    # ------------------------------------------------------------------------------------- where

    def _on_where(self, query: zenoh.Query) -> None:
        with query:
            key = str(query.key_expr)
            try:
                map_name, object_id = self._keys.parse_where(key)
                self.stats.count("received", "where")
                payload = query.payload.to_bytes() if query.payload is not None else b""
                credentials = decode(Credentials, payload) if payload else Credentials()
                if self._auth is not None:
                    self._auth.reader(credentials.token, map_name=map_name)
                reply = self._where(map_name, where_query(object_id, _query_parameters(query)))
            except WireError as exc:
                query.reply_err(encode(self._refuse(key, None, exc.code, str(exc))))
                return
            except StoreError as exc:
                query.reply_err(encode(self._refuse(key, None, _store_error_code(exc), str(exc))))
                return
            except Exception:
                detail = self._internal(f"answering {key}")
                query.reply_err(encode(self._refuse(key, None, ErrorCode.INTERNAL, detail, counted=False)))
                return
            query.reply(query.key_expr, encode(reply))

    def _where(self, map_name: str, asked: WhereQuery) -> WhereReply:
        with self._db.begin() as db:
            map_info = maps.find_map_by_name(db, name=map_name)
            if map_info is None:
                raise WireError(f"map {map_name!r} does not exist", ErrorCode.NOT_FOUND)
            if asked.object_id is not None:
                found = queries.get_object(db, object_id=asked.object_id)
                if found.map_id != map_info.id:
                    raise WireError(f"object {asked.object_id} is not on map {map_name!r}", ErrorCode.NOT_FOUND)
                objects = [found]
            else:
                states = None if asked.state is None else (ObjectStateDb(asked.state),)
                objects = queries.list_objects(
                    db, map_id=map_info.id, semantic_label=asked.label, states=states, limit=asked.limit
                )
            seen_in: dict[uuid.UUID, Any] = {}
            answers = []
            for obj in objects:
                if obj.last_seen_session_id not in seen_in:
                    seen_in[obj.last_seen_session_id] = sessions.get_session(db, session_id=obj.last_seen_session_id)
                last = seen_in[obj.last_seen_session_id]
                room = queries.find_room(db, object_id=obj.id)
                answers.append(
                    ObjectWhere(
                        object_id=obj.id,
                        semantic_label=obj.semantic_label,
                        state=obj.state.value,
                        position=obj.position,
                        cluster_id=obj.cluster_id,
                        room=None
                        if room is None
                        else RoomRef(symbol=room.symbol, semantic_label=room.semantic_label, position=room.position),
                        last_seen_session=last.external_id,
                        last_seen_robot=last.robot,
                        last_seen_at=last.started_at,
                        sessions_since=max(0, map_info.applied_sessions - (last.sequence or 0)),
                    )
                )
        return WhereReply(map=map_name, objects=answers)


@contextlib.contextmanager
def open_worker(
    settings: ZenohSettings,
    ingestor: Ingestor,
    db: sessionmaker[Session],
    *,
    auth: bool,
    registry: CollectorRegistry | None = None,
) -> Iterator[StreamWorker | None]:
    """The running stream worker for the app's lifespan, or None when zenoh is disabled in the settings.

    With a ``registry``, the worker's counters are on it (``react_stream_*``) while the worker runs.
    """
    if not settings.enabled:
        logger.info("zenoh ingestion disabled")
        yield None
        return
    with StreamWorker(ingestor, db, settings, auth=auth) as worker:
        collector = StreamCollector(worker.stats)
        if registry is not None:
            registry.register(collector)
        try:
            yield worker
        finally:
            if registry is not None:
                registry.unregister(collector)

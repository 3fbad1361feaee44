"""The intake: every put robots make (open, frames, objects), checked at the gate, then stored lane by lane.

- The *gate* (one thread) takes every put on ``{prefix}/*/sessions/*/*/*`` in arrival order and checks only what
  is cheap: the key, the sender's token (from the open message, a frame's header or a snapshot's attachment:
  never from a body of megabytes) and the sizes. A refused put costs no decoding; an admitted one goes to its
  robot's lane (:mod:`service.stream.lanes`, bounded by count and bytes; a full lane refuses with
  ``overloaded``). What waits for the gate is bounded too (:mod:`service.stream.gate`: ``channel_capacity``
  samples and ``gate_bytes`` for everyone, and as much again, ``gate_vouched_*``, only for senders that passed
  the writer check of their session, so a flood with made-up tokens cannot take the robots' room).
  A put counts toward its session's end barrier from the moment it arrives, while it still waits for the gate,
  until it is stored, refused or dropped (:meth:`service.stream.sessions.SessionBoard.arrived`); with auth on,
  only once its token (read on arrival from the attachment, or an open's small body) has passed the writer check
  of that session, so a stranger's puts with made-up tokens never hold a robot's end.
- The *intake* threads (``intake_threads``) drain the lanes, each robot's messages in arrival order: open
  sessions, store frames and object-layer snapshots as they arrive (so a restart loses nothing; an open session
  in the database keeps accepting messages after one), then mark the session for a provisional run. One robot's
  lane is handled by one thread at a time, which keeps its frames ahead of the snapshot that references them
  (zenoh delivers one peer's puts in order); a robot whose messages are slow holds up only its own lane.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass

import zenoh
from pydantic import BaseModel, ConfigDict, ValidationError

from graph_store.errors import StoreError
from graph_store.records import EdgeRecord, FrameRecord, ObservationRecord, SceneNodeRecord, ViewRecord
from react_sg_client.wire import (
    MAX_IMAGE_BYTES,
    MAX_MESSAGE_BYTES,
    MAX_SNAPSHOT_BYTES,
    ErrorCode,
    FrameHeader,
    ObjectLayerSnapshot,
    SessionKey,
    SessionOpen,
    WireError,
    decode,
    decode_credentials,
    decode_frame_header,
    decode_snapshot,
    frame_with_image,
)
from service.stream.context import StreamContext
from service.stream.gate import GateQueue
from service.stream.lanes import Lanes
from service.stream.sessions import Sender, SessionName, sender_of, session_name
from service.stream.threads import lower_receive_priority

logger = logging.getLogger(__name__)

#: The most a message of each part may weigh (payload; a frame's header and a snapshot's credentials travel in
#: the attachment, at most MAX_MESSAGE_BYTES).
_PART_LIMITS = {"open": MAX_MESSAGE_BYTES, "frames": MAX_IMAGE_BYTES, "objects": MAX_SNAPSHOT_BYTES}
_MESSAGE_NAMES = {"open": "SessionOpen", "frames": "FrameMessage", "objects": "ObjectLayerSnapshot"}


@dataclass(frozen=True)
class Admitted:
    """A put the gate let through: its key, its size in bytes, and what the intake does with it."""

    key: str
    where: SessionKey
    size: int
    handle: Callable[[], None]
    #: Who sent it, as the board counted it on arrival.
    sender: Sender = None


#: A put waiting for the gate: its session (None: its key names none), its sender as read on arrival, itself.
_Waiting = tuple[SessionName | None, Sender, zenoh.Sample]


class _Token(BaseModel):
    """Only the ``token`` of a message (what :func:`_arrival_sender` reads; the gate checks the whole message)."""

    model_config = ConfigDict(extra="ignore")

    token: str | None = None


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
            bbox_oriented_size=None if o.bbox is None else o.bbox.oriented_size,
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


def _keyless(part: str) -> tuple[ErrorCode, str] | None:
    """The gate's refusal of a ``part`` put that has no attachment, with auth on (None: it may have none).

    Code and text, not the exception: its traceback would reach the caller's frame, and through it keep the
    sample (100 MB, say) alive until the cyclic garbage collector ran (measured: 2 GB held after a flood).
    """
    try:
        if part == "objects":
            decode_credentials(None, _MESSAGE_NAMES[part])
        elif part == "frames":
            decode_frame_header(None)
    except WireError as exc:
        return exc.code, str(exc)
    return None


def _arrival_sender(part: str, sample: zenoh.Sample) -> Sender:
    """The sender a put claims to be, read in zenoh's callback: only from what is small (the attachment of a frame
    or snapshot, the body of an open), None when that is missing, too large or unreadable (the gate refuses it).

    Nothing here is trusted: the board counts the put for its end only once the gate has vouched for its sender.
    No exception leaves this function (its traceback would keep the sample alive, see ``_keyless``).

    An open's token is in its body (at most MAX_MESSAGE_BYTES), so that body is parsed here, in zenoh's callback,
    and not on the gate's thread: the put must carry its sender from its arrival, both to hold its end while it
    waits for the gate and to keep its place ahead of the same sender's later puts, which may go to the gate's
    vouched room (:mod:`service.stream.gate`). Moving the parse off the callback would need the open's token in a
    small attachment, as frames and snapshots carry theirs: a change of the wire format and of every client.
    """
    data = sample.payload if part == "open" else sample.attachment
    if data is None or len(data) > MAX_MESSAGE_BYTES:
        return None
    try:
        return sender_of(_Token.model_validate_json(data.to_bytes()).token)
    except ValidationError:
        return None


def _sample_size(sample: zenoh.Sample) -> int:
    return len(sample.payload) + (0 if sample.attachment is None else len(sample.attachment))


class Intake:
    """The gate and the lanes behind it; :meth:`arrive` is the subscriber's callback."""

    def __init__(self, context: StreamContext) -> None:
        self._context = context
        self._gate = self._new_gate()
        self._lanes = self._new_lanes()

    def _new_gate(self) -> GateQueue[tuple[SessionName | None, Sender], _Waiting]:
        settings = self._context.settings
        return GateQueue(
            max_messages=settings.channel_capacity,
            max_bytes=settings.gate_bytes,
            vouched_messages=settings.gate_vouched_messages,
            vouched_bytes=settings.gate_vouched_bytes,
        )

    def _new_lanes(self) -> Lanes[tuple[str, str], Admitted]:
        settings = self._context.settings
        return Lanes(
            max_messages=settings.robot_queue_messages,
            max_bytes=settings.robot_queue_bytes,
            total_bytes=settings.queue_bytes,
        )

    def reopen(self) -> None:
        """Fresh, empty queues for a (re)started worker."""
        self._gate, self._lanes = self._new_gate(), self._new_lanes()

    def close(self) -> None:
        """Take nothing more; the threads end once they have stored what was admitted."""
        self._gate.close()
        self._lanes.close()

    def queued(self) -> tuple[int, int]:
        """Messages and bytes waiting in the robots' lanes."""
        return self._lanes.queued()

    # ----------------------------------------------------------------------------------------- the gate

    def arrive(self, sample: zenoh.Sample) -> None:
        """zenoh's callback for every inbound put: queue it for the gate, or drop it when the gate is full.

        A callback, not a FifoChannel: it only measures the sample and queues it (never blocks, never calls
        zenoh), so what waits for the gate is bounded in bytes as well as in count. The put counts toward its
        session's end barrier from here on (an end must not answer ``incomplete`` while it waits for the gate);
        the gate settles it unless it reaches a lane, whose intake thread then does.

        With auth on, a frame or snapshot without an attachment carries no token, so it is refused here, before
        it takes room in the gate: a keyless flood of 100 MB snapshots must not crowd the robots' puts out of it.
        """
        context, key = self._context, str(sample.key_expr)
        try:
            where: SessionKey | None = context.keys.parse_session(key)
        except WireError:
            where = None  # the gate refuses it; no session waits for it
        if where is not None and sample.attachment is None and context.auth is not None:
            keyless = _keyless(where.part)
            if keyless is not None:
                # Only logged and counted, as the gate would (a refusal of a sender not known is not published).
                context.stats.count("received", where.part)
                context.refuse(key, where, *keyless, publish=False)
                return
        name = None if where is None else session_name(where)
        sender: Sender = None
        vouched = False
        if name is not None:
            if where is not None and context.auth is not None:
                sender = _arrival_sender(where.part, sample)
                vouched = sender is not None and context.board.vouched(name, sender)
            context.board.arrived(name, sender)
        full = self._gate.offer((name, sender), (name, sender, sample), _sample_size(sample), vouched=vouched)
        if full is not None:
            if name is not None:
                context.board.settle(name, sender)
            # Only logged and counted: a callback must not publish. A robot whose message this was learns it from
            # its end (incomplete), and resends.
            context.stats.count("refused", ErrorCode.OVERLOADED)
            logger.warning("dropped %s before the gate: %s", key, full)

    def gate_loop(self) -> None:
        """The gate thread: admit or refuse every put, in arrival order, until the gate closes.

        With its first put it lowers the priority of zenoh's receive threads (they exist once a peer has sent
        something; :mod:`service.stream.threads`).
        """
        lowered = False
        while (taken := self._gate.take()) is not None:
            if not lowered:
                lowered = True
                lower_receive_priority(self._context.settings.receive_nice)
            (name, sender, sample), size, from_vouched = taken
            queued = False
            try:
                queued = self._admit(sample, sender)
            except Exception:
                self._context.internal("at the gate")  # the last line that keeps the gate alive
            finally:
                self._gate.done(size, from_vouched=from_vouched)
                if name is not None and not queued:
                    self._context.board.settle(name, sender)

    def _admit(self, sample: zenoh.Sample, sender: Sender) -> bool:
        """Check a put's key, sender and size without decoding its body, then queue it on its robot's lane.

        True: queued (the intake thread that handles it settles it on the board); False: refused or dropped.
        """
        context = self._context
        key = str(sample.key_expr)
        where: SessionKey | None = None
        try:
            where = context.keys.parse_session(key)
            context.stats.count("received", where.part)
            admitted = self._screen(where, sample, sender)
        except WireError as exc:
            # With auth on, what the gate refuses has no known sender (its token is missing, wrong, or in a body
            # that does not parse): it is only logged and counted. Published without blocking: the gate must not
            # wait on anybody's subscriber.
            publish = context.auth is None
            context.refuse(key, where, exc.code, str(exc), publish=publish, congestion=zenoh.CongestionControl.DROP)
            return False
        full = self._lanes.offer((where.map, where.robot), admitted, admitted.size)
        if full is None:
            return True
        detail = f"dropped, not stored: {full}; send it again (an end answers incomplete until it is stored)"
        context.refuse(key, where, ErrorCode.OVERLOADED, detail, congestion=zenoh.CongestionControl.DROP)
        return False

    def _screen(self, where: SessionKey, sample: zenoh.Sample, sender: Sender) -> Admitted:
        """What the intake will do with an admitted put; raises WireError for a refusal (nothing decoded).

        ``sender``: as counted on arrival; the put carries it on to the lane that settles it.
        """
        key = str(sample.key_expr)
        if where.part == "end":
            raise WireError("end of session is a query (get) answered with the change set, not a put")
        limit, what = _PART_LIMITS[where.part], _MESSAGE_NAMES[where.part]
        if sample.attachment is not None and len(sample.attachment) > MAX_MESSAGE_BYTES:
            raise WireError(
                f"{what}: attachment of {len(sample.attachment)} bytes exceeds the limit of {MAX_MESSAGE_BYTES}"
            )
        attachment = None if sample.attachment is None else sample.attachment.to_bytes()
        size = _sample_size(sample)
        if where.part == "open":
            # The only message whose token is in its body: small (MAX_MESSAGE_BYTES), so it is decoded here.
            if len(sample.payload) > limit:
                raise WireError(f"{what}: payload of {len(sample.payload)} bytes exceeds the limit of {limit}")
            message = decode(SessionOpen, sample.payload.to_bytes(), limit=limit)
            self._check_open(where, message)
            return Admitted(key, where, size, lambda: self._handle_open(where, message), sender)
        if where.part == "frames":
            return self._screen_frame(key, where, sample, attachment, size, sender)
        if self._context.auth is not None:
            self._check_writer(where, decode_credentials(attachment, what).token)
        if len(sample.payload) > limit:
            raise WireError(f"{what}: payload of {len(sample.payload)} bytes exceeds the limit of {limit}")
        payload = sample.payload
        return Admitted(
            key, where, size, lambda: self._handle_snapshot(where, decode_snapshot(payload.to_bytes())), sender
        )

    def _check_writer(self, where: SessionKey, token: str | None) -> None:
        """The writer check of the gate; a token that passes is vouched for on the session's end barrier.

        One that fails is no longer vouched for (its key was revoked or has expired since it passed, say): its puts
        stop holding the session's end, and wait for the gate in the general room again.
        """
        try:
            self._context.check_writer(where, token)
        except WireError:
            self._context.board.unvouch(session_name(where), sender_of(token))
            raise
        if self._context.auth is not None:
            self._context.board.vouch(session_name(where), sender_of(token))

    def _screen_frame(
        self,
        key: str,
        where: SessionKey,
        sample: zenoh.Sample,
        attachment: bytes | None,
        size: int,
        sender: Sender,
    ) -> Admitted:
        try:
            header = decode_frame_header(attachment)
        except WireError as exc:
            if self._context.auth is not None:
                raise  # an unreadable header has no token: a stranger's garbage must not touch the barrier
            # Without auth the bad frame is the robot's own: it counts toward its end barrier.
            bad_header = exc
            return Admitted(key, where, 0, lambda: self._refused_frame(where, bad_header), sender)
        self._check_writer(where, header.token)
        if len(sample.payload) > MAX_IMAGE_BYTES:
            # The robot's own frame (its token passed): it counts toward its end barrier, its bytes are not kept.
            too_big = WireError(
                f"FrameMessage.image: {len(sample.payload)} bytes exceeds the limit of {MAX_IMAGE_BYTES}"
            )
            return Admitted(key, where, 0, lambda: self._refused_frame(where, too_big), sender)
        payload = sample.payload
        return Admitted(key, where, size, lambda: self._handle_frame(where, header, payload), sender)

    def _check_open(self, where: SessionKey, message: SessionOpen) -> None:
        for field_name, in_key in (("map", where.map), ("robot", where.robot), ("session", where.session)):
            if getattr(message, field_name) != in_key:
                raise WireError(
                    f"SessionOpen.{field_name}: {getattr(message, field_name)!r} differs from the key's {in_key!r}"
                )
        self._check_writer(where, message.token)

    # ----------------------------------------------------------------------------------------- the lanes

    def intake_loop(self) -> None:
        """An intake thread: handle admitted messages, lane by lane, until the lanes close."""
        context = self._context
        while (taken := self._lanes.take()) is not None:
            lane, admitted, size = taken
            try:
                admitted.handle()
            except Exception:
                context.refuse_exception(admitted.key, admitted.where, f"storing {admitted.key}")
            finally:
                self._lanes.done(lane, size)
                context.board.settle(session_name(admitted.where), admitted.sender)

    def _handle_open(self, where: SessionKey, message: SessionOpen) -> None:
        state = self._context.board.state(where, open_message=message)
        self._context.board.notify()
        if state is None:
            self._context.stats.add("duplicates")
            logger.info("open of %s/%s/%s: already applied, nothing to do", where.map, where.robot, where.session)
        else:
            logger.info("session %s/%s/%s open as %s", where.map, where.robot, where.session, state.id)

    def _handle_frame(self, where: SessionKey, header: FrameHeader, payload: zenoh.ZBytes) -> None:
        board = self._context.board
        state = board.state(where)
        if state is None:
            self._context.stats.add("duplicates")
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
        stored = self._context.ingestor.add_frames(state.id, [record])
        self._context.stats.add("frames_stored" if stored else "duplicates")
        with board.progress:
            state.frames.add(message.frame)
            board.progress.notify_all()

    def _refused_frame(self, where: SessionKey, exc: WireError) -> None:
        self._count_refused_frame(where)
        raise exc

    def _count_refused_frame(self, where: SessionKey) -> None:
        board = self._context.board
        try:
            state = board.state(where)
        except (WireError, StoreError):
            return  # no session to count it for; the refusal itself says why
        if state is not None:
            with board.progress:
                state.frames_refused += 1
                board.progress.notify_all()

    def _handle_snapshot(self, where: SessionKey, snapshot: ObjectLayerSnapshot) -> None:
        context, board = self._context, self._context.board
        state = board.state(where)
        if state is None or snapshot.sequence <= state.snapshot_stored:
            context.stats.add("duplicates")
            return
        try:
            observations, nodes, edges = snapshot_records(snapshot)
            if not context.ingestor.replace_layers(
                state.id, observations, nodes, edges, snapshot_sequence=snapshot.sequence
            ):
                context.stats.add("duplicates")  # another replica stored this one or a newer one first
                return
            state.snapshot_stored = snapshot.sequence
            context.stats.add("snapshots_stored")
            with board.progress:
                # Only the latest stored layer matters: an older pending run is replaced, not queued.
                board.dirty[state.id] = (where, snapshot.sequence)
        finally:
            with board.progress:
                state.snapshot_handled = max(state.snapshot_handled, snapshot.sequence)
                board.progress.notify_all()

"""The robot side of the zenoh wire: stream a session to the service and get its change set back.

::

    with RobotPublisher(zenoh_config(connect=["tcp/service-host:7447"]), token=robot_key) as robot:
        result = robot.publish(session_data)          # frames as captured, snapshots as the graph grows
        result.final.matched, result.final.new, ...   # the applied change set

``publish`` sends what a live robot sends, in the order it would: the opening message, each frame as it is
captured, after every ``snapshot_every`` frames the object layer seen so far (objects with their views up to
that frame), the whole layer after the last frame, then the end-of-session query, whose reply is the final
change set. Every message carries ``token`` (a robot key of this robot, or an admin key; None when the
service runs without auth). Every put uses ``CongestionControl.BLOCK``. Provisional change sets (and refusals
of puts) that the service publishes meanwhile are collected by a thread draining a ``FifoChannel``.
"""

from __future__ import annotations

import contextlib
import logging
import queue
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import zenoh

from clients.errors import ClientError
from clients.session import SessionData
from clients.wire import (
    ChangeSetReply,
    ErrorCode,
    ErrorReply,
    Keys,
    SessionEnd,
    SessionParameters,
    WireError,
    decode_session_reply,
    encode,
    encode_frame,
    frame_message,
    object_layer_snapshot,
    session_open,
)
from clients.zenoh_session import ZenohSessionOwner

logger = logging.getLogger(__name__)


class PublishError(ClientError):
    """The service refused or never answered; ``reply`` is its error reply when it sent one."""

    def __init__(self, message: str, reply: ErrorReply | None = None) -> None:
        super().__init__(message)
        self.reply = reply


@dataclass(frozen=True)
class PublishResult:
    """The final change set, and what the service published on the session's change-set key on the way."""

    final: ChangeSetReply
    provisional: tuple[ChangeSetReply, ...] = ()
    refusals: tuple[ErrorReply, ...] = ()


@dataclass
class _Collected:
    replies: queue.Queue[ChangeSetReply | ErrorReply] = field(default_factory=queue.Queue)

    def drain(self) -> tuple[list[ChangeSetReply], list[ErrorReply]]:
        changes: list[ChangeSetReply] = []
        errors: list[ErrorReply] = []
        while True:
            try:
                item = self.replies.get_nowait()
            except queue.Empty:
                return changes, errors
            if isinstance(item, ErrorReply):
                errors.append(item)
            else:
                changes.append(item)


def _wait_until(condition: Callable[[], bool], timeout_s: float, interval_s: float = 0.01) -> bool:
    """Poll ``condition`` until it holds or the deadline passes (zenoh has no blocking matching wait)."""
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() >= deadline:
            return False
        time.sleep(interval_s)
    return True


def matching(publisher: zenoh.Publisher) -> bool:
    """Whether a subscriber matches ``publisher``.

    The zenoh 1.x stubs type ``matching_status`` as ``bool``, but at run time it is a ``MatchingStatus``
    object, which is always truthy; read its ``matching`` flag.
    """
    status: object = publisher.matching_status
    return bool(getattr(status, "matching", status))


class RobotPublisher(ZenohSessionOwner):
    """A robot's zenoh session toward the service; use as a context manager."""

    def __init__(
        self,
        config: zenoh.Config,
        *,
        prefix: str = "react",
        token: str | None = None,
        snapshot_every: int = 5,
        match_timeout_s: float = 10.0,
        end_timeout_s: float = 120.0,
    ) -> None:
        if snapshot_every < 1:
            raise ValueError(f"snapshot_every must be >= 1, got {snapshot_every}")
        super().__init__(config)
        self._keys = Keys(prefix)
        self._token = token
        self._snapshot_every = snapshot_every
        self._match_timeout_s = match_timeout_s
        self._end_timeout_s = end_timeout_s

    def publish(self, data: SessionData, *, parameters: SessionParameters | None = None) -> PublishResult:
        """Stream a whole session as a live robot would and return its applied change set.

        Raises :class:`PublishError` when no service listens, the service refuses the end, or no reply comes
        within ``end_timeout_s``. Safe to call again for the same session: the service treats every message
        idempotently and answers a repeated end with the stored change set.
        """
        session = self.session
        names = (data.map_name, data.robot, data.session_id)
        collected = _Collected()
        with contextlib.ExitStack() as stack:
            changes = session.declare_subscriber(self._keys.changes(*names), zenoh.handlers.FifoChannel(256))
            collector = threading.Thread(target=self._collect, args=(changes.handler, collected), daemon=True)
            collector.start()
            # Unwound last to first: publishers, then the subscriber (which ends the collector), then the join.
            stack.callback(collector.join, 5.0)
            stack.enter_context(changes)
            publishers = {
                part: stack.enter_context(
                    session.declare_publisher(
                        self._keys.session(*names, part), congestion_control=zenoh.CongestionControl.BLOCK
                    )
                )
                for part in ("open", "frames", "objects")
            }
            # A put made before the service's subscription reached us would be dropped: wait for it.
            if not _wait_until(lambda: all(matching(p) for p in publishers.values()), self._match_timeout_s):
                raise PublishError(
                    f"no service subscribes to {self._keys.session(*names, 'open')} "
                    f"(waited {self._match_timeout_s:.0f} s): is it running and reachable?"
                )
            sequence = self._stream(data, parameters, publishers)
            end = SessionEnd(frame_count=len(data.frames), snapshot_sequence=sequence, token=self._token)
            try:
                final = self._end(names, end)
            except PublishError as exc:
                if exc.reply is None or exc.reply.code is not ErrorCode.INCOMPLETE:
                    raise
                # Something was lost (or the service restarted mid-session): resend it all, once.
                logger.warning("service reports an incomplete session (%s); resending it", exc.reply.detail)
                sequence = self._stream(data, parameters, publishers, first_sequence=sequence + 1)
                end = SessionEnd(frame_count=len(data.frames), snapshot_sequence=sequence, token=self._token)
                final = self._end(names, end)
        provisional, refusals = collected.drain()
        return PublishResult(
            final=final, provisional=tuple(p for p in provisional if not p.final), refusals=tuple(refusals)
        )

    def _stream(
        self,
        data: SessionData,
        parameters: SessionParameters | None,
        publishers: dict[str, zenoh.Publisher],
        *,
        first_sequence: int = 1,
    ) -> int:
        """Send open, frames and snapshots; returns the sequence number of the last snapshot."""
        token = self._token
        publishers["open"].put(encode(session_open(data, parameters=parameters, token=token)))
        sequence = first_sequence - 1
        for index, frame in enumerate(data.frames, start=1):
            payload, header = encode_frame(frame_message(frame, token=token))
            publishers["frames"].put(payload, attachment=header)
            if index % self._snapshot_every == 0 and index < len(data.frames):
                sequence += 1
                snapshot = object_layer_snapshot(data, sequence=sequence, up_to_frame=frame.id, token=token)
                publishers["objects"].put(encode(snapshot))
        sequence += 1
        publishers["objects"].put(encode(object_layer_snapshot(data, sequence=sequence, token=token)))
        return sequence

    def _end(self, names: tuple[str, str, str], end: SessionEnd) -> ChangeSetReply:
        key = self._keys.session(*names, "end")
        replies = self.session.get(key, payload=encode(end), timeout=self._end_timeout_s)
        for reply in replies:
            if reply.ok is not None:
                answer = decode_session_reply(reply.ok.payload.to_bytes())
            else:
                assert reply.err is not None  # a reply is either ok or an error
                answer = decode_session_reply(reply.err.payload.to_bytes())
            if isinstance(answer, ErrorReply):
                raise PublishError(f"the service refused the end of {key}: {answer.code}: {answer.detail}", answer)
            return answer
        raise PublishError(f"no service answered {key} (waited up to {self._end_timeout_s:.0f} s)")

    @staticmethod
    def _collect(handler: zenoh.Handler[zenoh.Sample], into: _Collected) -> None:
        while True:
            try:
                sample = handler.recv()
            except zenoh.ZError:
                return  # undeclared
            try:
                into.replies.put(decode_session_reply(sample.payload.to_bytes()))
            except WireError as exc:
                logger.warning("ignoring a malformed message on the change-set key: %s", exc)


def publish_sessions(
    config: zenoh.Config,
    sessions: Sequence[SessionData],
    *,
    prefix: str = "react",
    token: str | None = None,
    snapshot_every: int = 5,
    parameters: SessionParameters | None = None,
    end_timeout_s: float = 120.0,
) -> list[PublishResult]:
    """Stream sessions one after another through one zenoh session (the typed main of ``--stream``)."""
    results = []
    with RobotPublisher(
        config, prefix=prefix, token=token, snapshot_every=snapshot_every, end_timeout_s=end_timeout_s
    ) as robot:
        for data in sessions:
            started = time.perf_counter()
            results.append(robot.publish(data, parameters=parameters))
            logger.info("streamed %s in %.1f s", data.session_id, time.perf_counter() - started)
    return results

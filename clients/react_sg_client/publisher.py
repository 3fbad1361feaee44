"""The robot side of the zenoh wire: stream a session to the service and get its change set back.

::

    config = zenoh_config(connect=["tcp/service-host:7447"], user="spot", password=zenoh_password)
    with RobotPublisher(config, token=robot_key) as robot:
        result = robot.publish(session_data)          # frames as captured, snapshots as the graph grows
        result.final.matched, result.final.new, ...   # the applied change set

``publish`` sends what a live robot sends, in the order it would: the opening message, each frame as it is
captured, after every ``snapshot_every`` frames the object layer seen so far (objects with their views up to
that frame), the whole layer after the last frame, then the end-of-session query, whose reply is the final
change set. Every message carries ``token`` (a robot key of this robot, or an admin key; None when the
service runs without auth); the zenoh login (``user`` / ``password``, where the deployment requires one,
docs/wire.md) is part of the config. Every put uses ``CongestionControl.BLOCK``. Provisional change sets (and
refusals of puts) that the service publishes meanwhile are collected by a thread draining a ``FifoChannel``.

A robot whose key the service refuses learns it before it streams anything: the service does not answer a put
it refuses for want of a valid key (its sender is unknown), so the publisher first asks the map's where-is
queryable once with the same token, which answers ``unauthorized`` (a missing, unknown, revoked or expired
key) or ``forbidden`` (a key of another map) before anything is sent. A key that may read the map but not
write this robot's sessions (a reader key, another robot's key) is still only refused at the end.

The end reply is the only acknowledgement, so the publisher rides out a service restart (a crash, a deploy)
until it gets one: an end nobody answered is sent again once the service is back, and an end answered
``incomplete`` or ``unknown_session`` (puts sent while the service was down go nowhere) makes it resend the
session first.
"""

from __future__ import annotations

import contextlib
import logging
import queue
import threading
import time
import uuid
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from react_sg_client.errors import ClientError
from react_sg_client.extras import require_zenoh
from react_sg_client.session import SessionData
from react_sg_client.wire import (
    ChangeSetReply,
    Credentials,
    ErrorCode,
    ErrorReply,
    Keys,
    SessionEnd,
    SessionParameters,
    WireError,
    decode,
    decode_session_reply,
    encode,
    encode_frame,
    encode_snapshot,
    frame_message,
    object_layer_snapshot,
    session_open,
)
from react_sg_client.zenoh_session import ZenohSessionOwner

if TYPE_CHECKING:
    import zenoh

logger = logging.getLogger(__name__)

#: End replies that mean the service lacks messages the robot sent (lost in a restart, say): resend them.
_LOST = frozenset({ErrorCode.INCOMPLETE, ErrorCode.UNKNOWN_SESSION})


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


def matching(entity: zenoh.Publisher | zenoh.Querier) -> bool:
    """Whether a subscriber matches ``entity`` (a publisher), or a queryable (a querier).

    The zenoh 1.x stubs type ``matching_status`` as ``bool``, but at run time it is a ``MatchingStatus``
    object, which is always truthy; read its ``matching`` flag.
    """
    status: object = entity.matching_status
    return bool(getattr(status, "matching", status))


class _Presence:
    """Whether the service that answers a session's end went away, from its querier's matching listener."""

    def __init__(self, listener: zenoh.MatchingListener[zenoh.Handler[zenoh.MatchingStatus]]) -> None:
        self._listener = listener
        #: Set by every outage seen; the caller clears it.
        self.lost = False

    def went_away(self) -> bool:
        """Whether a notification since the last call said "no match" (drains the listener's channel)."""
        went = False
        while (status := self._listener.handler.try_recv()) is not None:
            went = went or not status.matching
        self.lost = self.lost or went
        return went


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

        Raises :class:`PublishError` when no service listens within ``match_timeout_s``, the service refuses
        the end, or no change set comes within ``end_timeout_s`` of the first end (retries included). Safe to
        call again for the same session: the service treats every message idempotently and answers a
        repeated end with the stored change set.
        """
        require_zenoh("the robot publisher")
        import zenoh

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
            # Only for its matching status: whether a service answers this session's end right now.
            ender = stack.enter_context(session.declare_querier(self._keys.session(*names, "end")))
            presence = _Presence(stack.enter_context(ender.declare_matching_listener(zenoh.handlers.FifoChannel(64))))
            # A put made before the service's subscription reached us would be dropped: wait for it.
            if not _wait_until(lambda: self._service_up(publishers, ender), self._match_timeout_s):
                raise PublishError(
                    f"no service subscribes to {self._keys.session(*names, 'open')} "
                    f"(waited {self._match_timeout_s:.0f} s): is it running and reachable?"
                )
            presence.went_away()
            presence.lost = False  # the matching status so far is no outage of this session
            self._check_token(data.map_name)
            sequence = self._stream(data, parameters, publishers)
            final = self._finish(data, parameters, publishers, ender, presence, sequence)
        provisional, refusals = collected.drain()
        return PublishResult(
            final=final, provisional=tuple(p for p in provisional if not p.final), refusals=tuple(refusals)
        )

    @staticmethod
    def _service_up(publishers: dict[str, zenoh.Publisher], ender: zenoh.Querier) -> bool:
        return matching(ender) and all(matching(p) for p in publishers.values())

    def _check_token(self, map_name: str) -> None:
        """Raise PublishError when the service refuses this token on ``map_name`` (one where-is query).

        Any other answer (the map or object not found, or no answer within ``match_timeout_s`` from a service
        without a where-is queryable) lets the session go on: the end's reply has the last word.
        """
        key = self._keys.where(map_name, uuid.UUID(int=0))
        for reply in self.session.get(
            key, payload=encode(Credentials(token=self._token)), timeout=self._match_timeout_s
        ):
            if reply.err is None:
                return
            try:
                answer = decode(ErrorReply, reply.err.payload.to_bytes())
            except WireError:
                return
            if answer.code in (ErrorCode.UNAUTHORIZED, ErrorCode.FORBIDDEN):
                raise PublishError(
                    f"the service refused this robot's key for map {map_name!r}: {answer.code}: {answer.detail}",
                    answer,
                )
            return

    def _finish(
        self,
        data: SessionData,
        parameters: SessionParameters | None,
        publishers: dict[str, zenoh.Publisher],
        ender: zenoh.Querier,
        presence: _Presence,
        sequence: int,
    ) -> ChangeSetReply:
        """End the session until the service answers with its change set, within ``end_timeout_s``.

        No reply (the service is down, or went away while answering): wait until it is back, end again; the
        service applies a session once and answers a repeated end with the stored change set. ``incomplete`` or
        ``unknown_session`` (messages, even the opening, were lost): resend the session, end again. A resend
        answered so again with no outage in between means the service refuses part of it, so that raises
        instead of resending forever.
        """
        key = str(ender.key_expr)
        deadline = time.monotonic() + self._end_timeout_s
        may_resend = True
        while True:
            end = SessionEnd(frame_count=len(data.frames), snapshot_sequence=sequence, token=self._token)
            answer = self._end(key, end, deadline - time.monotonic(), presence)
            if presence.lost:
                may_resend, presence.lost = True, False
            if isinstance(answer, ChangeSetReply):
                return answer
            if answer is None:
                left = deadline - time.monotonic()
                if left <= 0 or not _wait_until(lambda: self._service_up(publishers, ender), left, 0.05):
                    raise PublishError(f"no service answered {key} (waited up to {self._end_timeout_s:.0f} s)")
                logger.warning("no service answered %s; it is back, ending again", key)
                continue
            if answer.code not in _LOST or not may_resend:
                raise PublishError(f"the service refused the end of {key}: {answer.code}: {answer.detail}", answer)
            logger.warning("the service lacks part of the session (%s: %s); resending it", answer.code, answer.detail)
            sequence = self._stream(data, parameters, publishers, first_sequence=sequence + 1)
            may_resend = False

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
                body, credentials = encode_snapshot(snapshot)
                publishers["objects"].put(body, attachment=credentials)
        sequence += 1
        body, credentials = encode_snapshot(object_layer_snapshot(data, sequence=sequence, token=token))
        publishers["objects"].put(body, attachment=credentials)
        return sequence

    def _end(
        self, key: str, end: SessionEnd, timeout_s: float, presence: _Presence
    ) -> ChangeSetReply | ErrorReply | None:
        """The service's answer to one end query; None when no reply came (no service, or it went away).

        The replies are polled rather than awaited: a query sent just as the service died (its matching status
        not yet updated) may never be finalised by zenoh, so the query is cancelled once the service is seen
        going away, instead of waiting out its whole timeout.
        """
        if timeout_s <= 0:
            return None
        import zenoh  # loaded already: the session is open

        presence.went_away()  # what it said before this query concerns earlier ones
        cancel = zenoh.CancellationToken()
        replies = self.session.get(key, payload=encode(end), timeout=timeout_s, cancellation_token=cancel)
        while True:
            try:
                reply = replies.try_recv()
            except zenoh.ZError:
                return None  # finalised without a reply
            if reply is not None:
                sample = reply.ok if reply.ok is not None else reply.err
                assert sample is not None  # a reply is either ok or an error
                return decode_session_reply(sample.payload.to_bytes())
            if presence.went_away():
                cancel.cancel()  # type: ignore[no-untyped-call]  # the zenoh stub leaves out its "-> None"
                return None
            time.sleep(0.01)

    @staticmethod
    def _collect(handler: zenoh.Handler[zenoh.Sample], into: _Collected) -> None:
        import zenoh  # loaded already: the session is open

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

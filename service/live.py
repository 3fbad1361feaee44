"""The live feed of each map: what the viewer's event stream (``GET /maps/{map}/events``) sends while robots stream.

Two sources feed one :class:`MapFeed`:

- the zenoh worker's own publications, heard back through a subscriber on its session (:func:`relay`): the
  provisional and final change sets of ``{prefix}/{map}/changes/{robot}/{session}`` and the object events of
  ``{prefix}/{map}/events``. Listening on zenoh rather than inside the worker also hears what other replicas
  of the service publish for the same map;
- whole-session uploads over HTTP (``POST /maps/{map}/sessions``), which call :meth:`MapFeed.publish` once the
  session is applied.

The feed only carries summaries: a subscriber that wants the objects reads them through the HTTP API, so the
stream and the API can never disagree.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import threading
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import zenoh

from react_sg_client.wire import ChangeSetReply, Keys, MapEvents, WireError, decode, decode_session_reply

logger = logging.getLogger(__name__)

#: Messages waiting for one slow subscriber; past that it gets one ``resync`` instead (reload everything).
QUEUE_SIZE = 64


@dataclass(frozen=True)
class FeedMessage:
    """One server-sent event: its ``event`` name and its JSON ``data``."""

    event: str
    data: dict[str, Any]

    def encode(self) -> bytes:
        """The message in the ``text/event-stream`` format (one ``data`` line: the JSON has no newlines)."""
        return f"event: {self.event}\ndata: {json.dumps(self.data, separators=(',', ':'))}\n\n".encode()


@dataclass(eq=False)
class _Subscriber:
    loop: asyncio.AbstractEventLoop
    queue: asyncio.Queue[FeedMessage] = field(default_factory=lambda: asyncio.Queue(QUEUE_SIZE))
    overflowed: bool = False

    def offer(self, message: FeedMessage) -> None:
        """Runs on the subscriber's event loop."""
        if self.overflowed:
            return
        if self.queue.qsize() >= QUEUE_SIZE - 1:
            # Too far behind to be worth catching up message by message: tell it to reload, drop the rest.
            self.overflowed = True
            message = FeedMessage("resync", {"reason": f"more than {QUEUE_SIZE} messages were waiting"})
        self.queue.put_nowait(message)


class MapFeed:
    """Fan-out of each map's change summaries to the event streams subscribed to it (thread-safe publish)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._subscribers: dict[str, set[_Subscriber]] = {}

    @contextlib.contextmanager
    def subscribe(self, map_name: str) -> Iterator[asyncio.Queue[FeedMessage]]:
        """A queue of the map's messages for the ``with`` block; call from the event loop that reads it."""
        subscriber = _Subscriber(asyncio.get_running_loop())
        with self._lock:
            self._subscribers.setdefault(map_name, set()).add(subscriber)
        try:
            yield subscriber.queue
        finally:
            with self._lock:
                subscribers = self._subscribers.get(map_name, set())
                subscribers.discard(subscriber)
                if not subscribers:
                    self._subscribers.pop(map_name, None)

    def subscribers(self, map_name: str) -> int:
        """How many streams listen to the map now."""
        with self._lock:
            return len(self._subscribers.get(map_name, ()))

    def publish(self, map_name: str, message: FeedMessage) -> None:
        """Queue ``message`` for every subscriber of the map; never blocks (callable from any thread)."""
        with self._lock:
            subscribers = list(self._subscribers.get(map_name, ()))
        for subscriber in subscribers:
            with contextlib.suppress(RuntimeError):  # its loop closed: the stream is ending
                subscriber.loop.call_soon_threadsafe(subscriber.offer, message)


def change_set_message(reply: ChangeSetReply) -> FeedMessage:
    """The summary of a provisional or final change set (``changes``)."""
    change_set = reply.change_set
    return FeedMessage(
        "changes",
        {
            "robot": reply.robot,
            "session": reply.session,
            "session_id": str(change_set.session_id),
            "final": reply.final,
            "sequence": change_set.sequence,
            "snapshot_sequence": reply.snapshot_sequence,
            "matched": len(change_set.matched),
            "new": len(change_set.new),
            "absent": len(change_set.absent),
            "unobserved": len(change_set.unobserved),
            "total_travel_distance": change_set.total_travel_distance,
        },
    )


def events_message(events: MapEvents) -> FeedMessage:
    """The object events of an applied session (``events``), as the zenoh key carries them."""
    return FeedMessage("events", json.loads(events.model_dump_json(exclude={"schema_version", "map"})))


def applied_message(*, session_id: str, robot: str, sequence: int | None, counts: dict[str, int]) -> FeedMessage:
    """A session applied by an HTTP upload (``applied``)."""
    return FeedMessage("applied", {"session_id": session_id, "robot": robot, "sequence": sequence, **counts})


def _map_of(keys: Keys, key: str) -> str | None:
    head = keys.prefix + "/"
    return key[len(head) :].split("/", 1)[0] if key.startswith(head) else None


@contextlib.contextmanager
def relay(session: zenoh.Session, keys: Keys, feed: MapFeed) -> Iterator[None]:
    """Feed ``feed`` from the change-set and event keys of every map while the block runs."""

    # Callbacks, not FifoChannels: each only decodes a small JSON message and hands it to event loops with
    # call_soon_threadsafe (never blocks, never calls zenoh), as the worker's own inbound callback does.
    def on_changes(sample: zenoh.Sample) -> None:
        map_name = _map_of(keys, str(sample.key_expr))
        if map_name is None:
            return
        try:
            reply = decode_session_reply(sample.payload.to_bytes())
        except WireError as exc:
            logger.warning("live feed: unreadable change set on %s: %s", sample.key_expr, exc)
            return
        if isinstance(reply, ChangeSetReply):
            feed.publish(map_name, change_set_message(reply))

    def on_events(sample: zenoh.Sample) -> None:
        map_name = _map_of(keys, str(sample.key_expr))
        if map_name is None:
            return
        try:
            events = decode(MapEvents, sample.payload.to_bytes())
        except WireError as exc:
            logger.warning("live feed: unreadable map events on %s: %s", sample.key_expr, exc)
            return
        feed.publish(map_name, events_message(events))

    subscribers: list[Any] = [
        session.declare_subscriber(keys.changes("*", "*", "*"), on_changes),
        session.declare_subscriber(keys.events("*"), on_events),
    ]
    try:
        yield
    finally:
        for subscriber in subscribers:
            subscriber.undeclare()

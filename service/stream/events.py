"""Map events out: what the application layer made of each applied session, published on ``{prefix}/{map}/events``.

The events are made once, by :class:`service.ingest.Ingestor` (:mod:`service.events`), for every session however
it arrived (a zenoh stream or an HTTP upload); this job only follows the hub and publishes each map's
:class:`~react_sg_client.wire.MapEvents` with congestion control BLOCK. It runs in the thread that applied the
session, before that session's answer goes out, so a robot that got its final change set knows the events are
out too.
"""

from __future__ import annotations

from collections.abc import Callable

from react_sg_client.wire import MapEvents, encode
from service.stream.context import StreamContext


class EventPublisher:
    """Publishes every map's events while it is started."""

    def __init__(self, context: StreamContext) -> None:
        self._context = context
        self._unsubscribe: Callable[[], None] | None = None

    def start(self) -> None:
        """Follow every map's events."""
        self._unsubscribe = self._context.ingestor.events.subscribe(None, self._publish)

    def stop(self) -> None:
        """Stop following."""
        if self._unsubscribe is not None:
            self._unsubscribe()
            self._unsubscribe = None

    def _publish(self, events: MapEvents) -> None:
        self._context.put(self._context.keys.events(events.map), encode(events))

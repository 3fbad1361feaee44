"""Subscribe to a map's object events: what moved, came back, went absent or appeared when a session was applied.

::

    config = zenoh_config(connect=["tcp/service-host:7447"])
    with MapEventSubscriber(config, "flat") as events:
        for applied in events:                         # one MapEvents per applied session, as it happens
            for event in applied.events:
                print(applied.sequence, event.kind, event.object_id, event.position)

The service publishes one :class:`~react_sg_client.wire.MapEvents` on ``{prefix}/{map}/events`` each time it
applies a session of that map. Events published before the subscription reached the service are not replayed:
read the map through a planner first if the state before matters. Over zenoh only (the extra ``[zenoh]``);
zenoh is imported when the subscriber opens.
"""

from __future__ import annotations

import logging
import queue
import threading
from collections.abc import Iterator
from types import TracebackType
from typing import TYPE_CHECKING, Self

from react_sg_client.wire import Keys, MapEvents, WireError, decode
from react_sg_client.zenoh_session import ZenohSessionOwner

if TYPE_CHECKING:
    import zenoh

logger = logging.getLogger(__name__)

#: What the drain thread puts on the queue when the subscription ends.
_CLOSED = None


class MapEventSubscriber(ZenohSessionOwner):
    """The object events of one map, on its own zenoh session; use as a context manager.

    A thread drains zenoh's ``FifoChannel`` (nothing runs inside a zenoh callback) into a queue, so a slow
    reader never stalls zenoh; up to ``capacity`` messages wait in zenoh's channel besides. Malformed messages
    on the key are logged and skipped.
    """

    def __init__(self, config: zenoh.Config, map_name: str, *, prefix: str = "react", capacity: int = 256) -> None:
        super().__init__(config)
        self.key = Keys(prefix).events(map_name)
        self._capacity = capacity
        self._received: queue.Queue[MapEvents | None] = queue.Queue()
        self._subscriber: zenoh.Subscriber[zenoh.Handler[zenoh.Sample]] | None = None
        self._drain: threading.Thread | None = None
        self._closed = False

    def __enter__(self) -> Self:
        super().__enter__()
        import zenoh  # loaded by the session just opened

        self._subscriber = self.session.declare_subscriber(self.key, zenoh.handlers.FifoChannel(self._capacity))
        self._drain = threading.Thread(target=self._run, args=(self._subscriber.handler,), daemon=True)
        self._drain.start()
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, traceback: TracebackType | None
    ) -> None:
        if self._subscriber is not None:
            self._subscriber.undeclare()  # type: ignore[no-untyped-call]  # ends the drain thread's recv
        if self._drain is not None:
            self._drain.join(5.0)
        self._subscriber, self._drain = None, None
        super().__exit__(exc_type, exc, traceback)

    def _run(self, handler: zenoh.Handler[zenoh.Sample]) -> None:
        import zenoh  # loaded by the open session

        try:
            while True:
                try:
                    sample = handler.recv()
                except zenoh.ZError:
                    return  # undeclared
                try:
                    self._received.put(decode(MapEvents, sample.payload.to_bytes()))
                except WireError as exc:
                    logger.warning("ignoring a malformed message on %s: %s", self.key, exc)
        finally:
            self._received.put(_CLOSED)

    def get(self, timeout_s: float | None = None) -> MapEvents | None:
        """The next applied session's events; None after ``timeout_s`` seconds without one, or once closed."""
        if self._closed:
            return None
        try:
            events = self._received.get(timeout=timeout_s)
        except queue.Empty:
            return None
        if events is None:
            self._closed = True
        return events

    def __iter__(self) -> Iterator[MapEvents]:
        """Every applied session's events until the subscriber closes (blocks between them)."""
        while (events := self.get()) is not None:
            yield events

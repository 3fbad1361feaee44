"""Map events: what applying a session did to each object (moved, returned, absent, new), made once and followed.

:func:`map_events` makes them from the in-memory result of an apply (the map as the matcher saw it under the
map's lock, and the session's object layer), whichever way the session arrived; :class:`MapEventHub` hands them
to whoever follows the map: the zenoh worker publishes them on ``{prefix}/{map}/events``, and an HTTP route can
stream them with :meth:`MapEventHub.follow` (``resources.ingestor.events.follow(map_name)`` on the event loop).
"""

from __future__ import annotations

import asyncio
import logging
import math
import threading
import uuid
from collections.abc import Callable, Sequence
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from matcher import ObjectState
from react_sg_client.wire import MapEvents, ObjectEvent
from service.matching import SessionResult

logger = logging.getLogger(__name__)

#: Events a follower may fall behind by before the oldest are dropped (a slow reader must not grow the service).
FOLLOW_QUEUE_SIZE = 256

Vec3 = tuple[float, float, float]


def _vec3(values: Sequence[float] | NDArray[np.float64]) -> Vec3:
    return (float(values[0]), float(values[1]), float(values[2]))


def map_events(result: SessionResult, *, min_move_distance: float) -> MapEvents:
    """The object events of an applied session: matched objects that moved more than ``min_move_distance``
    metres or came back, objects now absent, and new ones."""
    before = {o.id: o for o in result.before.objects}
    observations = result.observations
    events: list[ObjectEvent] = []
    for m in result.change_set.matched:
        was, seen = before[m.object_id], observations[m.observation_id]
        previous, now = _vec3(was.position), _vec3(seen.position)
        kind: Literal["moved", "returned"]
        if was.state is not ObjectState.PRESENT:
            kind = "returned"
        elif math.dist(previous, now) > min_move_distance:
            kind = "moved"
        else:
            continue
        events.append(
            ObjectEvent(
                kind=kind,
                object_id=uuid.UUID(m.object_id),
                semantic_label=was.semantic_label,
                position=now,
                previous_position=previous,
                travel_distance=m.travel_distance,
            )
        )
    for object_id in result.change_set.absent:
        was = before[object_id]
        events.append(
            ObjectEvent(
                kind="absent",
                object_id=uuid.UUID(object_id),
                semantic_label=was.semantic_label,
                position=_vec3(was.position),
            )
        )
    for n in result.change_set.new:
        seen = observations[n.observation_id]
        events.append(
            ObjectEvent(
                kind="new",
                object_id=result.applied.object_ids[n.observation_id],
                semantic_label=seen.semantic_label,
                position=_vec3(seen.position),
            )
        )
    return MapEvents(
        map=result.map_name,
        robot=result.session.robot,
        session=result.session.external_id,
        sequence=result.applied.sequence,
        events=events,
    )


Listener = Callable[[MapEvents], None]


class MapEventHub:
    """Who follows which map's events; :meth:`publish` calls each follower in the publishing thread.

    A listener must not block (it runs in the thread that applied the session, before that session's answer
    goes out); one that raises is logged and the others still get the events.
    """

    def __init__(self) -> None:
        self._listeners: dict[int, tuple[str | None, Listener]] = {}
        self._next = 0
        self._lock = threading.Lock()

    def subscribe(self, map_name: str | None, listener: Listener) -> Callable[[], None]:
        """Call ``listener`` with every map's events (``map_name`` None) or one map's; returns the unsubscribe."""
        with self._lock:
            token, self._next = self._next, self._next + 1
            self._listeners[token] = (map_name, listener)

        def unsubscribe() -> None:
            with self._lock:
                self._listeners.pop(token, None)

        return unsubscribe

    def publish(self, events: MapEvents) -> None:
        """Hand ``events`` to every listener of its map."""
        with self._lock:
            listeners = [listener for name, listener in self._listeners.values() if name in (None, events.map)]
        for listener in listeners:
            try:
                listener(events)
            except Exception:
                logger.exception("a listener of map %r's events failed", events.map)

    def follow(self, map_name: str, *, queue_size: int = FOLLOW_QUEUE_SIZE) -> EventFollower:
        """The map's events from now on, delivered on the calling event loop; call it on that loop.

        For an HTTP event stream::

            with hub.follow(map_name) as followed:
                async for events in followed:
                    yield f"data: {events.model_dump_json()}\n\n"

        A follower more than ``queue_size`` applied sessions behind loses the oldest (logged).
        """
        return EventFollower(self, map_name, asyncio.get_running_loop(), queue_size)


class EventFollower:
    """One map's events, queued on an event loop as the hub publishes them; stop following with :meth:`close`."""

    def __init__(self, hub: MapEventHub, map_name: str, loop: asyncio.AbstractEventLoop, queue_size: int) -> None:
        self._map_name = map_name
        self._loop = loop
        self._queue: asyncio.Queue[MapEvents] = asyncio.Queue(maxsize=queue_size)
        self._unsubscribe = hub.subscribe(map_name, self._listen)

    def _listen(self, events: MapEvents) -> None:  # in the publishing thread
        self._loop.call_soon_threadsafe(self._offer, events)

    def _offer(self, events: MapEvents) -> None:  # on the loop
        if self._queue.full():
            dropped = self._queue.get_nowait()
            logger.warning("a follower of map %r fell behind: dropped %s's events", self._map_name, dropped.session)
        self._queue.put_nowait(events)

    def __aiter__(self) -> EventFollower:
        return self

    async def __anext__(self) -> MapEvents:
        return await self._queue.get()

    def close(self) -> None:
        """Stop following (idempotent)."""
        self._unsubscribe()

    def __enter__(self) -> EventFollower:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

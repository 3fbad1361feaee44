"""The map-event hub: followers get their map's events, in order, on their own event loop, and stop cleanly."""

from __future__ import annotations

import asyncio
import threading
import uuid

from react_sg_client.wire import MapEvents, ObjectEvent
from service.events import MapEventHub

#: How long a test waits for an event that must come (a deadline, not a timing).
DEADLINE_S = 30.0


def _events(map_name: str, sequence: int) -> MapEvents:
    event = ObjectEvent(kind="new", object_id=uuid.uuid4(), semantic_label="chair", position=(1.0, 2.0, 0.0))
    return MapEvents(map=map_name, robot="spot", session=f"s{sequence}", sequence=sequence, events=[event])


def _publish_from_a_thread(hub: MapEventHub, *events: MapEvents) -> None:
    thread = threading.Thread(target=lambda: [hub.publish(e) for e in events])
    thread.start()
    thread.join(DEADLINE_S)


def test_event_hub_follow_gets_its_maps_events_in_order() -> None:
    """A follower gets its map's events published in another thread, in order, and none of another map."""
    hub = MapEventHub()
    published = [_events("flat", 1), _events("other", 1), _events("flat", 2)]

    async def follow() -> list[MapEvents]:
        with hub.follow("flat") as followed:
            _publish_from_a_thread(hub, *published)
            return [await asyncio.wait_for(anext(followed), DEADLINE_S) for _ in range(2)]

    assert asyncio.run(follow()) == [published[0], published[2]]


def test_event_hub_slow_follower_loses_oldest_and_closed_one_gets_nothing() -> None:
    """A follower past its queue keeps the newest events; once closed, publishing reaches nobody."""
    hub = MapEventHub()
    seen: list[MapEvents] = []
    unsubscribe = hub.subscribe(None, seen.append)
    published = [_events("flat", k) for k in range(1, 5)]

    async def follow() -> list[MapEvents]:
        with hub.follow("flat", queue_size=2) as followed:
            _publish_from_a_thread(hub, *published)
            await asyncio.sleep(0)  # the thread is done: its four hand-offs run on this loop now, in order
            kept = [await asyncio.wait_for(anext(followed), DEADLINE_S) for _ in range(2)]
        _publish_from_a_thread(hub, _events("flat", 5))
        return kept

    assert asyncio.run(follow()) == published[2:]
    unsubscribe()
    hub.publish(_events("flat", 6))
    assert [e.sequence for e in seen] == [1, 2, 3, 4, 5]

"""The map-event subscriber hears what the real service publishes when it applies sessions streamed over zenoh."""

from __future__ import annotations

import time
import uuid

from graph_store.models import Role
from react_sg_client.events import MapEventSubscriber
from react_sg_client.publisher import RobotPublisher
from react_sg_client.wire import MapEvents, zenoh_config
from tests.clients.conftest import LiveService, two_sessions


def _events_of(subscriber: MapEventSubscriber, sequence: int, timeout_s: float = 120.0) -> MapEvents:
    """The events of the map's session ``sequence`` (earlier ones skipped), within a deadline."""
    deadline = time.monotonic() + timeout_s
    while (left := deadline - time.monotonic()) > 0:
        events = subscriber.get(timeout_s=left)
        if events is not None and events.sequence == sequence:
            return events
    raise AssertionError(f"no events of session {sequence} on {subscriber.key} within {timeout_s:.0f} s")


def test_map_event_subscriber_hears_absent_and_moved_of_a_streamed_session(live_service: LiveService) -> None:
    """Two sessions streamed by a robot: session 2's events name its absent object and the objects it kept."""
    map_name = f"events-{uuid.uuid4().hex[:8]}"
    first, second = two_sessions(map_name)
    endpoint = [live_service.zenoh_endpoint]
    with (
        MapEventSubscriber(zenoh_config(connect=endpoint), map_name) as subscriber,
        RobotPublisher(zenoh_config(connect=endpoint), token=live_service.tokens[Role.ADMIN]) as robot,
    ):
        robot.publish(first)
        final = robot.publish(second).final.change_set
        events = _events_of(subscriber, sequence=2)
    assert events.map == map_name and events.session == second.session_id
    by_kind: dict[str, set[uuid.UUID]] = {}
    for event in events.events:
        by_kind.setdefault(event.kind, set()).add(event.object_id)
    assert by_kind.get("absent") == set(final.absent) and len(final.absent) == 1
    assert by_kind.get("moved", set()) <= {m.object_id for m in final.matched}
    assert "new" not in by_kind


def test_map_event_subscriber_get_times_out_with_none_and_ends_when_closed(live_service: LiveService) -> None:
    """Nothing published: get answers None at its deadline; after the block, iteration ends at once."""
    subscriber = MapEventSubscriber(zenoh_config(connect=[live_service.zenoh_endpoint]), "quiet-map")
    with subscriber:
        assert subscriber.get(timeout_s=0.2) is None
    assert list(subscriber) == []

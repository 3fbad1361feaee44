"""kill -9 of the service while a robot streams sessions over zenoh, and while an end's change set is applied.

The robot is the real publisher on one zenoh session for the whole run: it rides out each restart on its own
(an end nobody answered is sent again once the service is back; an end answered ``incomplete`` makes it resend
the session). After every restart no change set is partial, every frame and snapshot stored before the kill is
still there, every acknowledged change set (the end's reply) is unchanged, and in the end the map equals an
uninterrupted stream's.
"""

from __future__ import annotations

import random
import threading
import time
from typing import Any

import httpx
import pytest
from sqlalchemy import text

from lab.fleet.service_process import CONSISTENCY_SQL, ServiceProcess, map_summary, partial_sessions
from lab.fleet.sessions import tiny_session
from react_sg_client.publisher import PublishResult, RobotPublisher
from react_sg_client.schemas import ChangeSetRead
from react_sg_client.session import SessionData
from react_sg_client.wire import ChangeSetReply, zenoh_config

SESSIONS = 4
FRAMES = 12
#: A short end barrier, so that an end after a kill that lost messages is answered ``incomplete`` soon. It
#: counts only time during which nothing of the session is queued or being stored, so an end that arrives
#: while its open waits for the model (seconds on a busy machine) waits with it, whatever this value.
ENVIRONMENT = {"REACT_ZENOH__END_WAIT_S": "2"}

#: Per session of a map: its latest stored snapshot and its stored frames.
STORED_SQL = """
SELECT s.external_id, s.snapshot_sequence,
       coalesce(array_agg(f.external_id) FILTER (WHERE f.id IS NOT NULL), '{}')
FROM session s JOIN map m ON m.id = s.map_id LEFT JOIN frame f ON f.session_id = s.id
WHERE m.name = :name GROUP BY s.external_id, s.snapshot_sequence
"""

#: The backend of an apply transaction held at its audit-record insert by the test's table lock.
BLOCKED_APPLY_SQL = """
SELECT count(*) FROM pg_stat_activity WHERE wait_event_type = 'Lock' AND query LIKE 'INSERT INTO decision%'
"""


def _sessions(map_name: str, count: int = SESSIONS) -> list[SessionData]:
    return [
        tiny_session(map_name, "spot", f"z{i}", objects=6, seed=i, with_images=True, frames=FRAMES)
        for i in range(count)
    ]


def _publisher(service: ServiceProcess) -> RobotPublisher:
    # Waits long enough to outlast a restart and, on a machine whose cores other work keeps busy, the model's
    # load in a fresh process and the first embedding (minutes there); every wait stays bounded.
    config = zenoh_config(connect=[service.zenoh_endpoint])
    return RobotPublisher(config, snapshot_every=4, match_timeout_s=120.0, end_timeout_s=600.0)


def _stream_in_order(
    service: ServiceProcess, sessions: list[SessionData], acked: dict[int, ChangeSetReply], failed: list[Exception]
) -> None:
    """Stream the sessions one after the other through one publisher, recording each acknowledged change set."""
    try:
        with _publisher(service) as robot:
            for index, data in enumerate(sessions):
                acked[index] = robot.publish(data).final
    except Exception as exc:  # the test asserts there was none
        failed.append(exc)


def _publishing(robot: RobotPublisher, data: SessionData) -> tuple[threading.Thread, list[PublishResult | Exception]]:
    """``robot.publish(data)`` running in a thread; the list gets its result or its exception."""
    outcome: list[PublishResult | Exception] = []

    def publish() -> None:
        try:
            outcome.append(robot.publish(data))
        except Exception as exc:  # the test asserts there was none
            outcome.append(exc)

    thread = threading.Thread(target=publish)
    thread.start()
    return thread, outcome


def _stored(service: ServiceProcess, map_name: str) -> dict[str, tuple[int, set[str]]]:
    rows = service.sql(STORED_SQL, name=map_name)
    return {external_id: (sequence, set(frames)) for external_id, sequence, frames in rows}


def _verdicts(answer: ChangeSetReply | ChangeSetRead) -> tuple[Any, ...]:
    """A change set's sequence and decisions, comparable between the end's reply and the HTTP API's record."""
    change_set = answer.change_set if isinstance(answer, ChangeSetReply) else answer
    return (
        change_set.sequence,
        sorted((m.observation, str(m.object_id)) for m in change_set.matched),
        sorted(str(a) for a in change_set.absent),
        sorted((n.observation, str(n.object_id)) for n in change_set.new),
    )


def _recorded(service: ServiceProcess, map_name: str, reply: ChangeSetReply) -> tuple[Any, ...]:
    response = httpx.get(f"{service.url}/maps/{map_name}/sessions/{reply.change_set.session_id}/changes", timeout=30.0)
    assert response.status_code == 200, response.text
    return _verdicts(ChangeSetRead.model_validate(response.json()))


def _stream_counters(service: ServiceProcess) -> dict[str, float]:
    """The zenoh worker's counters of this process (``react_stream_*_total`` without labels) from /metrics."""
    counters = {}
    for line in httpx.get(f"{service.url}/metrics", timeout=30.0).text.splitlines():
        name, _, value = line.partition(" ")
        if name.startswith("react_stream_") and name.endswith("_total"):
            counters[name.removeprefix("react_stream_").removesuffix("_total")] = float(value)
    return counters


def _wait_for(condition: Any, what: str, timeout_s: float = 60.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s:.0f} s waiting for {what}")
        time.sleep(0.02)


def _assert_equals_uninterrupted(service: ServiceProcess, map_name: str, sessions: list[SessionData]) -> None:
    """Stream the same sessions to another map without faults: both maps must know the same."""
    clean: dict[int, ChangeSetReply] = {}
    failed: list[Exception] = []
    _stream_in_order(service, sessions, clean, failed)
    assert not failed, failed
    assert map_summary(service.url, map_name) == map_summary(service.url, sessions[0].map_name)


def _check_consistent(service: ServiceProcess, map_name: str) -> None:
    assert not partial_sessions(service.sql(CONSISTENCY_SQL, name=map_name))


@pytest.mark.slow
def test_service_kill9_while_robot_streams_over_zenoh_resumes_loses_nothing_equals_uninterrupted(
    service: ServiceProcess,
) -> None:
    """Three kill -9s at random moments of a robot's stream; the robot finishes by itself and nothing is lost."""
    rng = random.Random(8)
    map_name, reference = "zenoh-crash-map", "zenoh-reference-map"
    service.environment |= ENVIRONMENT
    service.start()
    acked: dict[int, ChangeSetReply] = {}
    failed: list[Exception] = []
    robot = threading.Thread(target=_stream_in_order, args=(service, _sessions(map_name), acked, failed))
    robot.start()
    kills = 0
    while kills < 3 and robot.is_alive():
        # The fault's moment, drawn at random once the robot streams to this process (not a wait for an event):
        # in a session's frames, its snapshots, its end, or the robot's recovery from the previous kill.
        _wait_for(lambda: sum(_stream_counters(service).values()) > 0 or not robot.is_alive(), "the robot")
        time.sleep(rng.uniform(0.0, 0.6))
        service.kill()
        kills += 1
        stored, before = _stored(service, map_name), dict(acked)
        _check_consistent(service, map_name)
        service.start()
        _check_consistent(service, map_name)
        after = _stored(service, map_name)
        for external_id, (sequence, frames) in stored.items():  # what was stored did not die with the process
            assert after[external_id][0] >= sequence and after[external_id][1] >= frames
        for reply in before.values():  # acknowledged change sets survived, unchanged
            assert _recorded(service, map_name, reply) == _verdicts(reply)
    robot.join(timeout=1200)
    assert not robot.is_alive() and not failed, failed
    assert kills >= 2 and sorted(acked) == list(range(SESSIONS))
    assert [a.change_set.sequence for a in acked.values()] == list(range(1, SESSIONS + 1))
    _check_consistent(service, map_name)
    assert all(frames == {str(i) for i in range(FRAMES)} for _, frames in _stored(service, map_name).values())
    _assert_equals_uninterrupted(service, map_name, _sessions(reference))


def test_service_kill9_while_zenoh_end_applies_end_retried_applied_once_without_resend(
    service: ServiceProcess,
) -> None:
    """kill -9 while an end's change set is half written: none of it stays, the retried end applies it once."""
    map_name, reference = "zenoh-apply-crash-map", "zenoh-apply-reference-map"
    sessions = _sessions(map_name, 3)
    service.environment |= ENVIRONMENT
    service.start()
    with _publisher(service) as robot:
        first = robot.publish(sessions[0]).final
        for index, data in enumerate(sessions[1:], start=2):
            with service.connection() as blocker:
                # Applying writes clusters, objects, their history and the change-set row, then the audit
                # decisions: holding this lock stops the apply transaction there, half written, for the kill.
                blocker.execute(text("LOCK TABLE decision IN SHARE MODE"))
                streaming, outcome = _publishing(robot, data)
                _wait_for(lambda: service.sql(BLOCKED_APPLY_SQL)[0][0] == 1, "the apply to reach the decisions")
                service.kill()
                _check_consistent(service, map_name)
                blocker.rollback()
            assert _stored(service, map_name)[data.session_id][0] >= 1
            service.start()
            streaming.join(timeout=900)
            assert not streaming.is_alive() and len(outcome) == 1 and isinstance(outcome[0], PublishResult), outcome
            final = outcome[0].final
            assert final.applied_now and final.change_set.sequence == index
            _check_consistent(service, map_name)
            # The end after the restart found the frames and the snapshot stored before it: nothing was resent.
            counters = _stream_counters(service)
            assert counters["frames_stored"] == counters["snapshots_stored"] == 0, counters
            assert _recorded(service, map_name, final) == _verdicts(final)
    assert _recorded(service, map_name, first) == _verdicts(first)
    _assert_equals_uninterrupted(service, map_name, _sessions(reference, 3))

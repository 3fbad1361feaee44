"""The stream worker under bad, repeated and interrupted input: it refuses clearly and keeps serving."""

from __future__ import annotations

import argparse
import re
from collections.abc import Callable
from pathlib import Path

import pytest
import zenoh
from sqlalchemy import Engine, make_url

from graph_store import database
from lab.sim import cli
from lab.sim.robot import RenderedSession
from react_sg_client import wire
from react_sg_client.planner import PlannerError, ZenohPlanner
from react_sg_client.publisher import PublishError, RobotPublisher
from service.ingest import Ingestor
from service.settings import ZenohSettings
from service.stream import StreamWorker
from tests.stream.conftest import (
    GAMMA,
    PARAMETERS,
    TINY_SCENE,
    free_port,
    on_map,
    robot_on,
    unique_map,
    wait_for,
)


def test_stream_malformed_messages_refused_worker_keeps_serving(
    worker: StreamWorker, client_config: Callable[[], zenoh.Config], tiny_rendered: list[RenderedSession]
) -> None:
    """Bad puts and queries are answered with named errors and counted; the session then streams normally."""
    data = on_map(tiny_rendered[0].session, unique_map())
    with robot_on(client_config(), data) as robot:
        robot.open()
        robot.put("objects", b"not json")
        refused = robot.next_change()
        assert isinstance(refused, wire.ErrorReply) and refused.code is wire.ErrorCode.INVALID_MESSAGE
        assert "ObjectLayerSnapshot" in refused.detail
        robot.snapshot(1)  # its views point at frames never sent
        refused = robot.next_change()
        assert isinstance(refused, wire.ErrorReply) and "never sent" in refused.detail
        robot.put("frames", wire.PNG_MAGIC + b"\0" * 16)  # no header attachment
        refused = robot.next_change()
        assert isinstance(refused, wire.ErrorReply) and "attachment" in refused.detail
        robot.put("end", b"{}")  # end is a query, not a put
        assert isinstance(robot.next_change(), wire.ErrorReply)
        bad_end = next(iter(robot.session.get(robot.key("end"), payload=b'{"schema_version": 9}', timeout=10.0)))
        assert bad_end.err is not None
        answer = wire.decode_session_reply(bad_end.err.payload.to_bytes())
        assert isinstance(answer, wire.ErrorReply) and answer.code is wire.ErrorCode.UNSUPPORTED_VERSION
    with ZenohPlanner(client_config()) as planner, pytest.raises(PlannerError) as caught:
        planner.find(data.map_name, state="everywhere")  # type: ignore[arg-type]
    assert caught.value.reply is not None and "WhereQuery.state" in caught.value.reply.detail
    refused_counts = worker.stats.snapshot()["refused"]
    assert refused_counts["invalid_message"] >= 4 and refused_counts["unsupported_version"] == 1

    with RobotPublisher(client_config(), snapshot_every=10) as publisher:
        result = publisher.publish(data, parameters=PARAMETERS)
    assert {n.observation for n in result.final.change_set.new} == {o.symbol for o in data.objects}
    assert len(result.final.warnings) >= 4  # the refusals of this session travel with its change set


def test_stream_end_of_never_opened_session_unknown_session(
    worker: StreamWorker, client_config: Callable[[], zenoh.Config], tiny_rendered: list[RenderedSession]
) -> None:
    """Ending a session nobody opened is answered with unknown_session once the wait for its opening runs out."""
    data = on_map(tiny_rendered[0].session, unique_map())
    with robot_on(client_config(), data) as robot:
        answer = robot.end(frame_count=0, snapshot_sequence=0)
    assert isinstance(answer, wire.ErrorReply) and answer.code is wire.ErrorCode.UNKNOWN_SESSION


def test_stream_duplicate_and_stale_messages_harmless(
    worker: StreamWorker, client_config: Callable[[], zenoh.Config], tiny_rendered: list[RenderedSession]
) -> None:
    """Repeated opens, frames and snapshots change nothing, and an older snapshot never replaces a newer one."""
    data = on_map(tiny_rendered[0].session, unique_map())
    count = len(data.frames)
    with robot_on(client_config(), data) as robot:
        robot.open()
        robot.open()
        robot.frames()
        robot.snapshot(1, up_to_frame=2)
        robot.frames()
        robot.snapshot(1, up_to_frame=2)
        robot.snapshot(2)
        robot.snapshot(1, up_to_frame=2)  # replayed late: must not shrink the layer back
        final = robot.end(frame_count=count, snapshot_sequence=2)
        again = robot.end(frame_count=count, snapshot_sequence=2)
    assert isinstance(final, wire.ChangeSetReply) and final.applied_now is True
    assert {n.observation for n in final.change_set.new} == {o.symbol for o in data.objects}
    assert isinstance(again, wire.ChangeSetReply) and again.applied_now is False
    assert {(n.observation, n.object_id) for n in again.change_set.new} == {
        (n.observation, n.object_id) for n in final.change_set.new
    }
    stats = worker.stats.snapshot()
    assert (
        stats["frames_stored"] >= count and stats["duplicates"] >= count + 2
    )  # the frames, snapshot 1 again, snapshot 1 late


def test_stream_restart_open_session_keeps_accepting(
    ingestor: Ingestor, engine: Engine, tiny_rendered: list[RenderedSession]
) -> None:
    """Frames stored before a restart stay and count toward the end: the session applies without a resend."""
    data = on_map(tiny_rendered[0].session, unique_map())
    half, count = len(data.frames) // 2, len(data.frames)
    db = database.make_sessionmaker(engine)
    first = ZenohSettings(listen=[f"tcp/127.0.0.1:{free_port()}"], end_wait_s=1.0)
    with (
        StreamWorker(ingestor, db, first, auth=False) as before,
        robot_on(wire.zenoh_config(connect=first.listen), data) as robot,
    ):
        robot.open()
        robot.frames(0, half)
        wait_for(lambda: before.stats.snapshot()["frames_stored"] == half or None, what="the first frames")
    second = ZenohSettings(listen=[f"tcp/127.0.0.1:{free_port()}"], end_wait_s=5.0)
    with (
        StreamWorker(ingestor, db, second, auth=False) as after,
        robot_on(wire.zenoh_config(connect=second.listen), data) as robot,
    ):
        robot.frames(half)  # no new opening: the worker finds the open session in the database
        robot.snapshot(1)  # its views on the first frames resolve against what the old worker stored
        provisional = robot.next_change()
        assert isinstance(provisional, wire.ChangeSetReply) and not provisional.final
        final = robot.end(frame_count=count, snapshot_sequence=1)
        assert after.stats.snapshot()["frames_stored"] == count - half  # nothing was sent twice
    assert isinstance(final, wire.ChangeSetReply) and final.applied_now is True
    assert {n.observation for n in final.change_set.new} == {o.symbol for o in data.objects}


def test_stream_restart_stored_snapshot_counts_toward_end_and_late_older_one_ignored(
    ingestor: Ingestor, engine: Engine, tiny_rendered: list[RenderedSession]
) -> None:
    """The snapshot sequence is stored with its layer: after a restart the end needs no resend of the snapshot,
    and an older snapshot replayed late is still ignored."""
    data = on_map(tiny_rendered[0].session, unique_map())
    count = len(data.frames)
    db = database.make_sessionmaker(engine)
    first = ZenohSettings(listen=[f"tcp/127.0.0.1:{free_port()}"], end_wait_s=1.0)
    with (
        StreamWorker(ingestor, db, first, auth=False) as before,
        robot_on(wire.zenoh_config(connect=first.listen), data) as robot,
    ):
        robot.open()
        robot.frames()
        robot.snapshot(1, up_to_frame=2)
        robot.snapshot(2)
        wait_for(lambda: before.stats.snapshot()["snapshots_stored"] == 2 or None, what="both snapshots")
    second = ZenohSettings(listen=[f"tcp/127.0.0.1:{free_port()}"], end_wait_s=5.0)
    with (
        StreamWorker(ingestor, db, second, auth=False) as after,
        robot_on(wire.zenoh_config(connect=second.listen), data) as robot,
    ):
        robot.snapshot(1, up_to_frame=2)  # replayed late, to the new process: must not shrink the layer back
        wait_for(lambda: after.stats.snapshot()["duplicates"] == 1 or None, what="the late snapshot")
        final = robot.end(frame_count=count, snapshot_sequence=2)
        assert after.stats.snapshot()["snapshots_stored"] == 0
    assert isinstance(final, wire.ChangeSetReply) and final.applied_now is True
    assert {n.observation for n in final.change_set.new} == {o.symbol for o in data.objects}


def test_simulate_stream_prints_final_change_sets(
    worker: StreamWorker, zenoh_settings: ZenohSettings, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``react-sg simulate --stream`` renders the scene, streams both sessions and prints their change sets."""
    parser = argparse.ArgumentParser()
    cli.add_arguments(parser)
    map_name = unique_map("cli")
    argv = [TINY_SCENE, "--out", str(tmp_path), "--width", "160", "--height", "120", "--stream", "--map", map_name]
    argv += ["--snapshot-every", "20", "--visual-threshold", str(GAMMA)]
    for endpoint in zenoh_settings.listen:
        argv += ["--connect", endpoint]
    assert cli.run(parser.parse_args(argv)) == 0
    lines = capsys.readouterr().out.splitlines()
    assert any(line.startswith("generated_1: 0 matched, 0 absent, 7 new") for line in lines), lines
    assert any(line.startswith("generated_2: 6 matched, 1 absent, 2 new") for line in lines), lines


def test_publisher_without_service_raises_publish_error(tiny_rendered: list[RenderedSession]) -> None:
    """Publishing with no service reachable fails with a PublishError saying so after the wait, sending nothing."""
    data = on_map(tiny_rendered[0].session, unique_map())
    config = wire.zenoh_config(connect=[f"tcp/127.0.0.1:{free_port()}"])
    with RobotPublisher(config, match_timeout_s=0.2) as robot, pytest.raises(PublishError, match="no service"):
        robot.publish(data)


def test_stream_database_error_answered_internal_with_incident_id_no_driver_text(
    ingestor: Ingestor, server_url: str, caplog: pytest.LogCaptureFixture
) -> None:
    """A where query whose database fails gets ``internal`` with an incident id; the driver's text is only logged."""
    missing = f"react_missing_{free_port()}"
    url = make_url(database.driver_url(server_url)).set(database=missing).render_as_string(hide_password=False)
    engine = database.make_engine(url, pool_size=1)
    settings = ZenohSettings(listen=[f"tcp/127.0.0.1:{free_port()}"])
    try:
        with (
            StreamWorker(ingestor, database.make_sessionmaker(engine), settings, auth=False),
            ZenohPlanner(wire.zenoh_config(connect=settings.listen)) as planner,
            pytest.raises(PlannerError) as caught,
        ):
            planner.find("any-map")
    finally:
        engine.dispose()
    assert caught.value.code is wire.ErrorCode.INTERNAL
    detail = caught.value.reply.detail if caught.value.reply else ""
    incident = re.search(r"incident ([0-9a-f]{12})", detail)
    assert incident is not None, detail
    for leak in (missing, "psycopg", "OperationalError", "database", "connection"):
        assert leak not in detail, detail
    logged = [r for r in caplog.records if incident.group(1) in r.getMessage()]
    assert logged and logged[0].exc_info is not None and missing in str(logged[0].exc_info[1])

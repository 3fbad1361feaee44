"""The stream worker under bad, repeated and interrupted input: it refuses clearly and keeps serving."""

from __future__ import annotations

import argparse
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import pytest
import zenoh
from sqlalchemy import Engine

from clients import wire
from clients.planner import PlannerError, ZenohPlanner
from clients.publisher import PublishError, RobotPublisher, matching
from clients.session import SessionData
from clients.sim import cli
from clients.sim.robot import RenderedSession
from graph_store import database
from service.ingest import Ingestor
from service.settings import ZenohSettings
from service.stream import StreamWorker
from tests.stream.conftest import GAMMA, PARAMETERS, TINY_SCENE, free_port, on_map, unique_map, wait_for

BLOCK = zenoh.CongestionControl.BLOCK
KEYS = wire.Keys()


@dataclass
class Robot:
    """A hand-driven robot: raw puts and end queries on one session's keys, and its change-set key read back."""

    session: zenoh.Session
    data: SessionData
    changes: zenoh.Subscriber[zenoh.Handler[zenoh.Sample]]

    def key(self, part: wire.SessionPart) -> str:
        """An inbound key of this robot's session."""
        return KEYS.session(self.data.map_name, self.data.robot, self.data.session_id, part)

    def put(self, part: wire.SessionPart, payload: bytes, attachment: bytes | None = None) -> None:
        """Put raw bytes on one of the session's keys."""
        self.session.put(self.key(part), payload, attachment=attachment, congestion_control=BLOCK)

    def open(self) -> None:
        """Send the opening message."""
        self.put("open", wire.encode(wire.session_open(self.data, parameters=PARAMETERS)))

    def frames(self, start: int = 0, stop: int | None = None) -> None:
        """Send frames ``start:stop``."""
        for frame in self.data.frames[start:stop]:
            self.put("frames", *wire.encode_frame(wire.frame_message(frame)))

    def snapshot(self, sequence: int, up_to_frame: int | None = None) -> None:
        """Send an object-layer snapshot."""
        self.put(
            "objects", wire.encode(wire.object_layer_snapshot(self.data, sequence=sequence, up_to_frame=up_to_frame))
        )

    def end(self, frame_count: int, snapshot_sequence: int) -> wire.ChangeSetReply | wire.ErrorReply:
        """Ask for the end of the session and return the reply."""
        end = wire.SessionEnd(frame_count=frame_count, snapshot_sequence=snapshot_sequence)
        for reply in self.session.get(self.key("end"), payload=wire.encode(end), timeout=30.0):
            sample = reply.ok if reply.ok is not None else reply.err
            assert sample is not None
            return wire.decode_session_reply(sample.payload.to_bytes())
        raise AssertionError("no reply to end")

    def next_change(self) -> wire.ChangeSetReply | wire.ErrorReply:
        """The next message on the session's change-set key (within a deadline)."""
        sample = wait_for(self.changes.try_recv, what=f"a message on {self.changes.key_expr}")
        return wire.decode_session_reply(sample.payload.to_bytes())


@contextmanager
def robot_on(config: zenoh.Config, data: SessionData) -> Iterator[Robot]:
    """A hand-driven robot connected to a worker, already listening on its change-set key."""
    with zenoh.open(config) as session:
        changes = session.declare_subscriber(
            KEYS.changes(data.map_name, data.robot, data.session_id), zenoh.handlers.FifoChannel(64)
        )
        robot = Robot(session, data, changes)
        # Puts made before the worker's subscription reached this session would be dropped.
        with session.declare_publisher(robot.key("open")) as probe:
            wait_for(lambda: matching(probe) or None, what="the worker's subscription")
        yield robot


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
    assert {n.observation for n in result.final.new} == {o.symbol for o in data.objects}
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
    assert {n.observation for n in final.new} == {o.symbol for o in data.objects}
    assert isinstance(again, wire.ChangeSetReply) and again.applied_now is False
    assert {(n.observation, n.object_id) for n in again.new} == {(n.observation, n.object_id) for n in final.new}
    stats = worker.stats.snapshot()
    assert (
        stats["frames_stored"] >= count and stats["duplicates"] >= count + 2
    )  # the frames, snapshot 1 again, snapshot 1 late


def test_stream_restart_open_session_keeps_accepting(
    ingestor: Ingestor, engine: Engine, tiny_rendered: list[RenderedSession]
) -> None:
    """Frames stored before a restart stay; after it the open session takes the rest and applies once resent."""
    data = on_map(tiny_rendered[0].session, unique_map())
    half, count = len(data.frames) // 2, len(data.frames)
    db = database.make_sessionmaker(engine)
    first = ZenohSettings(listen=[f"tcp/127.0.0.1:{free_port()}"], end_wait_s=1.0)
    with StreamWorker(ingestor, db, first) as before, robot_on(wire.zenoh_config(connect=first.listen), data) as robot:
        robot.open()
        robot.frames(0, half)
        wait_for(lambda: before.stats.snapshot()["frames_stored"] == half or None, what="the first frames")
    second = ZenohSettings(listen=[f"tcp/127.0.0.1:{free_port()}"], end_wait_s=1.0)
    with StreamWorker(ingestor, db, second), robot_on(wire.zenoh_config(connect=second.listen), data) as robot:
        robot.frames(half)  # no new opening: the worker finds the open session in the database
        robot.snapshot(1)  # its views on the first frames resolve against what the old worker stored
        provisional = robot.next_change()
        assert isinstance(provisional, wire.ChangeSetReply) and not provisional.final
        # This process never saw the first frames arrive, so the end asks for them before applying.
        incomplete = robot.end(frame_count=count, snapshot_sequence=1)
        assert isinstance(incomplete, wire.ErrorReply) and incomplete.code is wire.ErrorCode.INCOMPLETE
        assert f"received {count - half} of {count} frames" in incomplete.detail
        robot.frames(0, half)
        final = robot.end(frame_count=count, snapshot_sequence=1)
    assert isinstance(final, wire.ChangeSetReply) and final.applied_now is True
    assert {n.observation for n in final.new} == {o.symbol for o in data.objects}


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

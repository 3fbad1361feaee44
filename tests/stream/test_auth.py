"""API keys on zenoh: every message's token is checked; refused messages store nothing."""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from datetime import UTC, datetime, timedelta
from pathlib import Path

import pytest
import zenoh
from sqlalchemy.orm import Session, sessionmaker

from graph_store import keys, maps, sessions
from graph_store.models import Role
from lab.sim.robot import RenderedSession
from react_sg_client import wire
from react_sg_client.dump import write_dump
from react_sg_client.planner import PlannerError, ZenohPlanner
from react_sg_client.publisher import PublishError, RobotPublisher
from service.stream import StreamWorker
from service.stream.auth import TokenCache
from tests.stream.conftest import PARAMETERS, Robot, on_map, robot_on, unique_map, wait_for


def _config(worker: StreamWorker) -> zenoh.Config:
    return wire.zenoh_config(connect=worker.settings.listen)


@contextmanager
def _refused(worker: StreamWorker, robot: Robot, code: wire.ErrorCode) -> Iterator[None]:
    """The block's put is refused with ``code``, and the refusal is not published on the robot's change-set key."""
    before = worker.stats.snapshot()["refused"].get(code, 0)
    yield
    wait_for(lambda: worker.stats.snapshot()["refused"].get(code, 0) > before or None, what=f"a {code} refusal")
    assert robot.changes.try_recv() is None


def _stored(db: sessionmaker[Session], robot: Robot) -> tuple[bool, int]:
    """Whether the map exists, and how many frames the robot's session has stored."""
    with db.begin() as session:
        found = maps.find_map_by_name(session, name=robot.data.map_name)
        if found is None:
            return False, 0
        data = robot.data
        info = sessions.find_session(session, map_id=found.id, robot=data.robot, external_id=data.session_id)
        return True, 0 if info is None else len(sessions.list_frame_ids(session, session_id=info.id))


def test_auth_reader_key_cannot_open_session(
    secured: StreamWorker,
    mint: Callable[..., str],
    sessionmaker_: sessionmaker[Session],
    tiny_rendered: list[RenderedSession],
) -> None:
    """A reader key's open, frames and end are forbidden and nothing (not even the map) is stored."""
    data = on_map(tiny_rendered[0].session, unique_map("auth"))
    with robot_on(_config(secured), data, token=mint(Role.READER)) as robot:
        with _refused(secured, robot, wire.ErrorCode.FORBIDDEN):
            robot.open()
        with _refused(secured, robot, wire.ErrorCode.FORBIDDEN):
            robot.frames(0, 1)
        end = robot.end(frame_count=1, snapshot_sequence=0)
        assert isinstance(end, wire.ErrorReply) and end.code is wire.ErrorCode.FORBIDDEN
    assert _stored(sessionmaker_, robot) == (False, 0)


def test_auth_robot_key_cannot_write_another_robots_session(
    secured: StreamWorker,
    mint: Callable[..., str],
    sessionmaker_: sessionmaker[Session],
    tiny_rendered: list[RenderedSession],
) -> None:
    """Robot A's key is forbidden on robot B's open session: its frames, snapshot and end change nothing."""
    data = on_map(tiny_rendered[0].session, unique_map("auth"))
    own, other = mint(Role.ROBOT, robot=data.robot), mint(Role.ROBOT, robot="someone-else")
    with robot_on(_config(secured), data, token=own) as robot:
        robot.open()
        robot.frames(0, 1)
        wait_for(lambda: _stored(sessionmaker_, robot) == (True, 1) or None, what="the owner's frame stored")
        robot.token = other
        with _refused(secured, robot, wire.ErrorCode.FORBIDDEN):
            robot.frames(1, 2)
        with _refused(secured, robot, wire.ErrorCode.FORBIDDEN):
            robot.snapshot(1)
        end = robot.end(frame_count=1, snapshot_sequence=0)
        assert isinstance(end, wire.ErrorReply) and end.code is wire.ErrorCode.FORBIDDEN
        assert "someone-else" in end.detail
    assert _stored(sessionmaker_, robot) == (True, 1)  # only the owner's frame
    with sessionmaker_.begin() as db:
        found = maps.find_map_by_name(db, name=data.map_name)
        assert found is not None and found.applied_sessions == 0


def test_auth_map_scoped_key_cannot_write_another_map(
    secured: StreamWorker,
    mint: Callable[..., str],
    sessionmaker_: sessionmaker[Session],
    tiny_rendered: list[RenderedSession],
) -> None:
    """A key scoped to one map opens sessions there and is forbidden on any other map, which is not created; a
    reader key of the map reads its change sets, of another map is forbidden, and no key is unauthorized."""
    home, elsewhere = unique_map("home"), unique_map("elsewhere")
    token = mint(Role.ROBOT, map_name=home)
    with (
        robot_on(_config(secured), on_map(tiny_rendered[0].session, elsewhere), token=token) as robot,
        _refused(secured, robot, wire.ErrorCode.FORBIDDEN),
    ):
        robot.open()
    assert _stored(sessionmaker_, robot) == (False, 0)
    with robot_on(_config(secured), on_map(tiny_rendered[0].session, home), token=token) as robot:
        robot.open()
        robot.frames(0, 1)
        end = robot.end(frame_count=1, snapshot_sequence=0)  # the frame arrived: the barrier lets the end through
    assert isinstance(end, wire.ChangeSetReply) and end.final
    with ZenohPlanner(_config(secured), token=mint(Role.READER, map_name=home)) as planner:
        assert planner.find(home) == []  # the session had no objects
        assert planner.changes(home, end.change_set.session_id) == end.change_set
        for ask in (lambda: planner.find(elsewhere), lambda: planner.changes(elsewhere, end.change_set.session_id)):
            with pytest.raises(PlannerError) as caught:
                ask()
            assert caught.value.code is wire.ErrorCode.FORBIDDEN
    with ZenohPlanner(_config(secured)) as anonymous, pytest.raises(PlannerError) as caught:
        anonymous.changes(home, end.change_set.session_id)
    assert caught.value.code is wire.ErrorCode.UNAUTHORIZED


def test_auth_missing_unknown_revoked_expired_keys_unauthorized(
    secured: StreamWorker,
    mint: Callable[..., str],
    sessionmaker_: sessionmaker[Session],
    tiny_rendered: list[RenderedSession],
) -> None:
    """No token, a made-up token, a revoked key and an expired key are all refused as unauthorized."""
    revoked = mint(Role.ROBOT)
    with sessionmaker_.begin() as db:
        keys.revoke_api_key(db, prefix=revoked.split("_")[1])
    expired = mint(Role.ROBOT, expires_at=datetime.now(UTC) - timedelta(minutes=1))
    data = on_map(tiny_rendered[0].session, unique_map("auth"))
    with robot_on(_config(secured), data) as robot:
        for token in (None, "rsg_000000000000_made-up", revoked, expired):
            robot.token = token
            with _refused(secured, robot, wire.ErrorCode.UNAUTHORIZED):
                robot.open()
    assert _stored(sessionmaker_, robot) == (False, 0)
    with ZenohPlanner(_config(secured), token=revoked) as planner, pytest.raises(PlannerError) as caught:
        planner.find(data.map_name)
    assert caught.value.code is wire.ErrorCode.UNAUTHORIZED


def test_auth_robot_key_streams_its_own_session(
    secured: StreamWorker, mint: Callable[..., str], tiny_rendered: list[RenderedSession]
) -> None:
    """A robot key of the session's robot streams a whole session through the publisher and gets it applied."""
    data = on_map(tiny_rendered[0].session, unique_map("auth"))
    with RobotPublisher(_config(secured), token=mint(Role.ROBOT, robot=data.robot), snapshot_every=10) as robot:
        result = robot.publish(data, parameters=PARAMETERS)
    assert result.final.applied_now and not result.refusals
    assert {n.observation for n in result.final.change_set.new} == {o.symbol for o in data.objects}


def test_token_cache_sees_revocation_after_ttl_and_expiry_at_once(
    sessionmaker_: sessionmaker[Session], mint: Callable[..., str]
) -> None:
    """A cached key still works right after revocation, not after the TTL; expiry needs no new lookup."""
    now = [0.0]
    cache = TokenCache(sessionmaker_, ttl_s=5.0, clock=lambda: now[0])
    token = mint(Role.ROBOT)
    assert cache.key(token) is not None
    with sessionmaker_.begin() as db:
        keys.revoke_api_key(db, prefix=token.split("_")[1])
    now[0] = 4.9
    assert cache.key(token) is not None and cache.lookups == 1
    now[0] = 5.0
    assert cache.key(token) is None and cache.lookups == 2

    soon = mint(Role.ROBOT, expires_at=datetime.now(UTC) + timedelta(seconds=0.5))
    assert cache.key(soon) is not None
    lookups = cache.lookups
    wait_for(lambda: True if cache.key(soon) is None else None, timeout_s=60.0, what="the key to expire")
    assert cache.lookups == lookups  # the cached key's expires_at decided, within the TTL


def test_auth_unauthenticated_end_answered_to_querier_only_not_on_victims_key(
    secured: StreamWorker, mint: Callable[..., str], tiny_rendered: list[RenderedSession]
) -> None:
    """A stranger's end of a robot's session gets its refusal; the robot's change-set key carries only its own."""
    data = on_map(tiny_rendered[0].session, unique_map("victim"))
    with robot_on(_config(secured), data, token=mint(Role.ROBOT, robot=data.robot)) as robot:
        robot.open()
        robot.frames()
        robot.snapshot(1)
        first = robot.next_change()  # the provisional change set of the snapshot
        assert isinstance(first, wire.ChangeSetReply) and not first.final, first
        stranger = Robot(robot.session, data, robot.changes, token=None)
        refused = stranger.end(frame_count=len(data.frames), snapshot_sequence=1)
        assert isinstance(refused, wire.ErrorReply) and refused.code is wire.ErrorCode.UNAUTHORIZED
        final = robot.end(frame_count=len(data.frames), snapshot_sequence=1)
        assert isinstance(final, wire.ChangeSetReply) and final.final
        # Both would have been published on this key by the same service session, in order: the refusal first.
        published = robot.next_change()
        assert isinstance(published, wire.ChangeSetReply) and published.final, published


def test_publisher_bad_or_foreign_key_stops_before_streaming(
    secured: StreamWorker, mint: Callable[..., str], tiny_rendered: list[RenderedSession]
) -> None:
    """A made-up key (unauthorized) or another map's key (forbidden) fails the publish before any session message."""
    data = on_map(tiny_rendered[0].session, unique_map("auth"))
    before = dict(secured.stats.snapshot()["received"])
    for token, code in (
        ("rsg_000000000000_made-up", wire.ErrorCode.UNAUTHORIZED),
        (mint(Role.ROBOT, map_name=unique_map("elsewhere")), wire.ErrorCode.FORBIDDEN),
    ):
        with RobotPublisher(_config(secured), token=token) as robot, pytest.raises(PublishError) as caught:
            robot.publish(data, parameters=PARAMETERS)
        assert caught.value.reply is not None and caught.value.reply.code is code
        assert str(code) in str(caught.value) and "\n" not in str(caught.value)
    received = secured.stats.snapshot()["received"]
    assert all(received.get(part, 0) == before.get(part, 0) for part in ("open", "frames", "objects", "end"))


def test_cli_publish_bad_token_one_line_exit_2(
    secured: StreamWorker, tiny_rendered: list[RenderedSession], tmp_path: Path
) -> None:
    """``react-sg publish --token`` with a made-up key: one line naming the refusal, exit 2, no frame sent."""
    data = on_map(tiny_rendered[0].session, unique_map("auth"))
    dump = write_dump(data, tmp_path / "session_1")
    frames_before = secured.stats.snapshot()["received"].get("frames", 0)
    argv = ["publish", str(dump), "--connect", secured.settings.listen[0], "--token", "rsg_000000000000_made-up"]
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2])}
    result = subprocess.run(
        [sys.executable, "-m", "service.cli", *argv], capture_output=True, text=True, env=env, timeout=300
    )
    lines = result.stderr.strip().splitlines()
    assert result.returncode == 2, result.stderr
    assert len(lines) == 1 and "unauthorized" in lines[0] and "Traceback" not in result.stderr, result.stderr
    assert secured.stats.snapshot()["received"].get("frames", 0) == frames_before

"""API keys on zenoh: every message's token is checked; refused messages store nothing."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from datetime import UTC, datetime, timedelta

import pytest
import zenoh
from sqlalchemy import Engine
from sqlalchemy.orm import Session, sessionmaker

from clients import wire
from clients.planner import PlannerError, ZenohPlanner
from clients.publisher import RobotPublisher
from graph_store import database, keys, maps, sessions
from graph_store.models import Role
from lab.sim.robot import RenderedSession
from service.ingest import Ingestor
from service.settings import ZenohSettings
from service.stream import StreamWorker
from service.stream_auth import TokenCache
from tests.stream.conftest import PARAMETERS, Robot, free_port, on_map, robot_on, unique_map, wait_for

TTL_S = 0.3


@pytest.fixture
def sessionmaker_(engine: Engine) -> sessionmaker[Session]:
    """Committing sessions on the suite's database (keys and maps must be visible to the worker)."""
    return database.make_sessionmaker(engine)


@pytest.fixture
def secured(ingestor: Ingestor, sessionmaker_: sessionmaker[Session]) -> Iterator[ZenohSettings]:
    """A running worker with auth on and a short token cache; yields its settings."""
    settings = ZenohSettings(listen=[f"tcp/127.0.0.1:{free_port()}"], end_wait_s=2.0, token_cache_s=TTL_S)
    with StreamWorker(ingestor, sessionmaker_, settings, auth=True):
        yield settings


@pytest.fixture
def mint(sessionmaker_: sessionmaker[Session], ingestor: Ingestor) -> Callable[..., str]:
    """Create an API key (committed) and return its token: ``mint(Role.ROBOT, robot="a", map_name="m")``."""

    def create(role: Role, *, robot: str | None = None, map_name: str | None = None, **extra: object) -> str:
        with sessionmaker_.begin() as db:
            map_id = None
            if map_name is not None:
                map_id = ingestor.ensure_map(db, map_name, with_images=True).id
            _, token = keys.add_api_key(db, name=f"test-{role.value}", role=role, map_id=map_id, robot=robot, **extra)  # type: ignore[arg-type]
            return token

    return create


def _config(settings: ZenohSettings) -> zenoh.Config:
    return wire.zenoh_config(connect=settings.listen)


def _refusal(robot: Robot) -> wire.ErrorCode:
    reply = robot.next_change()
    assert isinstance(reply, wire.ErrorReply), reply
    return reply.code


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
    secured: ZenohSettings,
    mint: Callable[..., str],
    sessionmaker_: sessionmaker[Session],
    tiny_rendered: list[RenderedSession],
) -> None:
    """A reader key's open, frames and end are forbidden and nothing (not even the map) is stored."""
    data = on_map(tiny_rendered[0].session, unique_map("auth"))
    with robot_on(_config(secured), data, token=mint(Role.READER)) as robot:
        robot.open()
        assert _refusal(robot) is wire.ErrorCode.FORBIDDEN
        robot.frames(0, 1)
        assert _refusal(robot) is wire.ErrorCode.FORBIDDEN
        end = robot.end(frame_count=1, snapshot_sequence=0)
        assert isinstance(end, wire.ErrorReply) and end.code is wire.ErrorCode.FORBIDDEN
    assert _stored(sessionmaker_, robot) == (False, 0)


def test_auth_robot_key_cannot_write_another_robots_session(
    secured: ZenohSettings,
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
        robot.token = other
        robot.frames(1, 2)
        assert _refusal(robot) is wire.ErrorCode.FORBIDDEN
        robot.snapshot(1)
        assert _refusal(robot) is wire.ErrorCode.FORBIDDEN
        end = robot.end(frame_count=1, snapshot_sequence=0)
        assert isinstance(end, wire.ErrorReply) and end.code is wire.ErrorCode.FORBIDDEN
        assert "someone-else" in end.detail
    assert _stored(sessionmaker_, robot) == (True, 1)  # only the owner's frame
    with sessionmaker_.begin() as db:
        found = maps.find_map_by_name(db, name=data.map_name)
        assert found is not None and found.applied_sessions == 0


def test_auth_map_scoped_key_cannot_write_another_map(
    secured: ZenohSettings,
    mint: Callable[..., str],
    sessionmaker_: sessionmaker[Session],
    tiny_rendered: list[RenderedSession],
) -> None:
    """A key scoped to one map opens sessions there and is forbidden on any other map, which is not created."""
    home, elsewhere = unique_map("home"), unique_map("elsewhere")
    token = mint(Role.ROBOT, map_name=home)
    with robot_on(_config(secured), on_map(tiny_rendered[0].session, elsewhere), token=token) as robot:
        robot.open()
        assert _refusal(robot) is wire.ErrorCode.FORBIDDEN
    assert _stored(sessionmaker_, robot) == (False, 0)
    with robot_on(_config(secured), on_map(tiny_rendered[0].session, home), token=token) as robot:
        robot.open()
        robot.frames(0, 1)
        end = robot.end(frame_count=1, snapshot_sequence=0)  # the frame arrived: the barrier lets the end through
    assert isinstance(end, wire.ChangeSetReply) and end.final
    with ZenohPlanner(_config(secured), token=mint(Role.READER, map_name=home)) as planner:
        assert planner.find(home) == []  # the session had no objects
        with pytest.raises(PlannerError) as caught:
            planner.find(elsewhere)
    assert caught.value.code is wire.ErrorCode.FORBIDDEN


def test_auth_missing_unknown_revoked_expired_keys_unauthorized(
    secured: ZenohSettings,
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
            robot.open()
            assert _refusal(robot) is wire.ErrorCode.UNAUTHORIZED, token
    assert _stored(sessionmaker_, robot) == (False, 0)
    with ZenohPlanner(_config(secured), token=revoked) as planner, pytest.raises(PlannerError) as caught:
        planner.find(data.map_name)
    assert caught.value.code is wire.ErrorCode.UNAUTHORIZED


def test_auth_robot_key_streams_its_own_session(
    secured: ZenohSettings, mint: Callable[..., str], tiny_rendered: list[RenderedSession]
) -> None:
    """A robot key of the session's robot streams a whole session through the publisher and gets it applied."""
    data = on_map(tiny_rendered[0].session, unique_map("auth"))
    with RobotPublisher(_config(secured), token=mint(Role.ROBOT, robot=data.robot), snapshot_every=10) as robot:
        result = robot.publish(data, parameters=PARAMETERS)
    assert result.final.applied_now and not result.refusals
    assert {n.observation for n in result.final.new} == {o.symbol for o in data.objects}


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
    wait_for(lambda: True if cache.key(soon) is None else None, timeout_s=5.0, what="the key to expire")
    assert cache.lookups == lookups  # the cached key's expires_at decided, within the TTL

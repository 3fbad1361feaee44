"""Fixtures of the stream tests: a tiny rendered scene with ground truth, free loopback ports, real zenoh.

Every zenoh session here is a peer with multicast scouting off and explicit loopback endpoints, so parallel
test runs never find each other. The stream worker commits through its own database sessions, so each test
uses its own map name instead of the rolled-back ``db`` fixture.
"""

from __future__ import annotations

import time
import uuid
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, replace
from typing import TypeVar

import pytest
import zenoh
from sqlalchemy import Engine
from sqlalchemy.orm import Session, sessionmaker

from graph_store import database, keys
from graph_store.models import Role
from lab.sim.robot import CameraSettings, RenderedSession, RobotSettings, render_session
from lab.sim.scenes import scene_from_name
from react_sg_client import wire
from react_sg_client.publisher import matching
from react_sg_client.session import SessionData
from react_sg_client.wire import SessionParameters, zenoh_config
from service.ingest import Ingestor
from service.settings import ZenohSettings
from service.stream import StreamWorker
from service.views import ViewEmbedder
from tests.helpers import TINY_SCENE, free_port

#: γ under which the ImageNet-only model separates this scene's chair types (0.45-0.8 all do).
GAMMA = 0.6
PARAMETERS = SessionParameters(visual_threshold=GAMMA)
BLOCK = zenoh.CongestionControl.BLOCK
KEYS = wire.Keys()
#: The token cache of the auth-on worker (``secured``): short, so that revocations show within a test.
TOKEN_CACHE_S = 0.3
#: How long an end waits once nothing of its session is queued or being stored (the service's default). An end
#: of a complete session never waits it out; only the end of a session nobody opened does (one test).
END_WAIT_S = 10.0
T = TypeVar("T")


def wait_for(poll: Callable[[], T | None], timeout_s: float = 60.0, what: str = "condition") -> T:
    """Poll until ``poll`` returns something other than None, failing the test at the deadline."""
    deadline = time.monotonic() + timeout_s
    while True:
        value = poll()
        if value is not None:
            return value
        if time.monotonic() >= deadline:
            raise AssertionError(f"timed out after {timeout_s:.0f} s waiting for {what}")
        time.sleep(0.01)


def on_map(data: SessionData, map_name: str) -> SessionData:
    """The same session, on another map (tests share one database, so each uses its own maps)."""
    return replace(data, map_name=map_name)


def unique_map(prefix: str = "tiny") -> str:
    """A map name no other test uses."""
    return f"{prefix}-{uuid.uuid4().hex[:10]}"


@pytest.fixture(scope="session")
def tiny_rendered() -> list[RenderedSession]:
    """Both sessions of the tiny scene at 160×120 with at most four views per object (about a second)."""
    spec = scene_from_name(TINY_SCENE, sessions=2)
    settings = RobotSettings(stop_spacing=1.5, camera=CameraSettings(width=160, height=120), max_views_per_object=4)
    return [render_session(spec, index, settings) for index in range(2)]


@pytest.fixture(scope="session")
def embedder() -> ViewEmbedder:
    """One embedding model for the whole run, loaded up front so no test's deadline includes loading it."""
    embedder = ViewEmbedder("efficientnet-lite0")
    embedder.embedder()
    return embedder


@pytest.fixture
def zenoh_settings() -> ZenohSettings:
    """The worker's zenoh settings: a peer listening on a free loopback port, the default end barrier.

    An end of a complete session is answered once its messages are stored, so a long barrier costs these tests
    nothing. (A short one, 2 s, once let a busy machine turn an end ``incomplete`` while a put still waited for
    the intake's gate; puts now count from their arrival, see test_intake.py.)
    """
    return ZenohSettings(listen=[f"tcp/127.0.0.1:{free_port()}"], end_wait_s=END_WAIT_S)


@pytest.fixture
def ingestor(engine: Engine, embedder: ViewEmbedder) -> Ingestor:
    """An ingestion pipeline on the suite's database."""
    return Ingestor(database.make_sessionmaker(engine), embedder, default_visual_threshold=GAMMA)


@pytest.fixture
def worker(ingestor: Ingestor, engine: Engine, zenoh_settings: ZenohSettings) -> Iterator[StreamWorker]:
    """A running stream worker, auth off (tests/stream/test_auth.py runs its own with auth on)."""
    with StreamWorker(ingestor, database.make_sessionmaker(engine), zenoh_settings, auth=False) as running:
        yield running


@pytest.fixture
def sessionmaker_(engine: Engine) -> sessionmaker[Session]:
    """Committing sessions on the suite's database (keys and maps must be visible to the worker)."""
    return database.make_sessionmaker(engine)


@pytest.fixture
def secured(ingestor: Ingestor, sessionmaker_: sessionmaker[Session]) -> Iterator[StreamWorker]:
    """A running worker with auth on and a short token cache."""
    settings = ZenohSettings(
        listen=[f"tcp/127.0.0.1:{free_port()}"], end_wait_s=END_WAIT_S, token_cache_s=TOKEN_CACHE_S
    )
    with StreamWorker(ingestor, sessionmaker_, settings, auth=True) as worker:
        yield worker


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


@pytest.fixture
def client_config(zenoh_settings: ZenohSettings) -> Callable[[], zenoh.Config]:
    """A factory of client configs connecting to the worker (a fresh object per session: open consumes it)."""
    return lambda: zenoh_config(connect=zenoh_settings.listen)


@dataclass
class Robot:
    """A hand-driven robot: raw puts and end queries on one session's keys, and its change-set key read back.

    Every message it builds carries ``token``.
    """

    session: zenoh.Session
    data: SessionData
    changes: zenoh.Subscriber[zenoh.Handler[zenoh.Sample]]
    token: str | None = None

    def key(self, part: wire.SessionPart) -> str:
        """An inbound key of this robot's session."""
        return KEYS.session(self.data.map_name, self.data.robot, self.data.session_id, part)

    def put(self, part: wire.SessionPart, payload: bytes, attachment: bytes | None = None) -> None:
        """Put raw bytes on one of the session's keys."""
        self.session.put(self.key(part), payload, attachment=attachment, congestion_control=BLOCK)

    def open(self) -> None:
        """Send the opening message."""
        self.put("open", wire.encode(wire.session_open(self.data, parameters=PARAMETERS, token=self.token)))

    def frames(self, start: int = 0, stop: int | None = None) -> None:
        """Send frames ``start:stop``."""
        for frame in self.data.frames[start:stop]:
            self.put("frames", *wire.encode_frame(wire.frame_message(frame, token=self.token)))

    def snapshot(self, sequence: int, up_to_frame: int | None = None) -> None:
        """Send an object-layer snapshot."""
        snapshot = wire.object_layer_snapshot(self.data, sequence=sequence, up_to_frame=up_to_frame, token=self.token)
        self.put("objects", *wire.encode_snapshot(snapshot))

    def end(self, frame_count: int, snapshot_sequence: int) -> wire.ChangeSetReply | wire.ErrorReply:
        """Ask for the end of the session and return the reply."""
        end = wire.SessionEnd(frame_count=frame_count, snapshot_sequence=snapshot_sequence, token=self.token)
        for reply in self.session.get(self.key("end"), payload=wire.encode(end), timeout=120.0):
            sample = reply.ok if reply.ok is not None else reply.err
            assert sample is not None
            return wire.decode_session_reply(sample.payload.to_bytes())
        raise AssertionError("no reply to end")

    def next_change(self) -> wire.ChangeSetReply | wire.ErrorReply:
        """The next message on the session's change-set key (within a deadline)."""
        sample = wait_for(self.changes.try_recv, what=f"a message on {self.changes.key_expr}")
        return wire.decode_session_reply(sample.payload.to_bytes())


@contextmanager
def robot_on(config: zenoh.Config, data: SessionData, token: str | None = None) -> Iterator[Robot]:
    """A hand-driven robot connected to a worker, already listening on its change-set key."""
    with zenoh.open(config) as session:
        changes = session.declare_subscriber(
            KEYS.changes(data.map_name, data.robot, data.session_id), zenoh.handlers.FifoChannel(64)
        )
        robot = Robot(session, data, changes, token)
        # Puts made before the worker's subscription reached this session would be dropped.
        with session.declare_publisher(robot.key("open")) as probe:
            wait_for(lambda: matching(probe) or None, what="the worker's subscription")
        yield robot

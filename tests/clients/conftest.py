"""A real service for the client tests: uvicorn in a thread on the suite's database, auth on, zenoh on loopback.

Sessions here are image-less (classes and positions), so nothing loads the embedding model.
"""

from __future__ import annotations

import uuid
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
from sqlalchemy import Engine

from graph_store import database, keys
from graph_store.models import Role
from lab.fleet.sessions import tiny_session
from react_sg_client.dump import write_dump
from react_sg_client.planner import HttpPlanner
from react_sg_client.schemas import ChangeSetRead
from react_sg_client.session import SessionData
from service.settings import AuthSettings, DatabaseSettings, Settings, ZenohSettings
from tests.helpers import free_port
from tests.viewer.conftest import ServiceThread

#: Objects of the first session; the second sees all but the last (which goes absent), each moved a little.
OBJECTS = 6


@dataclass(frozen=True)
class LiveService:
    """A running service: its HTTP URL, zenoh endpoint, and an API key of each role."""

    url: str
    zenoh_endpoint: str
    tokens: dict[Role, str]

    def planner(self, role: Role = Role.READER) -> HttpPlanner:
        """An HTTP planner with a key of ``role``."""
        return HttpPlanner(self.url, self.tokens[role])


@dataclass(frozen=True)
class SeededMap:
    """A map of the live service with two uploaded sessions and their change sets."""

    name: str
    change_sets: list[ChangeSetRead]


@pytest.fixture(scope="module")
def live_service(database_url: str, engine: Engine, tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveService]:
    """The service, auth on, zenoh listening on a free loopback port; keys of every role."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    settings = Settings(
        database=DatabaseSettings(url=database_url),
        auth=AuthSettings(enabled=True),
        state_dir=tmp_path_factory.mktemp("client-state"),
        zenoh=ZenohSettings(listen=[endpoint], end_wait_s=5.0),
        torch_threads=1,
        preload_model=False,
    )
    with database.make_sessionmaker(engine).begin() as db:
        tokens = {role: keys.add_api_key(db, name=f"client-{role.value}", role=role)[1] for role in Role}
    with ServiceThread(settings) as service:
        yield LiveService(service.url, endpoint, tokens)


def two_sessions(map_name: str) -> list[SessionData]:
    """Two image-less sessions of one robot: the second misses the first's last object and moves the others."""
    return [
        tiny_session(map_name, "spot", "s1", objects=OBJECTS, seed=0),
        tiny_session(map_name, "spot", "s2", objects=OBJECTS - 1, seed=1),
    ]


@pytest.fixture(scope="module")
def seeded(live_service: LiveService, tmp_path_factory: pytest.TempPathFactory) -> SeededMap:
    """A fresh map with both sessions uploaded through the HTTP planner (an admin key: the first upload creates it)."""
    name = f"client-{uuid.uuid4().hex[:8]}"
    tmp: Path = tmp_path_factory.mktemp("client-dumps")
    with live_service.planner(Role.ADMIN) as admin:
        change_sets = [admin.upload(name, write_dump(s, tmp / s.session_id)) for s in two_sessions(name)]
    return SeededMap(name, change_sets)

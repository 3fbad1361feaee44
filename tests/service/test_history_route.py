"""An object's history route (issue 17): one statement on the event loop's read pool, the JSON written by pydantic,
the same entries as the repository's own read, a specific 404 for each thing missing, and a retry when the
database dropped the pool's connections."""

from __future__ import annotations

import uuid
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import Engine, text

from graph_store import database, queries
from lab.fleet.sessions import tarball, tiny_session
from react_sg_client.schemas import HistoryEntryRead, ListRead
from service.app import create_app
from service.settings import AuthSettings, Settings

PROBLEM = "application/problem+json"
READ_BACKENDS = (
    "SELECT pid FROM pg_stat_activity WHERE application_name = 'react-sg reads' AND datname = current_database()"
)


@dataclass(frozen=True)
class TwoMaps:
    client: TestClient
    engine: Engine
    map_name: str
    other_map: str
    object_id: str
    other_object_id: str


def _upload(client: TestClient, map_name: str, session: str, seed: int) -> None:
    body = tarball(tiny_session(map_name, "spot", session, objects=3, seed=seed))
    response = client.post(f"/maps/{map_name}/sessions", content=body, headers={"content-type": "application/gzip"})
    assert response.status_code == 201, response.text


@pytest.fixture
def two_maps(app_settings: Callable[..., Settings]) -> Iterator[TwoMaps]:
    """Two maps: the first with two applied sessions of the same three objects, the second with one."""
    map_name, other = f"hist-{uuid.uuid4().hex[:6]}", f"hist-{uuid.uuid4().hex[:6]}"
    with TestClient(create_app(app_settings(auth=AuthSettings(enabled=False))), raise_server_exceptions=False) as c:
        _upload(c, map_name, "s1", 0)
        _upload(c, map_name, "s2", 1)
        _upload(c, other, "s1", 0)
        object_id = c.get(f"/maps/{map_name}/objects").json()["data"][0]["id"]
        other_id = c.get(f"/maps/{other}/objects").json()["data"][0]["id"]
        yield TwoMaps(c, c.app.state.resources.engine, map_name, other, object_id, other_id)  # type: ignore[attr-defined]


def test_history_route_same_entries_as_repository_read(two_maps: TwoMaps) -> None:
    """The route answers, as JSON of the schema, exactly the entries get_object_history reads in a transaction."""
    response = two_maps.client.get(f"/maps/{two_maps.map_name}/objects/{two_maps.object_id}/history")
    assert response.status_code == 200, response.text
    assert response.headers["content-type"] == "application/json"
    answered = ListRead[HistoryEntryRead].model_validate_json(response.content)
    with database.make_sessionmaker(two_maps.engine).begin() as db:
        stored = queries.get_object_history(db, object_id=uuid.UUID(two_maps.object_id))
    assert answered.count == len(stored) == 2
    assert [(h.session_id, h.sequence, h.state, h.position, h.observation, h.recorded_at) for h in answered.data] == [
        (e.session_id, e.sequence, e.state.value, e.position, e.observation_symbol, e.recorded_at) for e in stored
    ]


@pytest.mark.parametrize("case", ["unknown map", "unknown object", "another map's object"])
def test_history_route_missing_map_or_object_404_naming_it(two_maps: TwoMaps, case: str) -> None:
    """An unknown map, an unknown object and another map's object each get a 404 problem saying which."""
    unknown = str(uuid.uuid4())
    path, needle = {
        "unknown map": (f"/maps/nowhere-{unknown[:6]}/objects/{two_maps.object_id}", f"map 'nowhere-{unknown[:6]}'"),
        "unknown object": (f"/maps/{two_maps.map_name}/objects/{unknown}", f"object {unknown} does not exist"),
        "another map's object": (
            f"/maps/{two_maps.map_name}/objects/{two_maps.other_object_id}",
            f"is not an object of map '{two_maps.map_name}'",
        ),
    }[case]
    response = two_maps.client.get(f"{path}/history")
    assert response.status_code == 404, response.text
    assert response.headers["content-type"].startswith(PROBLEM)
    assert needle in response.json()["detail"], response.json()["detail"]


def test_history_route_answers_after_the_database_dropped_its_pooled_connections(two_maps: TwoMaps) -> None:
    """With no ping before each use, a connection dropped meanwhile costs the read a retry, never an error."""
    path = f"/maps/{two_maps.map_name}/objects/{two_maps.object_id}/history"
    first = two_maps.client.get(path)
    assert first.status_code == 200, first.text
    with two_maps.engine.connect() as connection:
        pooled = set(connection.execute(text(READ_BACKENDS)).scalars())
        assert pooled, "the read pool holds no connection to drop"
        for pid in pooled:
            connection.execute(text("SELECT pg_terminate_backend(:pid)"), {"pid": pid})
    again = two_maps.client.get(path)
    assert again.status_code == 200, again.text
    assert again.content == first.content

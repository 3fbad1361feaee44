"""A map's own model: train in the background on its clusters, switch atomically, keep matching with it."""

from __future__ import annotations

import dataclasses
import json
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from graph_store import maps, queries
from lab.sim.robot import RenderedSession, RobotSettings, render_session
from lab.sim.scenes import scene_from_name
from service.app import create_app
from service.settings import AuthSettings, Settings
from tests.helpers import TINY_SCENE, tarball


@pytest.fixture(scope="module")
def rendered() -> list[RenderedSession]:
    """Two sessions of a small generated room, rendered once."""
    spec = scene_from_name(TINY_SCENE, sessions=2)
    return [render_session(spec, i, RobotSettings(stop_spacing=1.5)) for i in range(2)]


def _renamed(session: RenderedSession, external_id: str) -> bytes:
    """The session's upload tarball under another session id."""
    return tarball(dataclasses.replace(session.session, session_id=external_id))


def _train(client: TestClient, name: str, body: dict[str, object]) -> uuid.UUID:
    """Start the map's training job with ``body``, wait for it and check it is done; returns the map's id."""
    started = client.post(f"/maps/{name}/training", json=body)
    assert started.status_code == 202, started.text
    resources = client.app.state.resources  # type: ignore[attr-defined]
    with resources.sessions.begin() as db:
        map_id = maps.find_map_by_name(db, name=name).id
    job = resources.training.wait(map_id, timeout=240)
    assert job is not None and job.state == "done", job
    return map_id


@pytest.fixture
def client(app_settings: Callable[..., Settings]) -> Iterator[TestClient]:
    """The app with auth off."""
    with TestClient(create_app(app_settings(auth=AuthSettings(enabled=False)))) as test_client:
        yield test_client


def test_training_job_switches_map_model_and_matching_continues(
    client: TestClient, rendered: list[RenderedSession], tmp_path: Path
) -> None:
    """After training, every vector of the map has the new model's dimension and the next session still matches."""
    name = f"train-{uuid.uuid4().hex[:6]}"
    for i, session in enumerate(rendered):
        response = client.post(f"/maps/{name}/sessions", content=_renamed(session, f"s{i}"))
        assert response.status_code == 201, response.text
    before = client.get(f"/maps/{name}").json()["embedding_model"]
    assert client.get(f"/maps/{name}/training").status_code == 404

    map_id = _train(client, name, {"epochs": 1, "input_size": 64, "embedding_dim": 16})
    resources = client.app.state.resources  # type: ignore[attr-defined]
    status = client.get(f"/maps/{name}/training").json()
    assert status["state"] == "done" and status["progress"] == 1.0

    after = client.get(f"/maps/{name}").json()
    assert after["embedding_model"]["dim"] == 16 and after["embedding_model"]["version"] != before["version"]
    assert after["visual_threshold"] == pytest.approx(status["visual_threshold"])
    hits = client.post(f"/maps/{name}/search", json={"vector": [0.0] * 16, "k": 50}).json()
    assert hits["count"] == client.get(f"/maps/{name}/objects").json()["count"]
    assert client.post(f"/maps/{name}/search", json={"vector": [0.0] * 1280}).status_code == 422

    third = client.post(f"/maps/{name}/sessions", content=_renamed(rendered[1], "s2"))
    assert third.status_code == 201, third.text
    assert len(third.json()["matched"]) + len(third.json()["new"]) == len(rendered[1].session.objects)
    with resources.sessions.begin() as db:
        latest = queries.list_change_sets(db, map_id=map_id)[-1]
        model = maps.get_map(db, map_id=map_id).embedding_model
    assert model is not None and latest.embedding_model_id == model.id


def test_node_level_training_job_trains_on_each_object_and_switches_to_the_given_gamma(
    client: TestClient, rendered: list[RenderedSession], tmp_path: Path
) -> None:
    """``objective: node`` trains a head on the objects' view medians; the map takes the γ the request gave."""
    name = f"node-{uuid.uuid4().hex[:6]}"
    response = client.post(f"/maps/{name}/sessions", content=_renamed(rendered[0], "s0"))
    assert response.status_code == 201, response.text
    body = {"epochs": 1, "input_size": 64, "embedding_dim": 16, "objective": "node", "visual_threshold": 0.5}
    map_id = _train(client, name, body)
    after = client.get(f"/maps/{name}").json()
    assert after["embedding_model"]["dim"] == 16 and after["visual_threshold"] == pytest.approx(0.5)
    settings = client.app.state.settings  # type: ignore[attr-defined]
    (card_path,) = (settings.state_dir / "models" / str(map_id)).glob("*.pt.json")
    training = json.loads(card_path.read_text())["training"]
    objects = client.get(f"/maps/{name}/objects").json()["count"]
    assert training["objective"] == "node" and training["nodes"] <= objects
    assert client.post(f"/maps/{name}/training", json={**body, "objective": "pairs"}).status_code == 422


def test_training_with_fewer_than_two_groups_is_422(client: TestClient) -> None:
    """A training request without two identity groups is refused before any thread starts."""
    name = f"empty-{uuid.uuid4().hex[:6]}"
    assert client.post("/maps", json={"name": name}).status_code == 201
    response = client.post(f"/maps/{name}/training", json={"epochs": 1})
    assert response.status_code == 422 and "2 identity groups" in response.json()["detail"]

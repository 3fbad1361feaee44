"""The HTTP API end to end: whole-session uploads of a simulated scene, change sets, where-is, history, export."""

from __future__ import annotations

import dataclasses
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from lab.sim.robot import RenderedSession, RobotSettings, render_session
from lab.sim.scenes import scene_from_name
from service.app import create_app
from service.settings import AuthSettings, Settings
from tests.helpers import TINY_SCENE, tarball

SCENE = TINY_SCENE


@pytest.fixture(scope="module")
def rendered() -> list[RenderedSession]:
    """Two sessions of a small generated room (some objects moved, removed and added), rendered once."""
    spec = scene_from_name(SCENE, sessions=2)
    settings = RobotSettings(stop_spacing=1.5)
    return [render_session(spec, i, settings) for i in range(2)]


@pytest.fixture(scope="module")
def uploads(rendered: list[RenderedSession]) -> list[bytes]:
    """Each session as the tar.gz a robot would upload."""
    return [tarball(r.session) for r in rendered]


@pytest.fixture
def client(app_settings: Callable[..., Settings]) -> Iterator[TestClient]:
    """The app against the suite's database (uploads commit, so each test uses its own map name)."""
    with TestClient(create_app(app_settings(auth=AuthSettings(enabled=False)))) as test_client:
        yield test_client


def _upload(client: TestClient, map_name: str, body: bytes) -> dict:
    response = client.post(f"/maps/{map_name}/sessions", content=body, headers={"content-type": "application/gzip"})
    assert response.status_code == 201, response.text
    return dict(response.json())


def test_upload_two_sessions_change_set_matches_instance_ground_truth(
    client: TestClient, uploads: list[bytes], rendered: list[RenderedSession]
) -> None:
    """Session 2's matched / absent / new agree with the simulator's instance-level truth."""
    map_name = f"room-{uuid.uuid4().hex[:6]}"
    first = _upload(client, map_name, uploads[0])
    assert len(first["new"]) == len(rendered[0].session.objects) and not first["matched"]
    object_of = {n["observation"]: n["object_id"] for n in first["new"]}
    instance_of_object = {object_of[s]: i for s, i in rendered[0].identities.items()}

    second = _upload(client, map_name, uploads[1])
    truth_before, truth_after = set(rendered[0].identities.values()), set(rendered[1].identities.values())
    for match in second["matched"]:
        assert instance_of_object[match["object_id"]] == rendered[1].identities[match["observation"]]
    assert {instance_of_object[a] for a in second["absent"]} == truth_before - truth_after
    assert {rendered[1].identities[n["observation"]] for n in second["new"]} == truth_after - truth_before
    assert len(second["matched"]) == len(truth_before & truth_after)
    # Every decision shows its audit record, react-sg's cues included (the service runs react-sg by default).
    assert all("size_difference" in m and "reason" in m for m in second["matched"])  # the cues' audit fields
    assert all(m["reason"] for m in second["matched"] + second["new"])

    again = _upload(client, map_name, uploads[1])
    assert again == second  # a resent upload is harmless and answers the same


def test_where_history_attributes_follow_the_moved_object(
    client: TestClient, uploads: list[bytes], rendered: list[RenderedSession], tmp_path: Path
) -> None:
    """A matched object answers where-is at its new place, with history and attributes kept over 3 sessions."""
    map_name = f"room-{uuid.uuid4().hex[:6]}"
    first = _upload(client, map_name, uploads[0])
    match_symbol = next(s for s, i in rendered[1].identities.items() if i in set(rendered[0].identities.values()))
    s1_symbol = next(s for s, i in rendered[0].identities.items() if i == rendered[1].identities[match_symbol])
    object_id = next(n["object_id"] for n in first["new"] if n["observation"] == s1_symbol)
    added = client.post(
        f"/maps/{map_name}/objects/{object_id}/attributes", json={"key": "caption", "value": "a chair by the door"}
    )
    assert added.status_code == 201, added.text

    _upload(client, map_name, uploads[1])
    where = client.get(f"/maps/{map_name}/objects/{object_id}").json()
    position = next(o.position for o in rendered[1].session.objects if o.symbol == match_symbol)
    assert where["object"]["state"] == "present" and where["sessions_since_seen"] == 0
    assert where["object"]["position"] == pytest.approx(position.tolist())
    in_room = client.get(f"/maps/{map_name}/objects", params={"room": where["room"]["symbol"]}).json()["data"]
    assert object_id in {o["id"] for o in in_room}
    assert client.get(f"/maps/{map_name}/objects", params={"room": "no such room"}).json()["count"] == 0
    history = client.get(f"/maps/{map_name}/objects/{object_id}/history").json()
    assert [h["sequence"] for h in history["data"]] == [1, 2]
    assert [h["observation"] for h in history["data"]] == [s1_symbol, match_symbol]
    attributes = client.get(f"/maps/{map_name}/objects/{object_id}/attributes").json()["data"]
    caption = next(a for a in attributes if a["key"] == "caption")
    assert caption["value"] == "a chair by the door" and caption["provenance"] == "transferred"

    # A third session, by another robot, sees the room as session 2 left it: the object keeps its attribute.
    third = dataclasses.replace(rendered[1].session, robot="second_robot", session_id="s3")
    third_upload = tarball(third)
    assert object_id in {m["object_id"] for m in _upload(client, map_name, third_upload)["matched"]}
    attributes = client.get(f"/maps/{map_name}/objects/{object_id}/attributes").json()["data"]
    assert any(a["key"] == "caption" and a["provenance"] == "transferred" for a in attributes)
    assert [h["sequence"] for h in client.get(f"/maps/{map_name}/objects/{object_id}/history").json()["data"]] == [
        1,
        2,
        3,
    ]

    sessions = client.get(f"/maps/{map_name}/sessions").json()["data"]
    past = client.get(f"/maps/{map_name}/objects", params={"as_of_session": sessions[0]["id"]}).json()
    assert past["count"] == len(rendered[0].session.objects)
    graph = client.get(f"/maps/{map_name}/sessions/{sessions[1]['id']}/graph").json()
    object_nodes = [n for n in graph["nodes"] if n["layer"] == 2]
    assert len(object_nodes) == len(rendered[1].session.objects)
    node_link = client.get(f"/maps/{map_name}/sessions/{sessions[1]['id']}/graph", params={"format": "node_link"})
    assert any(n.get("object_id") == object_id for n in node_link.json()["nodes"])
    view_ids = client.get(f"/maps/{map_name}/objects/{object_id}/views").json()["data"]
    image = client.get(f"/maps/{map_name}/views/{view_ids[0]}.png")
    assert image.status_code == 200 and image.content.startswith(b"\x89PNG")


def test_upload_not_a_tar_returns_problem_details(client: TestClient) -> None:
    """A body that is not a session archive gets a 422 problem naming what is wrong; nothing is stored."""
    headers = {"content-type": "application/gzip"}
    response = client.post("/maps/broken/sessions", content=b"not a tarball", headers=headers)
    assert response.status_code == 422
    assert response.headers["content-type"].startswith("application/problem+json")
    assert "tar" in response.json()["detail"]
    assert client.get("/maps/broken").status_code == 404


def test_create_map_twice_conflicts_and_unknown_map_is_404(client: TestClient) -> None:
    """Map names are unique (409) and asking for a missing map is a 404 problem."""
    name = f"m-{uuid.uuid4().hex[:6]}"
    assert client.post("/maps", json={"name": name, "visual_threshold": 0.8}).status_code == 201
    conflict = client.post("/maps", json={"name": name})
    assert conflict.status_code == 409 and conflict.json()["title"] == "Conflict"
    assert client.get("/maps/does-not-exist").status_code == 404
    bad = client.post("/maps", json={"name": "x", "colour": "red"})
    assert bad.status_code == 422 and "colour" in bad.json()["detail"]


def test_validation_error_detail_names_field_and_value_truncated(client: TestClient) -> None:
    """A 422's detail names the offending field and quotes its value, cut short when long; a missing one, none."""
    wrong = client.post("/maps", json={"name": "x", "visual_threshold": "far"})
    assert wrong.status_code == 422
    assert wrong.json()["detail"].startswith("body.visual_threshold: "), wrong.json()["detail"]
    assert wrong.json()["detail"].endswith(" (got 'far')"), wrong.json()["detail"]
    long_name = "n" * 5_000
    too_long = client.post("/maps", json={"name": long_name})
    detail = too_long.json()["detail"]
    assert too_long.status_code == 422 and detail.startswith("body.name: ") and detail.endswith("...)"), detail
    assert f"(got '{'n' * 20}" in detail and len(detail) < 300, detail
    missing = client.post("/maps", json={"visual_threshold": 0.5})
    assert missing.status_code == 422 and missing.json()["detail"] == "body.name: Field required"


def test_metrics_count_requests_by_route_template(client: TestClient) -> None:
    """/metrics exposes request counts labelled by route template, not by concrete object id."""
    client.get("/maps/does-not-exist")
    text = client.get("/metrics").text
    assert 'react_http_requests_total{method="GET",route="/maps/{map_name}",status="404"}' in text
    assert "react_sessions_applied_total" in text

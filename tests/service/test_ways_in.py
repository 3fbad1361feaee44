"""Every way in for recorded data gives the same change sets: react-sg ingest, an HTTP upload, react-sg publish.

The sessions are REACT reference folders written from the simulator (no session.json, no intrinsics, class names
only in instance_views.json), so the test also shows that labels come out as class names, not class numbers.
"""

from __future__ import annotations

import uuid
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient

from lab.sim.react_layout import write_react_folder
from lab.sim.robot import CameraSettings, RenderedSession, RobotSettings, render_session
from lab.sim.scenes import scene_from_name
from service import cli
from service.app import create_app
from service.settings import AuthSettings, Settings, ZenohSettings
from tests.helpers import free_port, tar_folder

#: Eight objects; session 2 moves, removes and adds some.
SCENE = "generated:objects=8,size=6x5,seed=5"


@pytest.fixture(scope="module")
def rendered() -> list[RenderedSession]:
    """Both sessions of the small scene at 160×120, at most four views per object (a few seconds)."""
    spec = scene_from_name(SCENE, sessions=2)
    settings = RobotSettings(stop_spacing=1.5, camera=CameraSettings(width=160, height=120), max_views_per_object=4)
    return [render_session(spec, index, settings) for index in range(2)]


@pytest.fixture(scope="module")
def react_folders(rendered: list[RenderedSession], tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    """The sessions as REACT folders ``scans/run_1`` and ``scans/run_2``."""
    root = tmp_path_factory.mktemp("react") / "scans"
    return [write_react_folder(r.session, root / f"run_{i + 1}") for i, r in enumerate(rendered)]


@pytest.fixture
def endpoint() -> str:
    """A loopback zenoh endpoint for the service to listen on."""
    return f"tcp/127.0.0.1:{free_port()}"


@pytest.fixture
def client(app_settings: Callable[..., Settings], endpoint: str) -> Iterator[TestClient]:
    """The service, auth off, with its zenoh worker listening on ``endpoint`` (commits: maps are unique)."""
    settings = app_settings(auth=AuthSettings(enabled=False), zenoh=ZenohSettings(listen=[endpoint], end_wait_s=60.0))
    with TestClient(create_app(settings)) as test_client:
        yield test_client


def _upload(client: TestClient, map_name: str, body: bytes, **params: Any) -> dict[str, Any]:
    response = client.post(f"/maps/{map_name}/sessions", content=body, params=params)
    assert response.status_code == 201, response.text
    return dict(response.json())


def structure(client: TestClient, map_name: str) -> list[dict[str, Any]]:
    """Each applied session's change set with object ids replaced by the (session, observation) that created them."""
    origin: dict[str, tuple[str, str]] = {}
    out = []
    for session in client.get(f"/maps/{map_name}/sessions").json()["data"]:
        changes = client.get(f"/maps/{map_name}/sessions/{session['id']}/changes").json()
        name = session["external_id"]
        for new in changes["new"]:
            origin[new["object_id"]] = (name, new["observation"])
        out.append(
            {
                "session": (session["robot"], name, session["sequence"]),
                "matched": sorted((m["observation"], origin[m["object_id"]]) for m in changes["matched"]),
                "absent": sorted(origin[a] for a in changes["absent"]),
                "new": sorted(n["observation"] for n in changes["new"]),
                "unobserved": sorted(origin[u] for u in changes["unobserved"]),
            }
        )
    return out


@pytest.mark.slow
def test_ways_in_react_folder_ingest_upload_publish_give_identical_change_sets(
    client: TestClient,
    react_folders: list[Path],
    rendered: list[RenderedSession],
    endpoint: str,
    database_url: str,
    public_tmp: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    """ingest, an upload of the folders' tarballs and publish over zenoh give the same change sets, class-named."""
    suffix = uuid.uuid4().hex[:8]
    by_ingest, by_upload, by_publish = (f"{way}-{suffix}" for way in ("ingest", "upload", "publish"))
    monkeypatch.setenv("REACT_DATABASE__URL", database_url)
    paths = [str(folder) for folder in react_folders]
    assert cli.main(["ingest", *paths, "--map", by_ingest, "--state-dir", str(public_tmp)]) == 0
    printed = capsys.readouterr().out
    assert printed.count("REACT folder (backend/dsg.json)") == 2
    for folder in react_folders:
        _upload(client, by_upload, tar_folder(folder))
    assert cli.main(["publish", *paths, "--map", by_publish, "--connect", endpoint, "--end-timeout", "60"]) == 0
    assert "run_2: session" in capsys.readouterr().out

    expected = structure(client, by_ingest)
    assert [s["session"] for s in expected] == [("hydra", "run_1", 1), ("hydra", "run_2", 2)]
    assert expected[1]["matched"] and expected[1]["new"] and expected[1]["absent"]  # a change set worth comparing
    assert structure(client, by_upload) == expected
    assert structure(client, by_publish) == expected

    class_names = {obj.semantic_label for r in rendered for obj in r.session.objects}
    for map_name in (by_ingest, by_upload, by_publish):
        labels = {obj["semantic_label"] for obj in client.get(f"/maps/{map_name}/objects").json()["data"]}
        assert labels == class_names and not any(label.isdecimal() for label in labels)


def test_upload_max_travel_distance_map_default_gates_session_value_wins(
    client: TestClient, react_folders: list[Path]
) -> None:
    """A map's gate stops moved objects from matching; a session's own gate overrides it; GET shows the map's."""
    tarballs = [tar_folder(folder) for folder in react_folders]
    suffix = uuid.uuid4().hex[:8]
    free, gated, overridden = (f"{kind}-{suffix}" for kind in ("free", "gated", "overridden"))
    for name in (gated, overridden):
        assert client.post("/maps", json={"name": name, "max_travel_distance": 0.05}).status_code == 201
    assert client.get(f"/maps/{gated}").json()["max_travel_distance"] == 0.05
    for name in (free, gated):
        _upload(client, name, tarballs[0])
    _upload(client, overridden, tarballs[0], max_travel_distance=50.0)
    without_gate = _upload(client, free, tarballs[1])
    with_gate = _upload(client, gated, tarballs[1])
    session_wins = _upload(client, overridden, tarballs[1], max_travel_distance=50.0)

    moved = [m for m in without_gate["matched"] if m["travel_distance"] > 0.05]
    assert moved, "the scene moves no object farther than the gate: the test would prove nothing"
    assert len(with_gate["matched"]) == len(without_gate["matched"]) - len(moved)
    assert all(m["travel_distance"] <= 0.05 for m in with_gate["matched"])
    assert len(session_wins["matched"]) == len(without_gate["matched"])


def test_upload_spark_dsg_body_is_detected_and_resent_graph_is_one_session(
    client: TestClient, react_folders: list[Path]
) -> None:
    """A Spark-DSG JSON body (no tar) is read as a positions-only session; sending it again changes nothing."""
    body = (react_folders[0] / "backend" / "dsg.json").read_bytes()
    map_name = f"graph-{uuid.uuid4().hex[:8]}"
    first = _upload(client, map_name, body, robot="spot")
    assert first["new"] and not first["matched"]
    assert _upload(client, map_name, body, robot="spot") == first
    sessions = client.get(f"/maps/{map_name}/sessions").json()["data"]
    assert [(s["robot"], s["external_id"][:4]) for s in sessions] == [("spot", "dsg-")]


def test_upload_bad_max_travel_distance_is_a_problem_naming_it(client: TestClient, react_folders: list[Path]) -> None:
    """A negative gate is refused as 422 problem details naming the parameter; no map is created."""
    map_name = f"bad-{uuid.uuid4().hex[:8]}"
    response = client.post(
        f"/maps/{map_name}/sessions", content=tar_folder(react_folders[0]), params={"max_travel_distance": -1}
    )
    assert response.status_code == 422
    assert response.headers["content-type"].startswith("application/problem+json")
    assert "max_travel_distance" in response.json()["detail"]
    assert client.get(f"/maps/{map_name}").status_code == 404

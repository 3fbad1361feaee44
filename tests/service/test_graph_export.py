"""Graph exports against the test service: the map itself now and as of a session, over HTTP and ``react-sg
export``, in every format; each survives a spark-dsg load and save with every object's identity."""

from __future__ import annotations

import uuid
from collections.abc import Callable, Iterator
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import spark_dsg
from fastapi.testclient import TestClient

from graph_store import database, keys, maps
from graph_store.models import Role
from react_sg_client.session import Edge, ObjectNode, SceneNode, SessionData
from react_sg_client.spark_dsg import read_spark_dsg
from service.app import create_app
from service.cli import main
from service.settings import Settings
from tests.helpers import tarball

ROOMS = {"R(0)": ("kitchen", (1.0, 1.0, 0.0)), "R(1)": ("office", (6.0, 1.0, 0.0))}


def _session(session_id: str, positions: dict[int, tuple[float, float, float]], hour: int) -> SessionData:
    """Image-less session: chairs and a table on places p(0) (kitchen) and p(1) (office)."""
    objects = tuple(
        ObjectNode(f"O({i})", "table" if i == 0 else "chair", np.array(xyz)) for i, xyz in sorted(positions.items())
    )
    places = (SceneNode(3, "p(0)", "", np.array([1.0, 1.0, 0.0])), SceneNode(3, "p(1)", "", np.array([6.0, 1.0, 0.0])))
    rooms = tuple(SceneNode(4, symbol, label, np.array(xyz)) for symbol, (label, xyz) in ROOMS.items())
    edges = (
        Edge("p(0)", "p(1)", 5.0),
        Edge("R(0)", "p(0)"),
        Edge("R(1)", "p(1)"),
        *(Edge(o.symbol, "p(0)" if o.position[0] < 3.5 else "p(1)", 0.1) for o in objects),
    )
    start = datetime(2026, 1, 1, tzinfo=UTC) + timedelta(hours=hour)
    return SessionData("m", "spot", session_id, start, objects=objects, places=places, rooms=rooms, edges=edges)


# Session 1: a table and two chairs in the kitchen, one chair in the office. Session 2: the table and the
# office chair are gone, one kitchen chair has moved a little. Now the table was last seen in session 1's
# kitchen R(0), the chairs in session 2's R(0): two rooms of one symbol.
FIRST = _session("s1", {0: (1.0, 1.0, 0.4), 1: (1.5, 0.5, 0.4), 2: (0.5, 1.5, 0.4), 3: (6.0, 1.2, 0.4)}, 0)
SECOND = _session("s2", {1: (1.6, 0.6, 0.4), 2: (0.5, 1.5, 0.4)}, 1)


def _token(database_url: str, role: Role, map_name: str | None = None) -> str:
    """A new API key's token (scoped to ``map_name``, created when it does not exist yet)."""
    engine = database.make_engine(database_url, pool_size=1)
    try:
        with database.make_sessionmaker(engine).begin() as db:
            map_id = None
            if map_name is not None:
                found = maps.find_map_by_name(db, name=map_name)
                map_id = (found or maps.add_map(db, name=map_name, visual_threshold=0.4)).id
            return keys.add_api_key(db, name=f"test-{role.value}", role=role, map_id=map_id)[1]
    finally:
        engine.dispose()


@pytest.fixture
def mapped(
    app_settings: Callable[..., Settings], database_url: str, tmp_path: Path
) -> Iterator[tuple[TestClient, str, dict[str, str], list[dict[str, Any]]]]:
    """The service with auth on and a fresh map holding both sessions: client, map, admin headers, sessions."""
    with TestClient(create_app(app_settings())) as client:
        headers = {"authorization": f"Bearer {_token(database_url, Role.ADMIN)}"}
        map_name = f"export-{uuid.uuid4().hex[:6]}"
        for session in (FIRST, SECOND):
            response = client.post(
                f"/maps/{map_name}/sessions",
                content=tarball(session),
                headers={**headers, "content-type": "application/gzip"},
            )
            assert response.status_code == 201, response.text
        sessions = client.get(f"/maps/{map_name}/sessions", headers=headers).json()["data"]
        yield client, map_name, headers, sessions


def _read_after_spark_dsg(body: bytes, suffix: str, tmp_path: Path) -> SessionData:
    """``body`` loaded and saved again by spark-dsg (JSON to binary, binary to JSON), then imported by us."""
    ours = tmp_path / f"export{suffix}"
    ours.write_bytes(body)
    theirs = tmp_path / ("resaved.sparkdsg" if suffix == ".json" else "resaved.json")
    spark_dsg.DynamicSceneGraph.load(str(ours)).save(str(theirs))
    return read_spark_dsg(theirs)


def _by_id(session: SessionData) -> dict[str, ObjectNode]:
    return {str(o.attributes["object_id"]): o for o in session.objects}


@pytest.mark.parametrize(("format", "suffix"), [("spark_dsg", ".json"), ("sparkdsg", ".sparkdsg")])
def test_map_graph_as_of_session_matches_objects_query_after_spark_dsg_resave(
    mapped: tuple[TestClient, str, dict[str, str], list[dict[str, Any]]], tmp_path: Path, format: str, suffix: str
) -> None:
    """As of session 1 and now, the map export holds the objects query's objects, states, positions and rooms."""
    client, map_name, headers, sessions = mapped
    for params in ({"as_of_session": sessions[0]["id"]}, {}):
        listed = client.get(f"/maps/{map_name}/objects", params=params, headers=headers).json()["data"]
        response = client.get(f"/maps/{map_name}/graph", params={**params, "format": format}, headers=headers)
        assert response.status_code == 200, response.text
        exported = _by_id(_read_after_spark_dsg(response.content, suffix, tmp_path))
        assert set(exported) == {o["id"] for o in listed} and len(listed) == 4
        for obj in listed:
            node = exported[obj["id"]]
            assert node.attributes["state"] == obj["state"] and node.attributes["cluster_id"] == obj["cluster_id"]
            assert node.semantic_label == obj["semantic_label"]
            assert node.position.tolist() == pytest.approx(obj["position"])
            where = client.get(f"/maps/{map_name}/objects/{obj['id']}", headers=headers).json()
            assert node.attributes["room_label"] == where["room"]["semantic_label"]
    absent = sorted(o.semantic_label for o in exported.values() if o.attributes["state"] == "absent")
    assert absent == ["chair", "table"]  # now: the office chair and the table are gone


def test_map_graph_node_link_and_bad_requests(
    mapped: tuple[TestClient, str, dict[str, str], list[dict[str, Any]]], database_url: str
) -> None:
    """node_link joins objects to rooms by id; both as_of kinds at once is 422; another map's key is 403."""
    client, map_name, headers, sessions = mapped
    graph = client.get(f"/maps/{map_name}/graph", params={"format": "node_link"}, headers=headers).json()
    objects = {n["id"]: n for n in graph["nodes"] if n["layer"] == 2}
    rooms = {n["id"]: n for n in graph["nodes"] if n["layer"] == 4}
    # Session 1's kitchen (the table's) and session 2's (the chairs') are two nodes, renumbered apart.
    assert len(objects) == 4 and sorted(r["semantic_label"] for r in rooms.values()) == ["kitchen", "kitchen", "office"]
    assert sorted((r["symbol"], r["session_id"]) for r in rooms.values()) == sorted(
        [("R(0)", sessions[0]["id"]), ("R(0)", sessions[1]["id"]), ("R(1)", sessions[0]["id"])]
    )
    assert len(graph["links"]) == 4
    for link in graph["links"]:
        assert objects[link["target"]]["room"] == link["source"] and link["source"] in rooms
        seen_in = objects[link["target"]]["last_seen_session_id"]
        assert rooms[link["source"]]["session_id"] == seen_in
    both = client.get(
        f"/maps/{map_name}/graph",
        params={"as_of_session": sessions[0]["id"], "as_of": "2026-01-01T00:00:00Z"},
        headers=headers,
    )
    assert both.status_code == 422 and "as_of" in both.json()["detail"]
    elsewhere = _token(database_url, Role.READER, f"other-{uuid.uuid4().hex[:6]}")
    scoped = client.get(f"/maps/{map_name}/graph", headers={"authorization": f"Bearer {elsewhere}"})
    assert scoped.status_code == 403 and "scoped" in scoped.json()["detail"]
    reader = _token(database_url, Role.READER, map_name)
    assert client.get(f"/maps/{map_name}/graph", headers={"authorization": f"Bearer {reader}"}).status_code == 200


def test_session_graph_export_keeps_identities_after_spark_dsg_resave(
    mapped: tuple[TestClient, str, dict[str, str], list[dict[str, Any]]], tmp_path: Path
) -> None:
    """A session's graph, exported and re-saved by spark-dsg, names the object each observation was matched to."""
    client, map_name, headers, sessions = mapped
    changes = client.get(f"/maps/{map_name}/sessions/{sessions[1]['id']}/changes", headers=headers).json()
    matched = {m["observation"]: m["object_id"] for m in changes["matched"]}
    assert len(matched) == 2
    for format, suffix in (("spark_dsg", ".json"), ("sparkdsg", ".sparkdsg")):
        response = client.get(
            f"/maps/{map_name}/sessions/{sessions[1]['id']}/graph", params={"format": format}, headers=headers
        )
        assert response.status_code == 200, response.text
        graph = _read_after_spark_dsg(response.content, suffix, tmp_path)
        assert {o.symbol: o.attributes["object_id"] for o in graph.objects} == matched
        assert {r.semantic_label for r in graph.rooms} == {"kitchen", "office"}


def test_cli_export_as_of_session_equals_http_export(
    mapped: tuple[TestClient, str, dict[str, str], list[dict[str, Any]]],
    database_url: str,
    public_tmp: Path,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    """``react-sg export --as-of-session s1`` writes the map as of session 1, like the HTTP export; errors exit 2."""
    client, map_name, headers, sessions = mapped
    monkeypatch.setenv("REACT_DATABASE__URL", database_url)
    out = tmp_path / "map.sparkdsg"
    argv = ["export", "--map", map_name, "--as-of-session", "s1", "--out", str(out), "--state-dir", str(public_tmp)]
    assert main(argv) == 0
    from_cli = _by_id(read_spark_dsg(out))
    http = client.get(f"/maps/{map_name}/graph", params={"as_of_session": sessions[0]["id"]}, headers=headers)
    from_http = _by_id(_read_after_spark_dsg(http.content, ".json", tmp_path))
    assert set(from_cli) == set(from_http) and len(from_cli) == 4
    for object_id, node in from_cli.items():
        assert node.attributes["state"] == from_http[object_id].attributes["state"] == "present"
        assert node.position.tolist() == from_http[object_id].position.tolist()
    capsys.readouterr()
    for bad, message in (
        (["--map", "no-such-map"], "--map 'no-such-map': no such map"),
        (["--map", map_name, "--as-of-session", "s9"], "--as-of-session 's9': no such session on this map"),
    ):
        assert main(["export", *bad, "--out", str(out), "--state-dir", str(public_tmp)]) == 2
        err = capsys.readouterr().err.strip()
        assert err == f"react-sg export: {message}"

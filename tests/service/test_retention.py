"""Retention (issue 17): a map that keeps only its last sessions' frames still answers, matches and trains as before."""

from __future__ import annotations

import dataclasses
import logging
import re
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient
from sqlalchemy import select

from graph_store import database, keys, maps, queries, reembed
from graph_store import sessions as store_sessions
from graph_store.models import Frame, MappingSession, Role
from graph_store.records import ViewPixels
from lab.sim.robot import RenderedSession, RobotSettings, render_session
from lab.sim.scenes import scene_from_name
from matcher.embedding.preprocessing import crop_view
from react_sg_client.masks import encode_mask
from react_sg_client.wire import encode_png
from service import cli
from service.app import create_app
from service.convert import decode_image, view_mask
from service.pixels import reduced_frame, view_png
from service.rerun_export import RecordingSummary, write_map_recording
from service.retention import apply_retention
from service.settings import AuthSettings, Settings
from tests.helpers import TINY_SCENE, tarball

UUID = re.compile(r"[0-9a-f]{8}-[0-9a-f]{4}-[0-9a-f]{4}-[0-9a-f]{4}-[0-9a-f]{12}")


@pytest.fixture(scope="module")
def rendered() -> list[RenderedSession]:
    """Three sessions of a small generated room (objects moved, removed and added), rendered once."""
    spec = scene_from_name(TINY_SCENE, sessions=3)
    return [render_session(spec, i, RobotSettings(stop_spacing=1.5)) for i in range(3)]


@pytest.fixture(scope="module")
def uploads(rendered: list[RenderedSession]) -> list[bytes]:
    """Each session as the tar.gz a robot would upload, under the ids s0, s1, s2."""
    return [tarball(dataclasses.replace(r.session, session_id=f"s{i}")) for i, r in enumerate(rendered)]


@pytest.fixture
def client(app_settings: Callable[..., Settings]) -> Iterator[TestClient]:
    """The app with auth off (each test uses maps of its own names: uploads commit)."""
    with TestClient(create_app(app_settings(auth=AuthSettings(enabled=False)))) as test_client:
        yield test_client


def _map(client: TestClient, uploads: list[bytes], count: int) -> str:
    """A new map with the first ``count`` sessions uploaded; returns its name."""
    name = f"ret-{uuid.uuid4().hex[:8]}"
    for body in uploads[:count]:
        response = client.post(f"/maps/{name}/sessions", content=body, headers={"content-type": "application/gzip"})
        assert response.status_code == 201, response.text
    return name


def _views(client: TestClient, name: str) -> dict[int, str]:
    """Every view id of the map with the external id of its session."""
    resources = client.app.state.resources  # type: ignore[attr-defined]
    with resources.sessions.begin() as db:
        map_id = maps.find_map_by_name(db, name=name).id  # type: ignore[union-attr]
        sessions = {s.id: s.external_id for s in store_sessions.list_sessions(db, map_id=map_id)}
        return {v.view_id: sessions[v.session_id] for v in reembed.list_map_views(db, map_id=map_id)}


def _answers(client: TestClient, name: str) -> dict[str, Any]:
    """Everything a reader can ask of the map's history and images, as answered now."""
    base = f"/maps/{name}"
    sessions = client.get(f"{base}/sessions").json()["data"]
    objects = client.get(f"{base}/objects").json()["data"]
    answers: dict[str, Any] = {"sessions": sessions, "objects": objects}
    for session in sessions:
        sid = session["id"]
        answers[f"changes {sid}"] = client.get(f"{base}/sessions/{sid}/changes").json()
        answers[f"as_of {sid}"] = client.get(f"{base}/objects", params={"as_of_session": sid}).json()
        graph = client.get(f"{base}/graph", params={"as_of_session": sid, "format": "node_link"}).json()
        graph["graph"]["react_sg"].pop("exported_at")  # the export's own clock, not the map's
        answers[f"graph {sid}"] = graph
        answers[f"trajectory {sid}"] = client.get(f"{base}/sessions/{sid}/trajectory").json()
    for obj in objects:
        oid = obj["id"]
        answers[f"history {oid}"] = client.get(f"{base}/objects/{oid}/history").json()
        answers[f"where {oid}"] = client.get(f"{base}/objects/{oid}").json()
        answers[f"views {oid}"] = client.get(f"{base}/objects/{oid}/views").json()
    answers["clusters"] = client.get(f"{base}/clusters").json()
    for view_id in _views(client, name):
        image = client.get(f"{base}/views/{view_id}.png")
        assert image.status_code == 200, image.text
        answers[f"view {view_id}"] = image.content
    return answers


def _recording(client: TestClient, name: str, out: Path) -> RecordingSummary:
    """The map's rerun recording written to ``out`` (it crops each object's largest view from its frame)."""
    resources = client.app.state.resources  # type: ignore[attr-defined]
    with resources.sessions.begin() as db:
        info = maps.find_map_by_name(db, name=name)
        assert info is not None
        return write_map_recording(db, map_info=info, out=out)


def test_retention_apply_history_views_and_galleries_answer_as_before(
    client: TestClient, uploads: list[bytes], tmp_path: Path
) -> None:
    """Keeping one session's frames: every history, as_of, change set, gallery and view PNG is byte-identical."""
    name = _map(client, uploads, 2)
    before = _answers(client, name)
    recorded = _recording(client, name, tmp_path / "before.rrd")
    policy = client.get(f"/maps/{name}/retention").json()
    assert policy["keep_sessions"] is None and policy["frames_due"] == 0 and policy["frames_dropped"] == 0
    off = client.post(f"/maps/{name}/retention/apply").json()
    assert off["frames_dropped"] == 0  # no policy: today's behaviour, nothing dropped

    resources = client.app.state.resources  # type: ignore[attr-defined]
    with resources.sessions.begin() as db:
        map_id = maps.find_map_by_name(db, name=name).id  # type: ignore[union-attr]
        all_frames = db.scalars(select(Frame.id).join(MappingSession).where(MappingSession.map_id == map_id)).all()
        first_frames = db.scalars(
            select(Frame.id).join(MappingSession).where(MappingSession.map_id == map_id, MappingSession.sequence == 1)
        ).all()
    assert 0 < len(first_frames) < len(all_frames)
    set_to = client.put(f"/maps/{name}/retention", json={"keep_sessions": 1})
    assert set_to.status_code == 200, set_to.text
    assert set_to.json()["frames_due"] == len(first_frames) and set_to.json()["frames_dropped"] == 0

    run = client.post(f"/maps/{name}/retention/apply").json()
    assert run["frames_dropped"] == len(first_frames) and run["keep_sessions"] == 1
    assert run["bytes_dropped"] > 0 and run["kept_bytes"] > 0
    assert _answers(client, name) == before
    assert _recording(client, name, tmp_path / "after.rrd") == recorded and recorded.images > 0

    views = _views(client, name)
    old = next(v for v, s in views.items() if s == "s0")
    new = next(v for v, s in views.items() if s == "s1")
    gone = client.get(f"/maps/{name}/views/{old}/frame.png")
    assert gone.status_code == 410 and gone.headers["content-type"].startswith("application/problem+json")
    assert "retention" in gone.json()["detail"]
    assert client.get(f"/maps/{name}/views/{new}/frame.png").status_code == 200

    again = client.post(f"/maps/{name}/retention/apply").json()
    assert again["frames_dropped"] == 0 and again["bytes_dropped"] == 0 and again["kept_bytes"] == 0
    status = client.get(f"/maps/{name}/retention").json()
    assert status["frames_dropped"] == len(first_frames) and status["frames_due"] == 0
    assert status["frames_kept"] == len(all_frames) - len(first_frames)


def _canonical(client: TestClient, name: str, change_set: dict[str, Any]) -> dict[str, Any]:
    """A change set with object ids replaced by where each object was first seen (session sequence, symbol)."""

    def first_seen(object_id: str | None) -> str | None:
        if object_id is None:
            return None
        history = client.get(f"/maps/{name}/objects/{object_id}/history").json()["data"]
        return f"{history[0]['sequence']}:{history[0]['observation']}"

    members = {
        c["id"]: sorted(str(first_seen(m)) for m in c["members"])
        for c in client.get(f"/maps/{name}/clusters").json()["data"]
    }

    def named(decision: dict[str, Any]) -> dict[str, Any]:
        # A reason names the map cluster by its id: name it by its members instead.
        reason = UUID.sub(lambda m: str(members.get(m.group(0), "?")), decision.get("reason") or "")
        return {**decision, "object_id": first_seen(decision["object_id"]), "reason": reason}

    return {
        "sequence": change_set["sequence"],
        "visual_threshold": change_set["visual_threshold"],
        "total_travel_distance": change_set["total_travel_distance"],
        "matched": sorted((named(m) for m in change_set["matched"]), key=str),
        "new": sorted((named(n) for n in change_set["new"]), key=str),
        "absent": sorted(str(first_seen(a)) for a in change_set["absent"]),
        "unobserved": sorted(str(first_seen(a)) for a in change_set["unobserved"]),
    }


def test_retention_map_matches_later_session_as_unretained_copy(client: TestClient, uploads: list[bytes]) -> None:
    """A map that dropped every frame gets the same change set for its next session as a copy that kept them."""
    kept, retained = _map(client, uploads, 2), _map(client, uploads, 2)
    assert client.put(f"/maps/{retained}/retention", json={"keep_sessions": 0}).status_code == 200
    assert client.post(f"/maps/{retained}/retention/apply").json()["frames_dropped"] > 0
    assert client.get(f"/maps/{retained}/retention").json()["frames_kept"] == 0
    results = {}
    for name in (kept, retained):
        response = client.post(
            f"/maps/{name}/sessions", content=uploads[2], headers={"content-type": "application/gzip"}
        )
        assert response.status_code == 201, response.text
        results[name] = _canonical(client, name, response.json())
    assert results[kept]["matched"] and results[kept] == results[retained]


def test_retention_training_reads_reduced_frames_as_whole_ones_and_job_switches(
    client: TestClient, uploads: list[bytes]
) -> None:
    """Training's inputs from reduced frames equal those from whole ones; the map's model re-embeds them alike; a
    training job on a map without frames finishes and switches the map."""
    name = _map(client, uploads, 1)
    resources = client.app.state.resources  # type: ignore[attr-defined]
    with resources.sessions.begin() as db:
        info = maps.find_map_by_name(db, name=name)
        assert info is not None and info.embedding_model is not None
        view_ids = sorted(_views(client, name))
        before = {v: queries.get_view_pixels(db, map_id=info.id, view_id=v) for v in view_ids}
    assert client.put(f"/maps/{name}/retention", json={"keep_sessions": 0}).status_code == 200
    assert client.post(f"/maps/{name}/retention/apply").json()["frames_dropped"] > 0
    with resources.sessions.begin() as db:
        after = {v: queries.get_view_pixels(db, map_id=info.id, view_id=v) for v in view_ids}
    assert all(p.frame_reduced and not before[v].frame_reduced for v, p in after.items())
    for view_id in view_ids:
        for size in (64, 160):
            square = crop_view(*_input(after[view_id]), size)
            assert np.array_equal(square, crop_view(*_input(before[view_id]), size))

    embedder = resources.embedder.embedder(info.embedding_model)
    from_frames = embedder.embed_views([_input(before[v]) for v in view_ids])
    from_reduced = embedder.embed_views([_input(after[v]) for v in view_ids])
    np.testing.assert_allclose(from_reduced, from_frames, rtol=0, atol=1e-5)

    started = client.post(f"/maps/{name}/training", json={"epochs": 1, "input_size": 64, "embedding_dim": 16})
    assert started.status_code == 202, started.text
    job = resources.training.wait(info.id, timeout=240)
    assert job is not None and job.state == "done", job
    assert client.get(f"/maps/{name}").json()["embedding_model"]["dim"] == 16


def _input(pixels: Any) -> tuple[np.ndarray, np.ndarray]:
    """``(rgb, mask)`` of a stored view as training reads it (``service/training.py``)."""
    return decode_image(pixels.image), view_mask(pixels.mask_box, pixels.mask, pixels.width, pixels.height)


@pytest.mark.parametrize("shape", [(48, 64), (40, 40)])
def test_reduced_frame_gives_each_view_same_square_and_png_as_whole_frame(shape: tuple[int, int]) -> None:
    """Overlapping masks inside the frame and on its borders: the reduced frame gives each view what the whole gave."""
    rng = np.random.default_rng(17)
    height, width = shape
    rgb = rng.integers(0, 256, size=(height, width, 3), dtype=np.uint8)
    views = []
    for box in ((5, 7, 20, 30), (0, 0, 12, height), (width - 9, height - 11, width, height), (0, 3, width, 9)):
        mask = np.zeros((height, width), dtype=bool)
        x0, y0, x1, y1 = box
        mask[y0:y1, x0:x1] = rng.random((y1 - y0, x1 - x0)) < 0.7
        mask[y0, x0] = mask[y1 - 1, x1 - 1] = True  # the box stays the mask's own
        views.append((mask, *encode_mask(mask)))
    reduced = decode_image(reduced_frame(encode_png(rgb), [(box, packed) for _, box, packed in views]))
    covered = np.logical_or.reduce([mask for mask, _, _ in views])
    assert reduced.shape == rgb.shape and not reduced[~covered].any() and np.array_equal(reduced[covered], rgb[covered])
    for mask, box, packed in views:
        for size in (16, 33, 224):
            assert np.array_equal(crop_view(reduced, mask, size), crop_view(rgb, mask, size))
        whole = dict(view_id=0, width=width, height=height, mask_box=box, mask=packed, frame_reduced=False)
        assert view_png(ViewPixels(**whole, image=encode_png(rgb))) == view_png(
            ViewPixels(**{**whole, "frame_reduced": True}, image=encode_png(reduced))
        )


def test_apply_retention_small_batches_log_progress_and_drop_once(
    client: TestClient, uploads: list[bytes], caplog: pytest.LogCaptureFixture
) -> None:
    """One frame per batch drops the same frames, logging each batch; a run right after drops nothing."""
    name = _map(client, uploads, 2)
    resources = client.app.state.resources  # type: ignore[attr-defined]
    with resources.sessions.begin() as db:
        map_id = maps.find_map_by_name(db, name=name).id  # type: ignore[union-attr]
        maps.set_retention(db, map_id=map_id, keep_sessions=1)
        due = db.scalars(
            select(Frame.id).join(MappingSession).where(MappingSession.map_id == map_id, MappingSession.sequence == 1)
        ).all()
    with caplog.at_level(logging.INFO, logger="service.retention"):
        first = apply_retention(resources.sessions, map_id=map_id, batch_frames=1)
    assert first.frames_dropped == len(due) and first.kept_bytes > 0
    progress = [r for r in caplog.records if "frames reduced" in r.getMessage()]
    assert len(progress) == len(due) and f"{len(due)} of {len(due)} frames reduced" in progress[-1].getMessage()
    second = apply_retention(resources.sessions, map_id=map_id, batch_frames=1)
    assert (second.frames_dropped, second.bytes_dropped, second.kept_bytes) == (0, 0, 0)


def _key(database_url: str, role: Role) -> str:
    engine = database.make_engine(database_url, pool_size=1)
    try:
        with database.make_sessionmaker(engine).begin() as db:
            _, token = keys.add_api_key(db, name=f"retention-{role.value}", role=role, robot=None)
            return token
    finally:
        engine.dispose()


def test_retention_routes_admin_only_reader_robot_403(app_settings: Callable[..., Settings], database_url: str) -> None:
    """Reader and robot keys get 403 on every retention route, no key 401; an admin shows, sets and applies."""
    tokens = {role: _key(database_url, role) for role in (Role.READER, Role.ROBOT, Role.ADMIN)}
    name = f"ret-{uuid.uuid4().hex[:8]}"
    with TestClient(create_app(app_settings())) as client:
        admin = {"authorization": f"Bearer {tokens[Role.ADMIN]}"}
        assert client.post("/maps", json={"name": name}, headers=admin).status_code == 201
        calls = [
            ("GET", f"/maps/{name}/retention", None),
            ("PUT", f"/maps/{name}/retention", {"keep_sessions": 3}),
            ("POST", f"/maps/{name}/retention/apply", None),
        ]
        for method, path, body in calls:
            assert client.request(method, path, json=body).status_code == 401
            for role in (Role.READER, Role.ROBOT):
                refused = client.request(method, path, json=body, headers={"authorization": f"Bearer {tokens[role]}"})
                assert refused.status_code == 403, (method, role, refused.text)
                assert refused.headers["content-type"].startswith("application/problem+json")
            assert client.request(method, path, json=body, headers=admin).status_code == 200
        assert client.get(f"/maps/{name}/retention", headers=admin).json()["keep_sessions"] == 3
        bad = client.put(f"/maps/{name}/retention", json={"keep_sessions": -1}, headers=admin)
        assert bad.status_code == 422 and "keep_sessions" in bad.json()["detail"]
        assert client.put(f"/maps/{name}/retention", json={}, headers=admin).status_code == 422
        missing = client.get("/maps/no-such-map/retention", headers=admin)
        assert missing.status_code == 404 and "no-such-map" in missing.json()["detail"]
        off = client.put(f"/maps/{name}/retention", json={"keep_sessions": None}, headers=admin)
        assert off.status_code == 200 and off.json()["keep_sessions"] is None


@pytest.fixture
def cli_env(monkeypatch: pytest.MonkeyPatch, database_url: str) -> None:
    """``react-sg`` run in this process on the suite's database (no upload reader, no model preload)."""
    monkeypatch.setenv("REACT_DATABASE__URL", database_url)
    monkeypatch.setenv("REACT_START_UPLOAD_READER", "false")


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["set", "--map", "m", "--keep-sessions", "-1"], "--keep-sessions -1: must be 0 or more"),
        (["set", "--map", "m", "--keep-sessions", "two"], "--keep-sessions 'two': expected a whole number"),
        (["set", "--map", "m"], "give --keep-sessions N or --keep-all"),
        (["set", "--map", "m", "--keep-sessions", "2", "--keep-all"], "give --keep-sessions N or --keep-all"),
        (["show"], "--map: required"),
        (["apply", "--map", "m", "--batch-frames", "0"], "--batch-frames 0: must be 1 or more"),
    ],
)
def test_cli_retention_bad_arguments_one_line_exit_2_before_database(
    argv: list[str], message: str, tmp_path: Any, capsys: pytest.CaptureFixture[str]
) -> None:
    """Bad policy arguments cost one line on stderr and exit code 2; no state directory or database is touched."""
    state = tmp_path / "state"
    assert cli.main(["retention", "--state-dir", str(state), *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and message in err, err
    assert not state.exists()


def test_cli_retention_set_show_apply_and_unknown_map(
    cli_env: None, engine: Any, tmp_path: Any, capsys: pytest.CaptureFixture[str]
) -> None:
    """set, show and apply print one summary each; an unknown map is one line on stderr and exit code 2."""
    name = f"ret-{uuid.uuid4().hex[:8]}"
    with database.make_sessionmaker(engine).begin() as db:
        maps.ensure_map(db, name=name, visual_threshold=0.4)
    state = ["retention", "--state-dir", str(tmp_path)]
    assert cli.main([*state, "set", "--map", name, "--keep-sessions", "4"]) == 0
    assert f"map {name!r}: keeps the whole frames of the last 4 of 0 sessions" in capsys.readouterr().out
    assert cli.main([*state, "show", "--map", name]) == 0
    assert "0 frames due" in capsys.readouterr().out
    assert cli.main([*state, "apply", "--map", name]) == 0
    assert "0 frames reduced" in capsys.readouterr().out
    assert cli.main([*state, "set", "--map", name, "--keep-all"]) == 0
    assert "keeps every frame" in capsys.readouterr().out
    assert cli.main([*state, "show", "--map", "no-such-map"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "--map 'no-such-map': no such map" in err


def test_retention_after_apply_setting_drops_old_frames_in_background(
    app_settings: Callable[..., Settings], uploads: list[bytes]
) -> None:
    """New maps take the default policy; with ``retention_after_apply`` each applied session triggers it."""
    settings = app_settings(auth=AuthSettings(enabled=False), default_retention_sessions=1, retention_after_apply=True)
    with TestClient(create_app(settings)) as client:
        created = f"ret-{uuid.uuid4().hex[:8]}"
        assert client.post("/maps", json={"name": created}).status_code == 201
        assert client.get(f"/maps/{created}/retention").json()["keep_sessions"] == 1
        worker = client.app.state.resources.retention  # type: ignore[attr-defined]
        assert worker is not None
        name = _map(client, uploads, 1)
        assert worker.wait_idle(timeout_s=120)
        first = client.get(f"/maps/{name}/retention").json()
        assert first["keep_sessions"] == 1 and first["frames_dropped"] == 0 and first["frames_kept"] > 0
        response = client.post(
            f"/maps/{name}/sessions", content=uploads[1], headers={"content-type": "application/gzip"}
        )
        assert response.status_code == 201, response.text
        assert worker.wait_idle(timeout_s=120)
        second = client.get(f"/maps/{name}/retention").json()
        assert second["frames_dropped"] == first["frames_kept"] and second["frames_due"] == 0

"""``react-sg export --format rrd``: a map's history as a rerun recording, read back with rerun's own CLI."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import uuid
from collections.abc import Callable
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from graph_store import database, keys
from graph_store.models import Role
from lab.fleet.sessions import tiny_session
from service.app import create_app
from service.cli import main
from service.settings import Settings
from tests.helpers import tarball

rerun_cli = shutil.which("rerun", path=str(Path(sys.executable).parent))


def _admin(database_url: str) -> dict[str, str]:
    engine = database.make_engine(database_url, pool_size=1)
    try:
        with database.make_sessionmaker(engine).begin() as db:
            token = keys.add_api_key(db, name="test-admin", role=Role.ADMIN)[1]
    finally:
        engine.dispose()
    return {"authorization": f"Bearer {token}"}


def _entities(stats: str) -> dict[str, int]:
    """Entity path -> chunk count, from the "Num chunks per entity" table of ``rerun rrd stats``."""
    table = stats.split("Num chunks per entity", 1)[1].split("\n\n", 1)[0]
    return {m[1]: int(m[2]) for m in re.finditer(r"^(/\S+): (\d+)$", table, re.MULTILINE)}


def _timelines(stats: str) -> set[str]:
    table = stats.split("Num chunks per index", 1)[1].split("\n\n", 1)[0]
    return {m[1] for m in re.finditer(r"^(\w+): \d+$", table, re.MULTILINE)}


@pytest.mark.skipif(rerun_cli is None, reason="rerun-sdk (the [rerun] extra) is not installed")
def test_cli_export_rrd_entities_per_object_and_view_read_back_by_rerun(
    app_settings: Callable[..., Settings],
    database_url: str,
    public_tmp: Path,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    """Two sessions (4 objects, then 3 of them): rerun's stats list one box entity per object, one image entity
    per object seen, the moves and places, on the session and recorded_at timelines; rerun verifies the file."""
    map_name = f"rrd-{uuid.uuid4().hex[:6]}"
    first = tiny_session(map_name, "spot", "s1", objects=4, seed=0, with_images=True, frames=2)
    second = tiny_session(map_name, "spot", "s2", objects=3, seed=1, with_images=True, frames=2)
    with TestClient(create_app(app_settings())) as client:
        headers = _admin(database_url)
        for session in (first, second):
            response = client.post(
                f"/maps/{map_name}/sessions",
                content=tarball(session),
                headers={**headers, "content-type": "application/gzip"},
            )
            assert response.status_code == 201, response.text
        objects = client.get(f"/maps/{map_name}/objects", headers=headers).json()["data"]
    assert len(objects) == 4
    monkeypatch.setenv("REACT_DATABASE__URL", database_url)
    out = tmp_path / "history.rrd"
    assert main(["export", "--map", map_name, "--out", str(out), "--state-dir", str(public_tmp)]) == 0
    assert "2 sessions, 4 objects, 7 view images" in capsys.readouterr().out  # 4 seen in s1, 3 in s2

    assert rerun_cli is not None
    verified = subprocess.run([rerun_cli, "rrd", "verify", str(out)], capture_output=True, text=True)
    assert verified.returncode == 0, verified.stderr
    stats = subprocess.run([rerun_cli, "rrd", "stats", str(out)], capture_output=True, text=True, check=True)
    entities = _entities(stats.stdout)
    boxes = {path.removeprefix("/world/objects/") for path in entities if path.startswith("/world/objects/")}
    images = {path.removeprefix("/views/") for path in entities if path.startswith("/views/")}
    assert boxes == images == {o["id"] for o in objects}
    assert {"/world/moves", "/world/places"} <= set(entities)
    assert {"session", "recorded_at"} <= _timelines(stats.stdout)
    printed = subprocess.run([rerun_cli, "rrd", "print", "-v", str(out)], capture_output=True, text=True)
    assert printed.returncode == 0 and "Boxes3D:labels" in printed.stdout and "Image:buffer" in printed.stdout


def test_cli_export_rrd_with_as_of_refused_one_line_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A recording holds the whole history: --as-of-session with --format rrd is one line, exit 2, no database."""
    state = tmp_path / "state"
    argv = ["export", "--map", "m", "--format", "rrd", "--as-of-session", "s1", "--out", str(tmp_path / "m.rrd")]
    assert main([*argv, "--state-dir", str(state)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "--format rrd" in err and "--as-of-session" in err
    assert not state.exists()


def test_cli_export_rrd_without_rerun_says_how_to_install(tmp_path: Path) -> None:
    """Where rerun cannot be imported, --format rrd says in one line how to install it, exit 2, no traceback."""
    blocker = tmp_path / "blocker"
    blocker.mkdir()
    # A module named rerun that fails to import, first on the path: what an interpreter without the extra sees.
    (blocker / "rerun.py").write_text("raise ImportError('no rerun here')\n")
    repo = Path(__file__).resolve().parents[2]
    env = {**os.environ, "PYTHONPATH": f"{blocker}{os.pathsep}{repo}"}
    out = tmp_path / "m.rrd"
    result = subprocess.run(
        [sys.executable, "-m", "service.cli", "export", "--map", "m", "--out", str(out), "--state-dir", str(tmp_path)],
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
    )
    lines = result.stderr.strip().splitlines()
    assert result.returncode == 2, result.stderr
    assert len(lines) == 1 and "pip install 'rerun-sdk==0.46.*'" in lines[0] and "Traceback" not in result.stderr
    assert not out.exists() and not (tmp_path / "pgdata").exists()

"""react-sg ingest and publish refuse a bad path or file with one line and exit code 2, before any database starts."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


def _folder_without_session(root: Path) -> Path:
    (root / "empty_folder").mkdir()
    return root / "empty_folder"


def _broken_react_folder(root: Path) -> Path:
    folder = root / "lab" / "run_1"
    (folder / "backend").mkdir(parents=True)
    (folder / "instance_views").mkdir()
    (folder / "map_views").mkdir()
    (folder / "backend" / "dsg.json").write_text(json.dumps({"nodes": [], "edges": []}))
    (folder / "map_views" / "map_views.json").write_text("[]")
    (folder / "instance_views" / "instance_views.json").write_text("[{not json")
    return folder


def _escaping_react_folder(root: Path) -> Path:
    folder = _broken_react_folder(root)
    (folder / "map_views" / "map_views.json").write_text(json.dumps([{"map_view_id": 0, "file": "../../secret.png"}]))
    (folder / "instance_views" / "instance_views.json").write_text("[]")
    return folder


def _bad_graph_file(root: Path) -> Path:
    (root / "run.json").write_text('{"nodes": [{"id": 1, "layer": 2}]}')
    return root / "run.json"


def _not_a_session_file(root: Path) -> Path:
    (root / "notes.txt").write_text("hello")
    return root / "notes.txt"


def _missing(root: Path) -> Path:
    return root / "does-not-exist"


CASES = {
    "missing path": (_missing, "no such file or directory"),
    "folder without a session": (_folder_without_session, "not a session folder"),
    "REACT folder with broken JSON": (_broken_react_folder, "instance_views.json: cannot read JSON"),
    "REACT folder with a path leaving it": (_escaping_react_folder, "must be relative"),
    "Spark-DSG file without attributes": (_bad_graph_file, "run.json"),
    "file of another kind": (_not_a_session_file, "not a session file"),
}


def _run(*argv: str, state_dir: Path) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": str(REPO), "REACT_STATE_DIR": str(state_dir)}
    env.pop("REACT_DATABASE__URL", None)  # the embedded server would start in state_dir: it must not
    return subprocess.run(
        [sys.executable, "-m", "service.cli", *argv], capture_output=True, text=True, env=env, timeout=120, check=False
    )


@pytest.mark.parametrize("case", list(CASES))
def test_cli_ingest_bad_input_one_line_exit_two_before_database(case: str, tmp_path: Path) -> None:
    """Each bad input gets one line on stderr naming what is wrong, exit 2, and no pgdata in the state dir."""
    make, message = CASES[case]
    bad = make(tmp_path)
    state = tmp_path / "state"
    result = _run("ingest", str(bad), "--map", "lab", "--state-dir", str(state), state_dir=state)
    lines = result.stderr.strip().splitlines()
    assert result.returncode == 2, result.stderr
    assert len(lines) == 1 and message in lines[0] and "Traceback" not in result.stderr, result.stderr
    assert not (state / "pgdata").exists()


def test_cli_publish_bad_input_one_line_exit_two_before_zenoh(tmp_path: Path) -> None:
    """publish reads every input before it opens zenoh: a folder without a session fails in one line, exit 2."""
    state = tmp_path / "state"
    result = _run("publish", str(_folder_without_session(tmp_path)), "--connect", "tcp/127.0.0.1:1", state_dir=state)
    lines = result.stderr.strip().splitlines()
    assert result.returncode == 2 and len(lines) == 1 and "not a session folder" in lines[0], result.stderr

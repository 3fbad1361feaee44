"""``react-sg ingest`` shows one bar per session that names its stage and counts views, with log lines outside it."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import uuid
from pathlib import Path

from lab.fleet.sessions import tiny_session
from react_sg_client.dump import write_dump

REPO = Path(__file__).resolve().parents[2]


def _screen(stream: str) -> list[str]:
    """The lines a terminal ends up showing: each line's text after its last carriage return, cursor moves out."""
    return [re.sub(r"\x1b\[[0-9;]*[A-Za-z]", "", line.split("\r")[-1]).rstrip() for line in stream.split("\n")]


def test_cli_ingest_progress_per_stage_and_view_logs_outside_bars(database_url: str, tmp_path: Path) -> None:
    """Each session's bar goes storing → embedding views (n/n views) → applied; INFO lines start their own line."""
    map_name = f"progress-{uuid.uuid4().hex[:6]}"
    dumps = [
        write_dump(
            tiny_session(map_name, "spot", name, objects=4, seed=seed, with_images=True, frames=2), tmp_path / name
        )
        for seed, name in enumerate(("s1", "s2"))
    ]
    env = {**os.environ, "PYTHONPATH": str(REPO), "REACT_DATABASE__URL": database_url}
    result = subprocess.run(
        [sys.executable, "-m", "service.cli", "ingest", *map(str, dumps), "--state-dir", str(tmp_path / "state")],
        capture_output=True,
        text=True,
        env=env,
        timeout=600,
    )
    assert result.returncode == 0, result.stderr
    err = result.stderr
    for name in ("s1", "s2"):
        stages = [segment for segment in err.replace("\n", "\r").split("\r") if segment.startswith(f"{name}: ")]
        assert any(s.startswith(f"{name}: storing") for s in stages), stages
        assert any(s.startswith(f"{name}: embedding views") and "4/4" in s for s in stages), stages
        assert any(s.startswith(f"{name}: applied") and "4/4" in s and "view" in s for s in stages), stages
    shown = _screen(err)
    logged = [line for line in shown if " INFO " in line]
    assert sum("embedded 4 views" in line for line in logged) == 2, shown
    # A log line sits on a line of its own, never glued to the end of a bar.
    assert all(line[:4].isdigit() and "%|" not in line for line in logged), logged
    assert [line.split(":")[0] for line in result.stdout.splitlines() if "matched" in line] == ["s1", "s2"]

"""The README's "Use from a planner" example runs as written against a live service, the client from this tree."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

from graph_store.models import Role
from tests.clients.conftest import LiveService, SeededMap

ROOT = Path(__file__).resolve().parents[2]


def planner_example() -> str:
    """The ```python block of the README's "Use from a planner" section."""
    text = (ROOT / "README.md").read_text()
    start = text.index("\n## Use from a planner\n")
    body = text[start : text.index("\n## ", start + 1)]
    (block,) = re.findall(r"```python\n(.*?)```", body, flags=re.DOTALL)
    return block


def test_readme_planner_example_runs_with_only_the_client(
    live_service: LiveService, seeded: SeededMap, tmp_path: Path
) -> None:
    """The example, with the live service's URL, a seeded map and a reader key, prints a chair and a change set."""
    token = tmp_path / "var" / "admin.token"
    token.parent.mkdir()
    token.write_text(live_service.tokens[Role.READER] + "\n")
    # The only edits: the service's URL, the map's name and where the key is.
    script = (
        planner_example()
        .replace("http://127.0.0.1:8000", live_service.url)
        .replace('"flat"', repr(seeded.name))
        .replace('"var/admin.token"', repr(str(token)))
    )
    # This tree's client first on the path, run from a directory that holds no package of this repository.
    env = {**os.environ, "PYTHONPATH": str(ROOT / "clients")}
    result = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, env=env, cwd=tmp_path, timeout=120
    )
    assert result.returncode == 0, result.stderr
    lines = result.stdout.splitlines()
    position = r"\(-?\d+\.\d\d, -?\d+\.\d\d, -?\d+\.\d\d\)"
    assert re.fullmatch(rf"chair at {position} m in frame 'map', no room", lines[0]), lines
    assert lines[1] == "last seen 0 sessions ago, 2 chairs present"
    second = seeded.change_sets[1]
    assert lines[2] == f"{len(second.matched)} matched, {len(second.absent)} absent, {len(second.new)} new"

"""The Docker image's inputs stay true: the runtime lock matches requirements.lock, and no state enters the image."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_runtime_lock_matches_what_the_script_derives() -> None:
    """requirements-runtime.lock is exactly scripts/runtime-lock.py's output for today's pyproject and lock."""
    result = subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "runtime-lock.py")], capture_output=True, text=True, check=True
    )
    assert result.stdout == (ROOT / "requirements-runtime.lock").read_text(), (
        "regenerate: .venv/bin/python scripts/runtime-lock.py > requirements-runtime.lock"
    )
    pins = {line.split("==")[0].lower() for line in result.stdout.splitlines() if "==" in line}
    assert {"torch", "fastapi", "eclipse-zenoh"} <= pins
    assert not pins & {"pytest", "mypy", "ruff", "playwright", "hypothesis", "schemathesis"}


def test_dockerignore_keeps_state_venv_and_history_out() -> None:
    """The build context leaves out the venv, the state dir (admin.token) and .git."""
    ignored = set((ROOT / ".dockerignore").read_text().split())
    assert {".venv", "var", ".git"} <= ignored

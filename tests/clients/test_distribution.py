"""The client distribution stands alone: light imports, a small fresh install, one-line errors for missing extras."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import venv
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
CLIENTS = ROOT / "clients"
#: What a planner or robot imports; none of it may pull in the server's heavy dependencies.
MODULES = (
    "react_sg_client",
    "react_sg_client.planner",
    "react_sg_client.wire",
    "react_sg_client.publisher",
    "react_sg_client.events",
    "react_sg_client.schemas",
    "react_sg_client.readers",
)
HEAVY = ("torch", "pybullet", "sqlalchemy", "fastapi")
#: Imported only when a zenoh session opens or a Spark-DSG graph is read.
OPTIONAL = ("zenoh", "spark_dsg")
LIMIT_MB = 150

_PROBE = f"""
import json, sys
for name in {MODULES!r}:
    __import__(name)
print(json.dumps(sorted(m for m in {HEAVY + OPTIONAL!r} if m in sys.modules)))
"""

_MISSING_EXTRAS = """
import sys
from react_sg_client.errors import MissingExtraError
from react_sg_client.planner import ZenohPlanner
from react_sg_client.spark_dsg import read_spark_dsg
messages = []
for call in (lambda: ZenohPlanner(None).__enter__(), lambda: read_spark_dsg(sys.argv[1])):
    try:
        call()
    except MissingExtraError as exc:
        messages.append(str(exc))
print("\\n".join(messages))
"""


def _loaded(python: str, env: dict[str, str] | None = None) -> list[str]:
    result = subprocess.run([python, "-c", _PROBE], capture_output=True, text=True, env=env, check=True, cwd="/")
    loaded: list[str] = json.loads(result.stdout)
    return loaded


def _size_mb(root: Path) -> float:
    return sum(p.stat().st_size for p in root.rglob("*") if p.is_file() and not p.is_symlink()) / 2**20


def test_client_modules_import_without_heavy_or_optional_dependencies() -> None:
    """Importing the client's modules (here, where everything is installed) loads no torch, pybullet,
    sqlalchemy, fastapi, zenoh or spark_dsg."""
    env = {**os.environ, "PYTHONPATH": str(CLIENTS)}
    assert _loaded(sys.executable, env) == []


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_client_fresh_venv_installs_under_150_mb_and_imports_light(tmp_path: Path) -> None:
    """pip install of the client wheel into a fresh venv adds < 150 MB, also with [zenoh]; nothing heavy imports,
    and a missing extra is one line naming it."""
    wheels = tmp_path / "wheels"
    build = [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", str(wheels)]
    subprocess.run([*build, str(CLIENTS)], check=True, capture_output=True)
    (wheel,) = wheels.glob("react_sg_client-*.whl")
    target = tmp_path / "venv"
    venv.create(target, with_pip=True)
    python = str(target / "bin" / "python")
    before = _size_mb(target)
    pip = [python, "-m", "pip", "install", "-q", "--disable-pip-version-check"]
    subprocess.run([*pip, str(wheel)], check=True, capture_output=True)
    base = _size_mb(target) - before
    assert base < LIMIT_MB, f"the client installs {base:.0f} MB"
    assert _loaded(python) == []
    graph = tmp_path / "graph.sparkdsg"
    graph.write_bytes(b"binary")
    missing = subprocess.run(
        [python, "-c", _MISSING_EXTRAS, str(graph)], capture_output=True, text=True, check=True, cwd="/"
    )
    lines = missing.stdout.splitlines()
    assert len(lines) == 2, missing.stdout + missing.stderr
    assert "pip install 'react-sg-client[zenoh]'" in lines[0]
    assert "pip install 'react-sg-client[spark-dsg]'" in lines[1]

    subprocess.run([*pip, f"{wheel}[zenoh]"], check=True, capture_output=True)
    with_zenoh = _size_mb(target) - before
    assert with_zenoh < LIMIT_MB, f"the client with [zenoh] installs {with_zenoh:.0f} MB"
    assert _loaded(python) == []  # zenoh installed now, and still not imported until a session opens
    print(f"client install: {base:.0f} MB, with [zenoh] {with_zenoh:.0f} MB")  # noqa: T201

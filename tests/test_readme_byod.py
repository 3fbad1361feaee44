"""The README's "Bring your own data" section runs as written: every ```bash block in it, in order.

Each block starts with ``NAME=value`` lines; the harness replaces the values it knows (:data:`PLACEHOLDERS`)
with its own — REACT folders and Hydra graphs written from the simulator, a state dir, a real ``react-sg serve``
process (auth on, the suite's database) — and runs the block with ``bash -euo pipefail`` from the repository
root. Values it does not know stay as the README has them. A block added to the section later (a new
``###`` subsection) is picked up by itself; give its placeholders a value here.
"""

from __future__ import annotations

import os
import re
import shlex
import subprocess
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest
from sqlalchemy import Engine

from graph_store import database, keys
from graph_store.models import Role
from lab.fleet.service_process import ServiceProcess, free_port
from lab.sim.react_layout import write_react_folder
from lab.sim.robot import CameraSettings, RobotSettings, render_session
from lab.sim.scenes import scene_from_name

REPO = Path(__file__).resolve().parents[1]
SECTION = "## Bring your own data"
SCENE = "generated:objects=8,size=6x5,seed=5"
_ASSIGNMENT = re.compile(r"^([A-Z][A-Z0-9_]*)=(.+?)(\s+#.*)?$")


def bash_blocks(readme: str) -> list[str]:
    """The ```bash blocks between the section's heading and the next level-2 heading."""
    _, found, rest = readme.partition(f"\n{SECTION}\n")
    assert found, f"README.md has no {SECTION!r} section"
    body = re.split(r"^## ", rest, maxsplit=1, flags=re.MULTILINE)[0]
    return re.findall(r"^```bash\n(.*?)^```", body, flags=re.MULTILINE | re.DOTALL)


def substitute(block: str, values: dict[str, str]) -> tuple[str, list[str]]:
    """The block with the values of its leading assignments replaced; also the names it assigns there."""
    lines = block.splitlines()
    names = []
    for index, line in enumerate(lines):
        match = _ASSIGNMENT.match(line)
        if match is None:
            break
        names.append(match.group(1))
        if match.group(1) in values:
            lines[index] = f"{match.group(1)}={shlex.quote(values[match.group(1)])}"
    return "\n".join(lines) + "\n", names


def test_readme_bash_blocks_found_and_substituted() -> None:
    """The section has the REACT-folder and Hydra blocks, and each block's placeholders are the leading lines."""
    blocks = bash_blocks((REPO / "README.md").read_text())
    assert len(blocks) >= 3
    script, names = substitute(blocks[0], {"SCANS": "/x y", "MAP": "m"})
    assert names[:2] == ["SCANS", "STATE"] and script.startswith("SCANS='/x y'\n")
    assert "MAP=m\n" in script and "react-sg ingest" in script
    token_block = next(block for block in blocks if "TOKEN=$(cat var/admin.token)" in block)
    assert "TOKEN=secret\n" in substitute(token_block, {"TOKEN": "secret"})[0]


@pytest.fixture(scope="module")
def data(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Two sessions of a small scene as REACT folders (``scans/run_N``) and as bare graphs (``graphs/run_N.json``)."""
    root = tmp_path_factory.mktemp("byod")
    spec = scene_from_name(SCENE, sessions=2)
    settings = RobotSettings(stop_spacing=1.5, camera=CameraSettings(width=160, height=120), max_views_per_object=4)
    (root / "graphs").mkdir()
    for index in range(2):
        folder = write_react_folder(render_session(spec, index, settings).session, root / "scans" / f"run_{index + 1}")
        (root / "graphs" / f"run_{index + 1}.json").write_bytes((folder / "backend" / "dsg.json").read_bytes())
    return {"scans": root / "scans", "graphs": root / "graphs", "state": root / "state"}


@pytest.fixture(scope="module")
def service(database_url: str, tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServiceProcess]:
    """``react-sg serve`` on the suite's database, auth on."""
    state = tmp_path_factory.mktemp("serve")
    process = ServiceProcess(
        state, free_port(), environment={"REACT_AUTH__ENABLED": "true", "REACT_DATABASE__URL": database_url}
    )
    try:
        yield process.start()
    finally:
        process.stop()


@pytest.fixture(scope="module")
def admin_token(engine: Engine) -> str:
    """An admin key of its own on the suite's database (the first admin key, and admin.token, may be another test's)."""
    with database.make_sessionmaker(engine).begin() as db:
        _, token = keys.add_api_key(db, name="readme-byod", role=Role.ADMIN)
    return token


@pytest.mark.slow
def test_readme_bring_your_own_data_blocks_run(
    data: dict[str, Path], service: ServiceProcess, admin_token: str, database_url: str
) -> None:
    """Every bash block of the section exits 0, the ingests say what they detected, no upload is refused."""
    suffix = uuid.uuid4().hex[:6]
    token = admin_token
    values = {
        "SCANS": str(data["scans"]),
        "GRAPHS": str(data["graphs"]),
        "STATE": str(data["state"]),
        "SERVER": service.url,
        "ZENOH": service.zenoh_endpoint,
        "TOKEN": token,
    }
    env = {k: v for k, v in os.environ.items() if not k.startswith("REACT_")}
    # ingest's database: the suite's, instead of an embedded one in STATE (which would start a second server).
    env |= {"PYTHONPATH": str(REPO), "REACT_DATABASE__URL": database_url}
    outputs = []
    for block in bash_blocks((REPO / "README.md").read_text()):
        map_name = next(
            (m.group(2) for line in block.splitlines() if (m := _ASSIGNMENT.match(line)) and m.group(1) == "MAP"), None
        )
        script, _ = substitute(block, {**values, **({"MAP": f"{map_name}_{suffix}"} if map_name else {})})
        result = subprocess.run(
            ["bash", "-euo", "pipefail", "-c", script],
            cwd=REPO,
            env=env,
            capture_output=True,
            text=True,
            timeout=400,
            check=False,
        )
        assert result.returncode == 0, (
            f"README block failed:\n{script}\nstdout:\n{result.stdout}\nstderr:\n{result.stderr}"
        )
        outputs.append(result.stdout)
    everything = "\n".join(outputs)
    assert everything.count("REACT folder (backend/dsg.json)") >= 2
    assert "Spark-DSG JSON graph" in everything
    assert "run_2: session" in everything  # publish printed run_2's change set

"""Two real service processes on one database, robots uploading to both at the same time."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import httpx
import pytest

from graph_store import database
from lab.fleet.scenario import applied_order, fingerprint, replay, robot_sessions
from tests.helpers import free_port, tarball

ROBOTS = 4
PER_ROBOT = 3


def _start(url: str, port: int, state_dir: Path) -> subprocess.Popen[bytes]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("REACT_")}
    env |= {
        "REACT_DATABASE__URL": url,
        "REACT_AUTH__ENABLED": "false",
        "REACT_ZENOH__ENABLED": "false",
        "REACT_STATE_DIR": str(state_dir),
        "REACT_LOG_LEVEL": "WARNING",
    }
    return subprocess.Popen(
        [sys.executable, "-m", "service.cli", "serve", "--port", str(port)],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )


def _wait_healthy(base: str, process: subprocess.Popen[bytes], deadline_s: float = 60.0) -> None:
    deadline = time.monotonic() + deadline_s
    while time.monotonic() < deadline:
        if process.poll() is not None:
            stderr = process.stderr.read().decode(errors="replace") if process.stderr else ""
            raise AssertionError(f"service exited early with {process.returncode}: {stderr[-2000:]}")
        try:
            if httpx.get(f"{base}/health", timeout=2.0).status_code == 200:
                return
        except httpx.TransportError:
            pass
        threading.Event().wait(0.1)
    raise AssertionError(f"service at {base} did not become healthy in time")


@pytest.fixture
def replicas(create_database: Callable[[str], str], public_tmp: Path) -> Iterator[tuple[str, list[str]]]:
    """Two ``react-sg serve`` processes on one fresh database (migrated by whichever starts first)."""
    url = create_database("conc_replicas")
    ports = [free_port(), free_port()]
    processes = [_start(url, port, public_tmp / f"replica-{i}") for i, port in enumerate(ports)]
    bases = [f"http://127.0.0.1:{port}" for port in ports]
    try:
        for base, process in zip(bases, processes, strict=True):
            _wait_healthy(base, process)
        yield url, bases
    finally:
        for process in processes:
            if process.poll() is None:
                process.send_signal(signal.SIGTERM)
        for process in processes:
            _, raw = process.communicate(timeout=60)
            stderr = raw.decode(errors="replace")
            # Any 500 is logged with its traceback: there must be none.
            assert "Traceback" not in stderr, stderr[-4000:]


def test_two_replicas_concurrent_uploads_equal_sequential_replay(
    replicas: tuple[str, list[str]], create_database: Callable[[str], str], tmp_path: Path
) -> None:
    """Robots upload to two replicas at once (one session to both): all 201, state as if applied in sequence order."""
    url, bases = replicas
    map_name = f"replicated-{uuid.uuid4().hex[:6]}"
    per_robot = robot_sessions(map_name, robots=ROBOTS, per_robot=PER_ROBOT, seed=2)
    bodies = [[tarball(d) for d in mine] for mine in per_robot]
    start = threading.Barrier(ROBOTS + 1, timeout=30)

    def upload(client: httpx.Client, body: bytes) -> dict[str, Any]:
        response = client.post(f"/maps/{map_name}/sessions", content=body, headers={"content-type": "application/gzip"})
        assert response.status_code == 201, response.text
        answer: dict[str, Any] = response.json()
        return answer

    def robot(r: int) -> list[dict[str, Any]]:
        # Each robot alternates between the replicas, as a load balancer would send it.
        clients = [httpx.Client(base_url=base, timeout=60.0) for base in bases]
        try:
            start.wait()
            return [upload(clients[(r + k) % 2], body) for k, body in enumerate(bodies[r])]
        finally:
            for client in clients:
                client.close()

    def resend() -> list[dict[str, Any]]:
        # Robot 0's first session also goes to both replicas at once (a retry after a lost answer).
        with httpx.Client(base_url=bases[0], timeout=60.0) as a, httpx.Client(base_url=bases[1], timeout=60.0) as b:
            start.wait()
            with ThreadPoolExecutor(2) as pool:
                return [f.result() for f in [pool.submit(upload, c, bodies[0][0]) for c in (a, b)]]

    with ThreadPoolExecutor(ROBOTS + 1) as pool:
        robots = [pool.submit(robot, r) for r in range(ROBOTS)]
        resent = pool.submit(resend)
        answers = [f.result(timeout=120) for f in robots]
        copies = resent.result(timeout=120)

    assert copies[0] == copies[1] == answers[0][0]
    sequences = sorted(a["sequence"] for mine in answers for a in mine)
    assert sequences == list(range(1, ROBOTS * PER_ROBOT + 1))
    engine = database.make_engine(url, pool_size=1)
    try:
        db = database.make_sessionmaker(engine)
        order = applied_order(db, map_name)
        concurrent = fingerprint(db, map_name)
    finally:
        engine.dispose()
    by_key = {(d.robot, d.session_id): d for mine in per_robot for d in mine}
    assert concurrent == replay(create_database("conc_replicas_replay"), [by_key[key] for key in order])

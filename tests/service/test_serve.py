"""``react-sg serve`` end to end: a real process, its embedded Postgres, /health, SIGTERM, restart on the same data."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import httpx
import pytest
from fastapi.testclient import TestClient

from graph_store import database, maps
from graph_store.embedded import EmbeddedPostgres
from service.app import create_app
from service.settings import Settings
from tests.helpers import free_port


def _wait_healthy(url: str, process: subprocess.Popen[bytes], deadline_s: float = 90.0) -> dict[str, str]:
    deadline = time.monotonic() + deadline_s
    while time.monotonic() < deadline:
        if process.poll() is not None:
            raise AssertionError(f"service exited early with {process.returncode}")
        try:
            response = httpx.get(f"{url}/health", timeout=2.0)
            if response.status_code == 200:
                body: dict[str, str] = response.json()
                return body
        except httpx.TransportError:
            pass
        time.sleep(0.2)
    raise AssertionError("service did not become healthy in time")


def _start(state_dir: Path, port: int) -> subprocess.Popen[bytes]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("REACT_")}
    # The real zenoh worker runs too, on a free port so that parallel runs and a dev service don't collide.
    env["REACT_ZENOH__LISTEN"] = f'["tcp/127.0.0.1:{free_port()}"]'
    return subprocess.Popen(
        [sys.executable, "-m", "service.cli", "serve", "--port", str(port), "--state-dir", str(state_dir)],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )


def _stop(process: subprocess.Popen[bytes]) -> str:
    process.send_signal(signal.SIGTERM)
    _, raw = process.communicate(timeout=60)
    stderr = raw.decode(errors="replace")
    # uvicorn re-raises the signal once its shutdown is complete, so -SIGTERM is a clean exit too.
    assert process.returncode in (0, -signal.SIGTERM), stderr[-2000:]
    assert "Application shutdown complete" in stderr, stderr[-2000:]
    return stderr


@pytest.mark.slow
def test_serve_embedded_health_sigterm_restart_keeps_data(public_tmp: Path) -> None:
    """serve answers /health with versions, stops cleanly on SIGTERM, and a restart finds the same data."""
    state_dir = public_tmp / "state"
    port = free_port()
    process = _start(state_dir, port)
    try:
        health = _wait_healthy(f"http://127.0.0.1:{port}", process)
        token_file = state_dir / "admin.token"
        assert token_file.exists() and (token_file.stat().st_mode & 0o077) == 0
        assert health["status"] == "ok" and health["database"] == "embedded"
        assert health["postgres"].startswith("18") and health["pgvector"].startswith("0.8")
        # Write through the running server's database, as any client of the store would.
        with EmbeddedPostgres(state_dir) as server:
            engine = database.make_engine(server.url, pool_size=1)
            with database.make_sessionmaker(engine).begin() as session:
                maps.add_map(session, name="kept-across-restarts", visual_threshold=1.0)
            engine.dispose()
    finally:
        if process.poll() is None:
            _stop(process)
    assert not (state_dir / "pgdata" / "postmaster.pid").exists(), "the database was not shut down"

    process = _start(state_dir, port)
    try:
        _wait_healthy(f"http://127.0.0.1:{port}", process)
        with EmbeddedPostgres(state_dir) as server:
            engine = database.make_engine(server.url, pool_size=1)
            with database.make_sessionmaker(engine).begin() as session:
                assert maps.find_map_by_name(session, name="kept-across-restarts") is not None
            engine.dispose()
    finally:
        _stop(process)


def test_health_external_database_reports_versions(app_settings: Callable[..., Settings]) -> None:
    """With a database URL configured the app uses that server and says so."""
    with TestClient(create_app(app_settings())) as client:
        response = client.get("/health")
    assert response.status_code == 200
    body = response.json()
    assert body["database"] == "external" and body["postgres"].startswith("18")


def test_unknown_route_returns_problem_details(app_settings: Callable[..., Settings]) -> None:
    """Errors are RFC 9457 problem details, even for routes that do not exist."""
    with TestClient(create_app(app_settings())) as client:
        response = client.get("/no-such-thing")
    assert response.status_code == 404
    assert response.headers["content-type"].startswith("application/problem+json")
    assert response.json()["status"] == 404

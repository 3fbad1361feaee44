"""A real ``react-sg serve`` process on loopback with its embedded Postgres, for fault injection (kill -9).

The state directory must not live under pytest's basetemp (see tests/conftest.py): the embedded server runs as
another user when we are root, and pytest resets that tree to mode 0700.
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
from sqlalchemy import Connection, create_engine, make_url, text

from graph_store import database
from graph_store.embedded import EmbeddedPostgres


def free_port() -> int:
    """A TCP port on loopback that was free a moment ago."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class ServiceProcess:
    """One run of the service on ``port`` with its state (embedded database) in ``state_dir``."""

    state_dir: Path
    port: int
    process: subprocess.Popen[bytes] | None = None
    #: Environment on top of the defaults below (auth off, zenoh on a free port, one torch thread).
    environment: dict[str, str] = field(default_factory=dict)
    zenoh_port: int = field(default_factory=free_port)
    #: Where the service's log goes (appended to across restarts); None discards it.
    log_file: Path | None = None

    @property
    def zenoh_endpoint(self) -> str:
        """The zenoh endpoint the service listens on."""
        return f"tcp/127.0.0.1:{self.zenoh_port}"

    @property
    def url(self) -> str:
        """Base URL of the HTTP API."""
        return f"http://127.0.0.1:{self.port}"

    def start(self, deadline_s: float = 120.0) -> ServiceProcess:
        """Start the process and wait (with a deadline) until /health answers 200."""
        env = {k: v for k, v in os.environ.items() if not k.startswith("REACT_")}
        env["REACT_AUTH__ENABLED"] = "false"
        env["REACT_ZENOH__LISTEN"] = f'["{self.zenoh_endpoint}"]'
        env["REACT_TORCH_THREADS"] = "1"
        env |= self.environment
        command = [sys.executable, "-m", "service.cli", "serve", "--port", str(self.port)]
        with contextlib.ExitStack() as stack:
            log = subprocess.DEVNULL if self.log_file is None else stack.enter_context(self.log_file.open("ab"))
            self.process = subprocess.Popen(
                [*command, "--state-dir", str(self.state_dir)], env=env, stdout=log, stderr=log
            )
        deadline = time.monotonic() + deadline_s
        while time.monotonic() < deadline:
            if self.process.poll() is not None:
                raise AssertionError(f"service exited early with {self.process.returncode}")
            try:
                if httpx.get(f"{self.url}/health", timeout=2.0).status_code == 200:
                    return self
            except httpx.TransportError:
                pass
            time.sleep(0.1)
        raise AssertionError("service did not become healthy in time")

    def kill(self) -> None:
        """kill -9 the service process (its embedded Postgres is a separate daemon and keeps running)."""
        assert self.process is not None
        self.process.send_signal(signal.SIGKILL)
        self.process.wait(timeout=30)

    def stop(self) -> None:
        """A clean stop (SIGTERM), which also stops the embedded Postgres."""
        if self.process is not None and self.process.poll() is None:
            self.process.send_signal(signal.SIGTERM)
            try:
                self.process.wait(timeout=60)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait(timeout=30)

    def postmaster_pid(self) -> int:
        """Pid of the embedded Postgres postmaster (first line of postmaster.pid)."""
        return int((self.state_dir / "pgdata" / "postmaster.pid").read_text().split()[0])

    def shutdown_database(self) -> None:
        """Stop an embedded Postgres left running by a killed service."""
        if (self.state_dir / "pgdata" / "postmaster.pid").exists():
            EmbeddedPostgres(self.state_dir).start().stop()

    def database_url(self) -> str:
        """URL of the service's database: ``REACT_DATABASE__URL`` when given, else its embedded server's."""
        given = self.environment.get("REACT_DATABASE__URL")
        return given or EmbeddedPostgres(self.state_dir).start().url  # start() attaches to a running server

    def create_database(self, name: str) -> str:
        """A new empty database ``name`` on the service's database server; returns its URL."""
        url = database.driver_url(self.database_url())
        admin = create_engine(url, isolation_level="AUTOCOMMIT")
        try:
            with admin.connect() as connection:
                connection.execute(text(f'CREATE DATABASE "{name}"'))
        finally:
            admin.dispose()
        return make_url(url).set(database=name).render_as_string(hide_password=False)

    @contextlib.contextmanager
    def connection(self) -> Iterator[Connection]:
        """A connection to the service's database."""
        engine = database.make_engine(self.database_url(), pool_size=1)
        try:
            with engine.connect() as connection:
                yield connection
        finally:
            engine.dispose()

    def sql(self, query: str, **params: Any) -> list[tuple[Any, ...]]:
        """Rows of a read-only query on the service's embedded database."""
        with self.connection() as connection:
            return [tuple(row) for row in connection.execute(text(query), params)]


#: Per session of a map: its status, its change set rows, and its position-history rows.
CONSISTENCY_SQL = """
SELECT s.external_id, lower(s.status::text), s.sequence,
       (SELECT count(*) FROM change_set c WHERE c.session_id = s.id),
       (SELECT count(*) FROM position_history p WHERE p.session_id = s.id)
FROM session s JOIN map m ON m.id = s.map_id
WHERE m.name = :name ORDER BY s.external_id
"""


def partial_sessions(rows: list[tuple[Any, ...]]) -> list[tuple[Any, ...]]:
    """Sessions that are neither fully applied (status, change set, history) nor not applied at all."""
    bad = []
    for external_id, status, sequence, change_sets, history in rows:
        applied = status == "applied"
        if not (
            (applied and sequence is not None and change_sets == 1 and history > 0)
            or (not applied and sequence is None and change_sets == 0 and history == 0)
        ):
            bad.append((external_id, status, sequence, change_sets, history))
    return bad


def map_summary(url: str, map_name: str) -> list[Any]:
    """What a map knows, independent of object ids: per applied session its verdicts, then objects by position.

    Two maps built from the same sessions in the same order have equal summaries, however the sessions got
    there (uploaded, streamed, resent after a crash).
    """
    sessions = httpx.get(f"{url}/maps/{map_name}/sessions").json()["data"]
    out: list[Any] = []
    for session in sorted(sessions, key=lambda s: s["sequence"]):
        changes = httpx.get(f"{url}/maps/{map_name}/sessions/{session['id']}/changes").json()
        out.append(
            (
                session["external_id"],
                session["sequence"],
                len(changes["matched"]),
                len(changes["absent"]),
                len(changes["new"]),
            )
        )
    objects = httpx.get(f"{url}/maps/{map_name}/objects").json()["data"]
    out += sorted((o["semantic_label"], o["state"], tuple(round(v, 6) for v in o["position"])) for o in objects)
    return out

"""The embedded PostgreSQL of a real ``react-sg serve`` process: it stops with the service and comes back alone.

The wheel counts the processes holding the server in ``pgdata/.handle_pids.json``; a kill -9 used to leave the
killed pid there for good, so every later clean stop left the server running. Every wait below is on an event
(a pid gone, /health answering) with a deadline.
"""

from __future__ import annotations

import json
import os
import signal
import time
from collections.abc import Callable

import httpx
import psutil

from lab.fleet.service_process import ServiceProcess


def _wait_for(condition: Callable[[], bool], what: str, timeout_s: float = 120.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s:.0f} s waiting for {what}")
        time.sleep(0.05)


def _alive(pid: int) -> bool:
    try:
        return psutil.Process(pid).status() != psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return False


def _healthy(service: ServiceProcess) -> bool:
    try:
        return httpx.get(f"{service.url}/health", timeout=5.0).status_code == 200
    except httpx.TransportError:
        return False


def test_embedded_graceful_stop_after_kill9_stops_postgres(service: ServiceProcess) -> None:
    """Killed with -9, restarted, then stopped cleanly: the embedded server stops with it, no handle left behind."""
    service.start()
    service.kill()
    service.start()
    postmaster = service.postmaster_pid()
    service.stop()
    _wait_for(lambda: not _alive(postmaster), "the embedded PostgreSQL to stop with the service")
    handles = service.state_dir / "pgdata" / ".handle_pids.json"
    assert json.loads(handles.read_text()) == []


def test_embedded_shutdown_database_after_kill9_leaks_no_postmaster(service: ServiceProcess) -> None:
    """The tests' teardown after a kill -9 (start a handle, stop it) really stops the server."""
    service.start()
    postmaster = service.postmaster_pid()
    service.kill()
    assert _alive(postmaster)  # a separate daemon: the kill left it running
    service.shutdown_database()
    _wait_for(lambda: not _alive(postmaster), "the teardown to stop the embedded PostgreSQL")


def test_embedded_postgres_killed_under_running_service_restarted_health_recovers(service: ServiceProcess) -> None:
    """kill -9 of the postmaster under a service with the watchdog on: it starts it again, /health answers 200."""
    service.environment["REACT_DATABASE__EMBEDDED_WATCHDOG_S"] = "2"
    service.start()
    postmaster = service.postmaster_pid()
    os.kill(postmaster, signal.SIGKILL)
    _wait_for(lambda: not _alive(postmaster), "the postmaster to die")

    def restarted() -> bool:
        try:
            return service.postmaster_pid() != postmaster and _alive(service.postmaster_pid())
        except (OSError, ValueError, IndexError):
            return False  # the file is being rewritten

    _wait_for(restarted, "the service to start the embedded PostgreSQL again")
    _wait_for(lambda: _healthy(service), "/health to answer 200 again")
    assert httpx.get(f"{service.url}/maps", timeout=30.0).status_code == 200
    assert service.process is not None and service.process.poll() is None  # the same service process

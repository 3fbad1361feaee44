"""kill -9 of the service (and of its database) while sessions are uploaded: after a restart and a resend of what
was not acknowledged, no change set is partial, nothing acknowledged is lost, and the map equals an
uninterrupted run's."""

from __future__ import annotations

import random
import threading
import time
from typing import Any

import httpx
import pytest

from lab.fleet.service_process import CONSISTENCY_SQL, ServiceProcess, map_summary, partial_sessions
from lab.fleet.sessions import tarball, tiny_session

SESSIONS = 4


def _bodies(map_name: str) -> list[bytes]:
    return [tarball(tiny_session(map_name, "spot", f"s{i}", objects=6, seed=i)) for i in range(SESSIONS)]


def _upload_in_order(url: str, map_name: str, bodies: list[bytes], acked: dict[int, dict[str, Any]]) -> None:
    """Upload sessions one after the other, recording each acknowledged change set; stop at the first failure."""
    for index, body in enumerate(bodies):
        if index in acked:
            continue
        try:
            response = httpx.post(f"{url}/maps/{map_name}/sessions", content=body, timeout=30.0)
        except httpx.TransportError:
            return
        if response.status_code != 201:
            return
        acked[index] = response.json()


@pytest.mark.slow
def test_service_kill9_during_uploads_no_partial_no_loss_equals_uninterrupted(service: ServiceProcess) -> None:
    """Three kill -9s at random moments of an upload stream; resending the unacknowledged gives the clean result."""
    rng = random.Random(8)
    map_name, reference = "crash-map", "reference-map"
    bodies = _bodies(map_name)
    acked: dict[int, dict[str, Any]] = {}
    kills = 0
    service.start()
    while kills < 3 and len(acked) < SESSIONS:
        uploader = threading.Thread(target=_upload_in_order, args=(service.url, map_name, bodies, acked))
        uploader.start()
        time.sleep(rng.uniform(0.05, 0.6))  # the fault's moment, drawn at random: not a wait for an event
        service.kill()
        kills += 1
        uploader.join(timeout=60)
        assert not uploader.is_alive()
        before = dict(acked)
        service.start()
        assert not partial_sessions(service.sql(CONSISTENCY_SQL, name=map_name))
        for change_set in before.values():  # acknowledged sessions survived the crash, unchanged
            response = httpx.get(f"{service.url}/maps/{map_name}/sessions/{change_set['session_id']}/changes")
            assert response.status_code == 200 and response.json() == change_set
    _upload_in_order(service.url, map_name, bodies, acked)  # resend what was never acknowledged
    assert sorted(acked) == list(range(SESSIONS))
    _upload_in_order(service.url, reference, _bodies(reference), {})
    assert not partial_sessions(service.sql(CONSISTENCY_SQL, name=map_name))
    assert map_summary(service.url, map_name) == map_summary(service.url, reference)


@pytest.mark.slow
def test_database_kill9_during_upload_answers_problem_details_then_restart_recovers(service: ServiceProcess) -> None:
    """With the embedded Postgres killed, requests get 503/problem answers (never a bare 500 crash) and /health
    says so; a service restart brings the database back with every acknowledged session intact."""
    import os
    import signal

    map_name = "db-crash-map"
    bodies = _bodies(map_name)
    service.start()
    acked: dict[int, dict[str, Any]] = {}
    _upload_in_order(service.url, map_name, bodies[:2], acked)
    assert sorted(acked) == [0, 1]
    os.kill(service.postmaster_pid(), signal.SIGKILL)
    health = httpx.get(f"{service.url}/health", timeout=30.0)
    assert health.status_code == 503 and health.headers["content-type"].startswith("application/problem+json")
    upload = httpx.post(f"{service.url}/maps/{map_name}/sessions", content=bodies[2], timeout=30.0)
    assert upload.status_code == 503 and upload.headers["content-type"].startswith("application/problem+json")
    assert httpx.get(f"{service.url}/maps/{map_name}", timeout=30.0).status_code == 503
    service.kill()  # the documented recovery: restart the service, which restarts its embedded database
    service.start()
    _upload_in_order(service.url, map_name, bodies, acked)
    assert sorted(acked) == list(range(SESSIONS))
    assert not partial_sessions(service.sql(CONSISTENCY_SQL, name=map_name))

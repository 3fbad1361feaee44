"""HTTP planners retry 503 and 429 as Retry-After asks, bounded: against a real HTTP server and the real service."""

from __future__ import annotations

import asyncio
import json
import os
import shutil
import signal
import tempfile
import threading
import uuid
from collections.abc import Iterator
from datetime import UTC, datetime, timedelta
from email.utils import format_datetime
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import pytest

from lab.fleet.service_process import ServiceProcess
from lab.fleet.sessions import tiny_session
from react_sg_client.dump import write_dump
from react_sg_client.planner import AsyncHttpPlanner, HttpPlanner, PlannerError, Retry, retry_after_s
from tests.helpers import free_port

OBJECT_ID = uuid.UUID(int=7)
WHERE = {
    "object": {
        "id": str(OBJECT_ID),
        "cluster_id": str(uuid.UUID(int=8)),
        "semantic_label": "chair",
        "state": "present",
        "position": [1.0, 2.0, 0.0],
        "last_seen_session_id": str(uuid.UUID(int=9)),
    },
    "room": None,
    "last_seen_at": None,
    "sessions_since_seen": 0,
}


class ScriptedServer:
    """A real HTTP server on loopback answering each request with the next scripted (status, headers) pair.

    Past the script it answers 200 with a WhereRead body. ``requests`` counts what arrived.
    """

    def __init__(self, script: list[tuple[int, dict[str, str]]]) -> None:
        self.script = list(script)
        self.requests = 0
        lock = threading.Lock()
        outer = self

        class Handler(BaseHTTPRequestHandler):
            def do_GET(self) -> None:
                with lock:
                    outer.requests += 1
                    status, headers = outer.script.pop(0) if outer.script else (200, {})
                body = json.dumps(WHERE if status == 200 else {"title": "later", "status": status}).encode()
                self.send_response(status)
                self.send_header("content-type", "application/json" if status == 200 else "application/problem+json")
                self.send_header("content-length", str(len(body)))
                for name, value in headers.items():
                    self.send_header(name, value)
                self.end_headers()
                self.wfile.write(body)

            def log_message(self, format: str, *args: object) -> None:
                return  # quiet

        self.server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.url = f"http://127.0.0.1:{self.server.server_address[1]}"
        self.thread = threading.Thread(target=self.server.serve_forever, daemon=True)

    def __enter__(self) -> ScriptedServer:
        self.thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.server.shutdown()
        self.server.server_close()
        self.thread.join(10)


@pytest.fixture
def unavailable_twice() -> Iterator[ScriptedServer]:
    """503 with ``Retry-After: 0`` twice, then the answer."""
    with ScriptedServer([(503, {"Retry-After": "0"}), (503, {"Retry-After": "0"})]) as server:
        yield server


def test_http_planner_503_with_retry_after_retries_then_answers(unavailable_twice: ScriptedServer) -> None:
    """Two 503s asking to retry now, then 200: where answers after three requests."""
    with HttpPlanner(unavailable_twice.url) as planner:
        assert planner.where("m", OBJECT_ID).object.id == OBJECT_ID
    assert unavailable_twice.requests == 3


def test_async_http_planner_503_with_retry_after_retries_then_answers(unavailable_twice: ScriptedServer) -> None:
    """The async planner retries the same way."""

    async def ask() -> uuid.UUID:
        async with AsyncHttpPlanner(unavailable_twice.url) as planner:
            return (await planner.where("m", OBJECT_ID)).object.id

    assert asyncio.run(ask()) == OBJECT_ID
    assert unavailable_twice.requests == 3


def test_http_planner_429_beyond_attempts_raises_the_last_refusal() -> None:
    """Always 429: one try and ``attempts`` retries, then PlannerError with status 429 and the asked wait."""
    with (
        ScriptedServer([(429, {"Retry-After": "0"})] * 10) as server,
        HttpPlanner(server.url, retry=Retry(attempts=2)) as planner,
    ):
        with pytest.raises(PlannerError) as refused:
            planner.where("m", OBJECT_ID)
        assert server.requests == 3
    assert refused.value.status == 429 and refused.value.retry_after_s == 0.0


def test_http_planner_retry_after_longer_than_max_wait_raises_at_once() -> None:
    """A 503 asking for two minutes when the planner waits at most 5 s: no retry, the refusal is raised."""
    with (
        ScriptedServer([(503, {"Retry-After": "120"})]) as server,
        HttpPlanner(server.url, retry=Retry(max_wait_s=5.0)) as planner,
    ):
        with pytest.raises(PlannerError) as refused:
            planner.where("m", OBJECT_ID)
        assert server.requests == 1
    assert refused.value.status == 503 and refused.value.retry_after_s == 120.0


def test_http_planner_other_errors_are_not_retried() -> None:
    """A 500 is raised at once, even with a Retry-After."""
    with ScriptedServer([(500, {"Retry-After": "0"})]) as server, HttpPlanner(server.url) as planner:
        with pytest.raises(PlannerError) as refused:
            planner.where("m", OBJECT_ID)
        assert server.requests == 1 and refused.value.status == 500


def test_retry_after_seconds_and_http_dates_parse_others_none() -> None:
    """Delay-seconds and HTTP dates give seconds (a past date 0); absent or garbage gives None."""
    now = datetime(2026, 12, 17, 12, 0, tzinfo=UTC)
    assert retry_after_s("5") == 5.0
    assert retry_after_s(format_datetime(now + timedelta(seconds=30), usegmt=True), now=now) == 30.0
    assert retry_after_s(format_datetime(now - timedelta(seconds=30), usegmt=True), now=now) == 0.0
    assert retry_after_s(None) is None and retry_after_s("soon") is None and retry_after_s("-3") is None


def test_retry_refuses_a_negative_attempt_count() -> None:
    """Retry(attempts=-1) is refused with a message naming the field."""
    with pytest.raises(ValueError, match="attempts must be >= 0, got -1"):
        Retry(attempts=-1)


@pytest.mark.slow
def test_http_planner_against_service_with_database_down_retries_as_asked_then_raises_503(tmp_path: Path) -> None:
    """The real service with its database killed answers 503 with Retry-After; the planner waits, asks once more
    (the service logs both requests), then raises the refusal with the service's Retry-After."""
    state = Path(tempfile.mkdtemp(prefix="react-retry-"))  # not under basetemp: see tests/conftest.py
    log = tmp_path / "service.log"
    service = ServiceProcess(state / "state", port=free_port(), log_file=log)
    try:
        service.start()
        session = tiny_session("retry-map", "spot", "s1", objects=2)
        with HttpPlanner(service.url) as planner:
            kept = planner.upload("retry-map", write_dump(session, tmp_path / "s1")).new[0].object_id
            assert kept is not None and planner.where("retry-map", kept).object.id == kept
        os.kill(service.postmaster_pid(), signal.SIGKILL)
        path = f"/maps/retry-map/objects/{kept}"
        with (
            HttpPlanner(service.url, retry=Retry(attempts=1, max_wait_s=10.0)) as planner,
            pytest.raises(PlannerError) as refused,
        ):
            planner.where("retry-map", kept)
        assert refused.value.status == 503 and refused.value.retry_after_s is not None
        assert 0 < refused.value.retry_after_s <= 10.0
        refusals = [line for line in log.read_text().splitlines() if f"database unavailable on GET {path}" in line]
        assert len(refusals) == 2, refusals
    finally:
        if service.process is not None:
            service.kill()
        shutil.rmtree(state, ignore_errors=True)

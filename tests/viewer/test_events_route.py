"""``GET /maps/{map}/events``: server-sent events of a map, read by a plain HTTP client against the running service."""

from __future__ import annotations

import json
import queue
import threading
import uuid
from pathlib import Path
from typing import Any

import httpx

from tests.viewer.conftest import Seeded

SHARED = next(p / "shared" for p in Path(__file__).resolve().parents if (p / "shared" / "data").is_dir())
APARTMENT = SHARED / "data" / "spark_dsg" / "apartment_dsg.json"


def _follow(url: str, into: queue.Queue[tuple[str, dict[str, Any]]], stop: threading.Event) -> None:
    """Put each (event, data) of the stream into ``into`` until ``stop`` is set or the stream ends."""
    with httpx.stream("GET", url, timeout=httpx.Timeout(60, read=60)) as response:
        into.put(("status", {"code": response.status_code, "type": response.headers.get("content-type", "")}))
        event = ""
        for line in response.iter_lines():
            if stop.is_set():
                return
            if line.startswith("event: "):
                event = line.removeprefix("event: ")
            elif line.startswith("data: "):
                into.put((event, json.loads(line.removeprefix("data: "))))


def _next(messages: queue.Queue[tuple[str, dict[str, Any]]], wanted: str) -> dict[str, Any]:
    while True:
        event, data = messages.get(timeout=120)
        if event == wanted:
            return data


def test_events_route_upload_applied_reaches_the_open_stream(seeded: Seeded) -> None:
    """A stream opened on a map gets ``ready``, then ``applied`` with the counts of a session uploaded to it."""
    map_name = f"events-{uuid.uuid4().hex[:8]}"
    assert httpx.post(f"{seeded.url}/maps", json={"name": map_name}, timeout=30).status_code == 201
    other = f"events-other-{uuid.uuid4().hex[:8]}"
    assert httpx.post(f"{seeded.url}/maps", json={"name": other}, timeout=30).status_code == 201
    messages: queue.Queue[tuple[str, dict[str, Any]]] = queue.Queue()
    elsewhere: queue.Queue[tuple[str, dict[str, Any]]] = queue.Queue()
    stop = threading.Event()
    readers = [
        threading.Thread(target=_follow, args=(f"{seeded.url}/maps/{map_name}/events", messages, stop), daemon=True),
        threading.Thread(target=_follow, args=(f"{seeded.url}/maps/{other}/events", elsewhere, stop), daemon=True),
    ]
    for reader in readers:
        reader.start()
    try:
        status = _next(messages, "status")
        assert status["code"] == 200 and status["type"].startswith("text/event-stream")
        assert _next(messages, "ready") == {"map": map_name}
        assert _next(elsewhere, "ready") == {"map": other}
        response = httpx.post(
            f"{seeded.url}/maps/{map_name}/sessions",
            content=APARTMENT.read_bytes(),
            headers={"content-type": "application/json"},
            timeout=300,
        )
        assert response.status_code == 201, response.text
        change_set = response.json()
        applied = _next(messages, "applied")
        assert applied["session_id"] == change_set["session_id"] and applied["sequence"] == change_set["sequence"]
        for kind in ("matched", "new", "absent", "unobserved"):
            assert applied[kind] == len(change_set[kind])
        assert all(event != "applied" for event, _ in list(elsewhere.queue))  # scoped to its one map
    finally:
        stop.set()


def test_events_route_unknown_map_is_a_404_problem(seeded: Seeded) -> None:
    """A stream of a map that does not exist is refused with a problem document, not an empty stream."""
    response = httpx.get(f"{seeded.url}/maps/no-such-map-{uuid.uuid4().hex[:6]}/events", timeout=30)
    assert response.status_code == 404
    assert response.headers["content-type"].startswith("application/problem+json")
    assert "does not exist" in response.json()["detail"]

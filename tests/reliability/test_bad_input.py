"""Hand-written bad HTTP input: each gets a clear problem-details error, nothing wrong is stored, the service
stays up. The seeded map has two applied sessions of a tiny scene with images."""

from __future__ import annotations

import io
import json
import tarfile
import tempfile
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient
from PIL import Image

from lab.fleet.sessions import tarball, tiny_session
from react_sg_client.dump import write_dump
from react_sg_client.session import SessionData
from service.app import create_app
from service.settings import AuthSettings, Settings

PROBLEM = "application/problem+json"


@pytest.fixture
def client(app_settings: Callable[..., Settings]) -> Iterator[TestClient]:
    """The app with auth off and small upload limits (64 KiB sent, 256 KiB unpacked) so oversized cases are cheap."""
    settings = app_settings(auth=AuthSettings(enabled=False), max_upload_bytes=64 * 1024, max_unpacked_bytes=256 * 1024)
    with TestClient(create_app(settings), raise_server_exceptions=False) as test_client:
        yield test_client


def _map() -> str:
    return f"bad-{uuid.uuid4().hex[:8]}"


def _problem(response: Any, status: int, *needles: str) -> dict[str, Any]:
    """Assert a problem-details response with this status whose detail mentions every needle."""
    assert response.status_code == status, response.text
    assert response.headers["content-type"].startswith(PROBLEM)
    body: dict[str, Any] = response.json()
    assert body["status"] == status and body["detail"]
    for needle in needles:
        assert needle in body["detail"], body["detail"]
    return body


def _edited_tarball(session: SessionData, edit: Callable[[Path], None]) -> bytes:
    """The session's upload tarball after ``edit`` changed its dump directory."""
    with tempfile.TemporaryDirectory(prefix="react-edit-") as scratch:
        root = write_dump(session, Path(scratch) / "dump")
        edit(root)
        buffer = io.BytesIO()
        with tarfile.open(fileobj=buffer, mode="w:gz") as tar:
            tar.add(root, arcname="dump")
    return buffer.getvalue()


def _nothing_stored(client: TestClient, map_name: str) -> None:
    assert client.get(f"/maps/{map_name}").status_code == 404
    assert client.get("/health").status_code == 200


def _post(client: TestClient, map_name: str, body: bytes) -> Any:
    return client.post(f"/maps/{map_name}/sessions", content=body, headers={"content-type": "application/gzip"})


def test_upload_nan_position_refused_422_nothing_stored(client: TestClient) -> None:
    """An object position of NaN in the dump's graph is refused naming the node and field; no map appears."""

    def poison(root: Path) -> None:
        graph = json.loads((root / "backend" / "dsg.json").read_text())
        graph["nodes"][1]["attributes"]["position"] = [float("nan"), 0.0, float("inf")]
        (root / "backend" / "dsg.json").write_text(json.dumps(graph))

    name = _map()
    response = _post(client, name, _edited_tarball(tiny_session(name, "spot", "s1", with_images=True), poison))
    _problem(response, 422, "nodes[1].attributes.position", "finite")
    _nothing_stored(client, name)


def test_upload_mask_not_fitting_frame_refused_422(client: TestClient) -> None:
    """A mask whose size differs from its frame's is refused naming the mask, before anything is stored."""

    def shrink(root: Path) -> None:
        mask = sorted((root / "instance_views" / "masks").iterdir())[0]
        Image.fromarray(np.zeros((5, 7), dtype=np.uint8), mode="L").save(mask, format="PNG")

    name = _map()
    response = _post(client, name, _edited_tarball(tiny_session(name, "spot", "s1", with_images=True), shrink))
    _problem(response, 422, "masks[0].file", "expected 32×24")
    _nothing_stored(client, name)


def test_upload_over_limit_refused_413_naming_setting(client: TestClient) -> None:
    """A body over REACT_MAX_UPLOAD_BYTES is refused with 413 naming the limit, streamed or declared."""
    name = _map()
    _problem(_post(client, name, b"\0" * (64 * 1024 + 1)), 413, "REACT_MAX_UPLOAD_BYTES")
    _nothing_stored(client, name)


def test_upload_decompression_bomb_refused_413(client: TestClient) -> None:
    """A small gzip that unpacks to far more than the upload limit is refused before it is unpacked."""
    buffer = io.BytesIO()
    with tarfile.open(fileobj=buffer, mode="w:gz") as tar:
        big = tarfile.TarInfo("dump/zeros.bin")
        big.size = 4 * 1024 * 1024
        tar.addfile(big, io.BytesIO(b"\0" * big.size))
    name = _map()
    _problem(_post(client, name, buffer.getvalue()), 413, "unpacks to")
    _nothing_stored(client, name)


@pytest.mark.parametrize("cut", [0.1, 0.5, 0.9, 0.99])
def test_upload_truncated_tarball_refused_422_nothing_stored(client: TestClient, cut: float) -> None:
    """A tarball cut short anywhere is refused with a 422 problem, and no map or session appears."""
    name = _map()
    body = tarball(tiny_session(name, "spot", "s1"))
    _problem(_post(client, name, body[: int(len(body) * cut)]), 422)
    _nothing_stored(client, name)


def test_upload_replayed_is_idempotent_same_change_set_nothing_twice(client: TestClient) -> None:
    """The same upload sent three times answers the same change set and stores one session and one history row."""
    name = _map()
    body = tarball(tiny_session(name, "spot", "s1"))
    answers = [_post(client, name, body) for _ in range(3)]
    assert [a.status_code for a in answers] == [201, 201, 201]
    assert answers[0].json() == answers[1].json() == answers[2].json()
    assert client.get(f"/maps/{name}/sessions").json()["count"] == 1
    object_id = answers[0].json()["new"][0]["object_id"]
    assert client.get(f"/maps/{name}/objects/{object_id}/history").json()["count"] == 1


def test_session_of_another_map_or_unknown_is_404(client: TestClient) -> None:
    """A session id asked under a map it does not belong to, or one that never existed, is a 404 problem."""
    first, second = _map(), _map()
    session_id = _post(client, first, tarball(tiny_session(first, "spot", "s1"))).json()["session_id"]
    _post(client, second, tarball(tiny_session(second, "spot", "s1")))
    for path in ("", "/changes", "/graph"):
        _problem(client.get(f"/maps/{second}/sessions/{session_id}{path}"), 404, "is not a session of map")
        _problem(client.get(f"/maps/{second}/sessions/{uuid.uuid4()}{path}"), 404, "does not exist")
    _problem(client.get(f"/maps/{second}/sessions/not-a-uuid"), 422, "session_id")
    assert client.get(f"/maps/{first}/sessions/{session_id}").status_code == 200


def test_search_wrong_dimension_or_non_finite_vector_is_422(client: TestClient) -> None:
    """A search vector of the wrong dimension names both dimensions; NaN or infinity is refused as invalid."""
    name = _map()
    _post(client, name, tarball(tiny_session(name, "spot", "s1", with_images=True)))
    dim = client.get(f"/maps/{name}").json()["embedding_model"]["dim"]
    _problem(client.post(f"/maps/{name}/search", json={"vector": [0.1] * (dim + 1)}), 422, str(dim + 1), str(dim))
    for bad in (b"NaN", b"Infinity", b"-Infinity"):
        content = b'{"vector": [' + b"0.0, " * (dim - 1) + bad + b"]}"
        response = client.post(f"/maps/{name}/search", content=content, headers={"content-type": "application/json"})
        _problem(response, 422, "finite")
    assert client.post(f"/maps/{name}/search", json={"vector": [0.1] * dim}).status_code == 200


@pytest.mark.parametrize(
    ("method", "path", "body"),
    [
        ("get", "/maps/%00", None),
        ("get", "/maps/{map}/objects?label=chair%00", None),
        ("get", "/maps/{map}/objects?room=%00", None),
        ("post", "/maps", {"name": "ok-name", "description": "nul\x00"}),
        ("post", "/maps/{map}/objects/{object}/attributes", {"key": "caption", "value": {"text": "a\x00b"}}),
        ("post", "/maps/{map}/objects/{object}/attributes", {"key": "k\x00", "value": 1}),
        ("post", "/maps/{map}/search", {"vector": [1.0], "attribute": "clip\x00"}),
        ("get", "/maps/{map}/views/99999999999999999999.png", None),
        ("get", "/maps/{map}/objects?offset=99999999999999999999", None),
    ],
)
def test_unstorable_text_or_out_of_range_ids_are_422(
    client: TestClient, method: str, path: str, body: dict[str, Any] | None
) -> None:
    """NUL characters anywhere in a URL or body, and ids beyond bigint, are 422 problems instead of SQL errors."""
    name = _map()
    first = _post(client, name, tarball(tiny_session(name, "spot", "s1"))).json()
    url = path.format(map=name, object=first["new"][0]["object_id"])
    response = client.get(url) if method == "get" else client.post(url, json=body)
    _problem(response, 422)
    assert client.get(f"/maps/{name}/objects/{first['new'][0]['object_id']}/attributes").json()["count"] == 0
    assert client.get("/health").status_code == 200


def test_upload_under_overlong_map_name_refused_422(client: TestClient) -> None:
    """A map name longer than the store keeps (200) is refused as invalid, not failed inside SQL."""
    name = "m" * 201
    _problem(_post(client, name, tarball(tiny_session("x", "spot", "s1"))), 422, "at most 200")
    assert client.get("/maps").json()["count"] >= 0


def test_attribute_nan_value_refused_nothing_stored(client: TestClient) -> None:
    """An attribute whose JSON value holds NaN is refused naming the path; the object keeps no attribute."""
    name = _map()
    object_id = _post(client, name, tarball(tiny_session(name, "spot", "s1"))).json()["new"][0]["object_id"]
    content = b'{"key": "score", "value": {"p": [1.0, NaN]}}'
    url = f"/maps/{name}/objects/{object_id}/attributes"
    _problem(client.post(url, content=content, headers={"content-type": "application/json"}), 422, "value.p[1]")
    assert client.get(url).json()["count"] == 0

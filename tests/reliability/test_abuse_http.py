"""Hostile HTTP input (issue 14): work bounded before auth and before unpacking, no reads across maps, map names
one rule everywhere, racing resends, and the smaller holes. Each case was open before the fix."""

from __future__ import annotations

import gzip
import io
import json
import logging
import shutil
import tarfile
import tempfile
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import text

from graph_store import database, keys, maps
from graph_store.models import Role
from lab.fleet.sessions import tarball, tiny_session
from react_sg_client.dump import write_dump
from react_sg_client.session import SessionData
from service.app import create_app
from service.matching import apply_session
from service.settings import AuthSettings, DatabaseSettings, Settings, ZenohSettings

PROBLEM = "application/problem+json"


def _key(database_url: str, role: Role, *, map_name: str | None = None, robot: str | None = None) -> str:
    engine = database.make_engine(database_url, pool_size=1)
    try:
        with database.make_sessionmaker(engine).begin() as db:
            found = maps.find_map_by_name(db, name=map_name) if map_name else None
            map_id = None if found is None else found.id
            return keys.add_api_key(db, name=f"abuse-{role.value}", role=role, map_id=map_id, robot=robot)[1]
    finally:
        engine.dispose()


def _bearer(token: str, content_type: str = "application/gzip") -> dict[str, str]:
    return {"authorization": f"Bearer {token}", "content-type": content_type}


def _problem(response: Any, status: int, *needles: str) -> dict[str, Any]:
    """Assert a problem-details response with this status whose detail mentions every needle."""
    assert response.status_code == status, response.text
    assert response.headers["content-type"].startswith(PROBLEM)
    body: dict[str, Any] = response.json()
    for needle in needles:
        assert needle in body["detail"], body["detail"]
    return body


def _name(prefix: str = "abuse") -> str:
    return f"{prefix}-{uuid.uuid4().hex[:8]}"


class _Body:
    """A streamed request body that records whether the service pulled any of it."""

    def __init__(self, size: int = 4096) -> None:
        self.size = size
        self.pulled = False

    def __iter__(self) -> Iterator[bytes]:
        self.pulled = True
        yield b"[" + b"0," * (self.size // 2) + b"0]"


@pytest.fixture
def open_client(app_settings: Callable[..., Settings]) -> Iterator[TestClient]:
    """The app with auth off and small limits, so each oversized case is cheap to build."""
    settings = app_settings(
        auth=AuthSettings(enabled=False),
        max_upload_members=60,
        max_upload_member_bytes=256 * 1024,
        max_json_bytes=8 * 1024,
        max_attribute_bytes=1024,
    )
    with TestClient(create_app(settings), raise_server_exceptions=False) as client:
        yield client


@pytest.fixture
def auth_client(app_settings: Callable[..., Settings]) -> Iterator[TestClient]:
    """The app with auth on and a small JSON body limit."""
    with TestClient(create_app(app_settings(max_json_bytes=8 * 1024)), raise_server_exceptions=False) as client:
        yield client


def _upload(client: TestClient, map_name: str, body: bytes, token: str | None = None) -> Any:
    headers = _bearer(token) if token else {"content-type": "application/gzip"}
    return client.post(f"/maps/{map_name}/sessions", content=body, headers=headers)


# ---------------------------------------------------------------------------------------------- 1: auth first


@pytest.mark.parametrize("content_type", ["application/json", "application/gzip", "text/plain", None])
@pytest.mark.parametrize("path", ["/maps/lab/search", "/maps", "/maps/lab/sessions", "/maps/lab/labels"])
def test_guard_unauthenticated_body_refused_401_unread(
    auth_client: TestClient, path: str, content_type: str | None
) -> None:
    """Without a key, a body of any content type gets 401 before the service reads one byte of it."""
    body = _Body(size=64 * 1024)
    headers = {} if content_type is None else {"content-type": content_type}
    response = auth_client.post(path, content=body, headers=headers)
    _problem(response, 401, "API key")
    assert response.headers["www-authenticate"] == "Bearer"
    assert not body.pulled


def test_guard_reader_oversized_json_refused_413_unread(auth_client: TestClient, database_url: str) -> None:
    """A reader's body declared over REACT_MAX_JSON_BYTES gets 413 unread; one streamed past it gets 413 too."""
    reader = _key(database_url, Role.READER)
    declared = _Body()
    headers = _bearer(reader, "application/json") | {"content-length": str(240 * 1024 * 1024)}
    _problem(auth_client.post("/maps/lab/search", content=declared, headers=headers), 413, "REACT_MAX_JSON_BYTES")
    assert not declared.pulled
    streamed = _Body(size=64 * 1024)  # chunked: no length declared, counted as it arrives
    response = auth_client.post("/maps/lab/search", content=streamed, headers=_bearer(reader, "application/json"))
    _problem(response, 413, "REACT_MAX_JSON_BYTES")


# ------------------------------------------------------------------------------------------ 2: bounded unpacking


def _tar_gz(members: list[tuple[tarfile.TarInfo, bytes | None]]) -> bytes:
    buffer = io.BytesIO()
    with tarfile.open(fileobj=buffer, mode="w:gz") as tar:
        for info, data in members:
            tar.addfile(info, None if data is None else io.BytesIO(data))
    return buffer.getvalue()


def test_upload_member_declaring_oversized_size_refused_413(open_client: TestClient) -> None:
    """A tar member whose header claims more than REACT_MAX_UPLOAD_MEMBER_BYTES is refused from its header."""
    header = tarfile.TarInfo("dump/zeros.bin")
    header.size = 1900 * 1024 * 1024  # a 1.9 GiB member; its data never needs to be read
    body = gzip.compress(header.tobuf(format=tarfile.GNU_FORMAT) + b"\0" * 4096)
    name = _name()
    _problem(_upload(open_client, name, body), 413, "REACT_MAX_UPLOAD_MEMBER_BYTES")
    assert open_client.get(f"/maps/{name}").status_code == 404


def test_upload_too_many_members_refused_413(open_client: TestClient) -> None:
    """A valid dump padded with empty members past REACT_MAX_UPLOAD_MEMBERS is refused; no map appears."""
    name = _name()
    valid = tarball(tiny_session(name, "spot", "s1"))
    members: list[tuple[tarfile.TarInfo, bytes | None]] = []
    with tarfile.open(fileobj=io.BytesIO(valid), mode="r:gz") as source:
        for member in source.getmembers():
            extracted = source.extractfile(member) if member.isfile() else None
            members.append((member, None if extracted is None else extracted.read()))
    for index in range(60):
        members.append((tarfile.TarInfo(f"s1/padding/{index}.txt"), b""))
    _problem(_upload(open_client, name, _tar_gz(members)), 413, "REACT_MAX_UPLOAD_MEMBERS")
    assert open_client.get(f"/maps/{name}").status_code == 404


def test_upload_xz_tarball_refused_422_never_probed(open_client: TestClient) -> None:
    """Only gzip (told by its magic bytes) and plain tar are read: an xz tarball is refused, not LZMA-probed."""
    name = _name()
    with tempfile.TemporaryDirectory(prefix="react-xz-") as scratch:
        root = write_dump(tiny_session(name, "spot", "s1"), Path(scratch) / "s1")
        buffer = io.BytesIO()
        with tarfile.open(fileobj=buffer, mode="w:xz") as tar:
            tar.add(root, arcname="s1")
    _problem(_upload(open_client, name, buffer.getvalue()), 422, "not a readable tar archive")
    assert open_client.get(f"/maps/{name}").status_code == 404


def test_upload_gzip_of_zeros_refused_422_without_inflating_it(open_client: TestClient) -> None:
    """A gzip of zeros (an empty tar followed by megabytes) is refused once the archive's padding is exceeded."""
    name = _name()
    response = _upload(open_client, name, gzip.compress(bytes(4 * 1024 * 1024)))
    _problem(response, 422, "follow the end of the archive")
    assert open_client.get(f"/maps/{name}").status_code == 404


def test_upload_plain_tar_accepted_201(open_client: TestClient) -> None:
    """An uncompressed tar of a dump is still accepted (gzip is optional)."""
    name = _name()
    response = _upload(open_client, name, tarball(tiny_session(name, "spot", "s1"), gzip=False))
    assert response.status_code == 201, response.text


# ------------------------------------------------------------------------------ 3, 4: pixels, objects, matching


def test_upload_pixels_over_limit_refused_413(app_settings: Callable[..., Settings]) -> None:
    """Frames and masks over REACT_MAX_UPLOAD_PIXELS in total are refused from the dump's JSON, nothing stored."""
    settings = app_settings(auth=AuthSettings(enabled=False), max_upload_pixels=3000)
    name = _name()
    body = tarball(tiny_session(name, "spot", "s1", with_images=True, frames=3))  # 3 × 768 + 4 × 768 pixels
    with TestClient(create_app(settings), raise_server_exceptions=False) as client:
        _problem(_upload(client, name, body), 413, "REACT_MAX_UPLOAD_PIXELS", "5376 pixels")
        assert client.get(f"/maps/{name}").status_code == 404


def test_upload_objects_over_limit_refused_413(app_settings: Callable[..., Settings]) -> None:
    """A session with more objects than REACT_MAX_SESSION_OBJECTS is refused; nothing is stored."""
    settings = app_settings(auth=AuthSettings(enabled=False), max_session_objects=3)
    name = _name()
    with TestClient(create_app(settings), raise_server_exceptions=False) as client:
        _problem(_upload(client, name, tarball(tiny_session(name, "spot", "s1"))), 413, "REACT_MAX_SESSION_OBJECTS")
        assert client.get(f"/maps/{name}").status_code == 404
        assert _upload(client, name, tarball(tiny_session(name, "spot", "s2", objects=3))).status_code == 201


def test_upload_match_pairs_over_limit_refused_413(app_settings: Callable[..., Settings]) -> None:
    """A session whose same-class pairs (session × (session + map)) pass REACT_MAX_MATCH_PAIRS is refused."""
    # 4 objects: chair 2, table 1, lamp 1: a first session costs 2·2 + 1 + 1 = 6 pairs, a second one 2·4 + 2 + 2 = 12.
    settings = app_settings(auth=AuthSettings(enabled=False), max_match_pairs=10)
    name = _name()
    with TestClient(create_app(settings), raise_server_exceptions=False) as client:
        assert _upload(client, name, tarball(tiny_session(name, "spot", "s1"))).status_code == 201
        _problem(_upload(client, name, tarball(tiny_session(name, "spot", "s2", seed=1))), 413, "REACT_MAX_MATCH_PAIRS")
        assert client.get(f"/maps/{name}/sessions").json()["count"] == 1


# ---------------------------------------------------------------------------------------------- 6: no leaks


@dataclass(frozen=True)
class TwoMaps:
    """Two maps with one applied image session each; a reader scoped to ``mine``; ids of ``other``'s things."""

    client: TestClient
    admin: str
    reader: str
    mine: str
    other: str
    my_object: str
    other_objects: list[str]
    other_session: str
    my_view: int
    other_view: int


@pytest.fixture(scope="module")
def two_maps(database_url: str) -> Iterator[TwoMaps]:
    """The app with auth on (state in a fresh directory), seeded with two maps (module-wide: the model loads once)."""
    state = Path(tempfile.mkdtemp(prefix="react-two-maps-"))
    settings = Settings(
        database=DatabaseSettings(url=database_url),
        state_dir=state,
        zenoh=ZenohSettings(enabled=False),
        torch_threads=2,
    )
    try:
        with TestClient(create_app(settings), raise_server_exceptions=False) as client:
            admin = _key(database_url, Role.ADMIN)
            mine, other = _name("lab"), _name("flat")
            changes = {}
            for name in (mine, other):
                body = tarball(tiny_session(name, "spot", "s1", with_images=True, frames=2))
                response = _upload(client, name, body, admin)
                assert response.status_code == 201, response.text
                changes[name] = response.json()
            auth = {"authorization": f"Bearer {admin}"}

            def first_view(name: str) -> int:
                object_id = changes[name]["new"][0]["object_id"]
                return int(client.get(f"/maps/{name}/objects/{object_id}/views", headers=auth).json()["data"][0])

            yield TwoMaps(
                client=client,
                admin=admin,
                reader=_key(database_url, Role.READER, map_name=mine),
                mine=mine,
                other=other,
                my_object=changes[mine]["new"][0]["object_id"],
                other_objects=[n["object_id"] for n in changes[other]["new"]],
                other_session=changes[other]["session_id"],
                my_view=first_view(mine),
                other_view=first_view(other),
            )
    finally:
        shutil.rmtree(state, ignore_errors=True)


def test_list_maps_scoped_reader_sees_only_its_map(two_maps: TwoMaps) -> None:
    """GET /maps with a map-scoped reader key lists that map alone; an admin sees both."""
    t = two_maps
    listed = t.client.get("/maps", headers=_bearer(t.reader)).json()
    assert [m["name"] for m in listed["data"]] == [t.mine] and listed["count"] == 1
    everything = {m["name"] for m in t.client.get("/maps", headers=_bearer(t.admin)).json()["data"]}
    assert {t.mine, t.other} <= everything


@pytest.mark.parametrize("who", ["reader", "admin"])
def test_view_image_of_another_map_is_404(two_maps: TwoMaps, who: str) -> None:
    """A view id of another map read through this map's URL is a 404; this map's own view is a PNG."""
    t = two_maps
    token = t.reader if who == "reader" else t.admin
    _problem(t.client.get(f"/maps/{t.mine}/views/{t.other_view}.png", headers=_bearer(token)), 404, "not a view of map")
    own = t.client.get(f"/maps/{t.mine}/views/{t.my_view}.png", headers=_bearer(token))
    assert own.status_code == 200 and own.content.startswith(b"\x89PNG")


@pytest.mark.parametrize(
    "path",
    [
        "/objects/{object}",
        "/objects/{object}/history",
        "/objects/{object}/attributes",
        "/objects/{object}/views",
        "/objects?as_of_session={session}",
        "/sessions/{session}",
        "/sessions/{session}/changes",
        "/sessions/{session}/graph",
    ],
)
def test_read_with_another_maps_id_is_404(two_maps: TwoMaps, path: str) -> None:
    """Every read route that takes an id answers 404 for an id of another map, with any key."""
    t = two_maps
    url = f"/maps/{t.mine}" + path.format(object=t.other_objects[0], session=t.other_session)
    for token in (t.reader, t.admin):
        assert t.client.get(url, headers=_bearer(token)).status_code == 404, url


@pytest.mark.parametrize(
    ("path", "body"),
    [
        ("/objects/{a}/attributes", {"key": "caption", "value": "mine now"}),
        ("/labels", {"object_a_id": "{a}", "object_b_id": "{b}", "same": True}),
        ("/training", {"groups": [["{a}"], ["{b}"]], "epochs": 1}),
    ],
)
def test_write_with_another_maps_id_is_404(two_maps: TwoMaps, path: str, body: dict[str, Any]) -> None:
    """Attributes, labels and training groups naming another map's objects are 404 and change nothing there."""
    t = two_maps
    a, b = t.other_objects[0], t.other_objects[3]  # both chairs: a label between them would otherwise be valid
    filled = json.loads(json.dumps(body).replace("{a}", a).replace("{b}", b))
    response = t.client.post(
        f"/maps/{t.mine}" + path.format(a=a), json=filled, headers=_bearer(t.admin, "application/json")
    )
    _problem(response, 404, "is not an object of map")
    admin = _bearer(t.admin)
    assert t.client.get(f"/maps/{t.other}/objects/{a}/attributes", headers=admin).json()["count"] == 0
    assert t.client.get(f"/maps/{t.other}/labels", headers=admin).json()["count"] == 0


def test_clusters_and_search_hold_only_this_maps_objects(two_maps: TwoMaps) -> None:
    """Clusters, their image libraries and search hits of a map name only its own objects and views."""
    t = two_maps
    headers = _bearer(t.reader, "application/json")
    clusters = t.client.get(f"/maps/{t.mine}/clusters", headers=headers).json()["data"]
    members = {m for c in clusters for m in c["members"]}
    assert t.my_object in members and not members & set(t.other_objects)
    for view in (v for c in clusters for v in c["views"]):
        assert t.client.get(f"/maps/{t.mine}/views/{view}.png", headers=headers).status_code == 200
    dim = t.client.get(f"/maps/{t.mine}", headers=headers).json()["embedding_model"]["dim"]
    hits = t.client.post(f"/maps/{t.mine}/search", json={"vector": [0.1] * dim, "k": 50}, headers=headers).json()
    assert hits["count"] > 0 and not {h["object_id"] for h in hits["data"]} & set(t.other_objects)


# ------------------------------------------------------------------------------------------------ 7: map names


def test_upload_robot_key_new_map_refused_403_existing_map_accepted(auth_client: TestClient, database_url: str) -> None:
    """An unscoped robot key may not create a map by uploading to a new name, but uploads to an existing one."""
    robot = _key(database_url, Role.ROBOT, robot="spot")
    name = _name()
    denied = _upload(auth_client, name, tarball(tiny_session(name, "spot", "s1")), robot)
    _problem(denied, 403, "only an admin key creates maps")
    admin = _key(database_url, Role.ADMIN)
    assert auth_client.get(f"/maps/{name}", headers=_bearer(admin)).status_code == 404
    created = auth_client.post("/maps", json={"name": name}, headers=_bearer(admin, "application/json"))
    assert created.status_code == 201
    assert _upload(auth_client, name, tarball(tiny_session(name, "spot", "s1")), robot).status_code == 201


@pytest.mark.parametrize(
    ("encoded", "decoded"),
    [("a%20b", "a b"), ("a%3Fb", "a?b"), ("%E2%80%AEevil", "\u202eevil"), ("%20", " "), ("a%09b", "a\tb")],
)
def test_upload_unaddressable_map_name_refused_422(open_client: TestClient, encoded: str, decoded: str) -> None:
    """Uploads follow POST /maps's name rule: whitespace, '?', bidi overrides, tabs are refused; no map is made."""
    response = _upload(open_client, encoded, tarball(tiny_session("x", "spot", "s1")))
    _problem(response, 422, "not a valid map name")
    assert decoded not in {m["name"] for m in open_client.get("/maps", params={"limit": 100000}).json()["data"]}


@pytest.mark.parametrize("name", [".", "..", " ", "   ", "\u202eabc", "a\tb", "a\x07b"])
def test_create_map_unreachable_name_refused_422(open_client: TestClient, name: str) -> None:
    """POST /maps refuses '.', '..', blank, control and bidi-override names, naming the field."""
    body = _problem(open_client.post("/maps", json={"name": name}), 422, "name")
    assert "not a valid map name" in json.dumps(body)


# ------------------------------------------------------------------------------------------- 9: racing resends


def _upload_twice_at_once(client: TestClient, map_name: str, body: bytes) -> list[Any]:
    """The same upload sent from two threads released together; both answers."""
    start = threading.Barrier(2)
    answers: list[Any] = [None, None]

    def send(slot: int) -> None:
        start.wait(timeout=30)
        answers[slot] = _upload(client, map_name, body)

    threads = [threading.Thread(target=send, args=(slot,)) for slot in (0, 1)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(timeout=300)
    return answers


def test_upload_concurrent_resend_with_images_same_change_set(open_client: TestClient) -> None:
    """Two simultaneous uploads of one image session both answer its change set, never 409 (three trials)."""
    for trial in range(3):
        name = _name()
        body = tarball(tiny_session(name, "spot", f"s{trial}", with_images=True, frames=2))
        answers = _upload_twice_at_once(open_client, name, body)
        assert [a.status_code for a in answers] == [201, 201], [a.text for a in answers]
        assert answers[0].json() == answers[1].json()
        assert open_client.get(f"/maps/{name}/sessions").json()["count"] == 1


def _wait_for_lock_wait(engine: Any, statement_start: str, deadline_s: float = 120.0) -> None:
    """Return once some backend waits on a row lock in a statement starting with ``statement_start``."""
    deadline = time.monotonic() + deadline_s
    query = text("SELECT count(*) FROM pg_stat_activity WHERE wait_event_type = 'Lock' AND query ILIKE :start")
    while time.monotonic() < deadline:
        with engine.connect() as connection:
            if connection.execute(query, {"start": statement_start + "%"}).scalar_one():
                return
        time.sleep(0.05)
    raise AssertionError(f"no statement starting {statement_start!r} came to wait on a lock in time")


def test_finish_session_applied_while_embedding_answers_its_change_set(open_client: TestClient) -> None:
    """A finisher whose session another finisher applies while it embeds answers that change set, not a conflict."""
    resources = open_client.app.state.resources  # type: ignore[attr-defined]
    name = _name()
    session_id = resources.ingestor.store(tiny_session(name, "spot", "s1", with_images=True, frames=2))
    outcome: dict[str, Any] = {}

    def finish() -> None:
        try:
            outcome["result"] = resources.ingestor.finish(session_id)
        except Exception as exc:  # the assertion below shows what it was
            outcome["error"] = exc

    with resources.engine.connect() as blocker:
        # Holding the session's view rows stalls the finisher inside its embedding, after it saw the session open.
        blocker.begin()
        blocker.execute(
            text(
                "SELECT view.id FROM view JOIN observation ON observation.id = view.observation_id "
                "WHERE observation.session_id = :session FOR UPDATE OF view"
            ),
            {"session": session_id},
        )
        thread = threading.Thread(target=finish)
        thread.start()
        _wait_for_lock_wait(resources.engine, "UPDATE view")
        with resources.sessions.begin() as db:  # meanwhile another finisher (a replica) applies the session
            apply_session(db, session_id=session_id, model_id=None)
        blocker.rollback()
    thread.join(timeout=120)
    assert "error" not in outcome, outcome
    assert outcome["result"].session_id == session_id and not outcome["result"].applied_now
    assert open_client.get(f"/maps/{name}/sessions/{session_id}").json()["status"] == "applied"


# --------------------------------------------------------------------------------------------------- 12: smaller


def _edited(session: SessionData, edit: Callable[[Path], None]) -> bytes:
    with tempfile.TemporaryDirectory(prefix="react-edit-") as scratch:
        root = write_dump(session, Path(scratch) / "dump")
        edit(root)
        buffer = io.BytesIO()
        with tarfile.open(fileobj=buffer, mode="w:gz") as tar:
            tar.add(root, arcname="dump")
    return buffer.getvalue()


def _edit_json(relative: str, change: Callable[[Any], Any]) -> Callable[[Path], None]:
    def edit(root: Path) -> None:
        path = root / relative
        path.write_text(json.dumps(change(json.loads(path.read_text()))))

    return edit


def test_upload_started_at_beyond_utc_refused_422(open_client: TestClient) -> None:
    """A start time that cannot be held in UTC (9999-12-31T23:59:59-14:00) is a 422 naming the field, not a 500."""
    name = _name()
    late = _edit_json("session.json", lambda meta: meta | {"started_at": "9999-12-31T23:59:59-14:00"})
    _problem(_upload(open_client, name, _edited(tiny_session(name, "spot", "s1"), late)), 422, "started_at")
    assert open_client.get(f"/maps/{name}").status_code == 404


def test_upload_error_detail_names_no_server_path(open_client: TestClient) -> None:
    """Errors about files in the upload name them relative to the dump, never by the server's scratch path."""
    name = _name()
    broken = _edited(
        tiny_session(name, "spot", "s1", with_images=True),
        lambda root: (root / "map_views" / "map_views.json").write_text("{"),
    )
    body = _problem(_upload(open_client, name, broken), 422, "map_views/map_views.json")
    text = json.dumps(body)
    assert "react-upload-" not in text and tempfile.gettempdir() not in text


def test_attribute_value_over_limit_refused_413(open_client: TestClient) -> None:
    """An attribute value larger than REACT_MAX_ATTRIBUTE_BYTES is refused, posted or uploaded; nothing is stored."""
    name = _name()
    first = _upload(open_client, name, tarball(tiny_session(name, "spot", "s1"))).json()
    object_id = first["new"][0]["object_id"]
    url = f"/maps/{name}/objects/{object_id}/attributes"
    _problem(open_client.post(url, json={"key": "caption", "value": "x" * 2000}), 413, "REACT_MAX_ATTRIBUTE_BYTES")
    assert open_client.get(url).json()["count"] == 0
    assert open_client.post(url, json={"key": "caption", "value": "a chair"}).status_code == 201

    def big(graph: Any) -> Any:
        graph["nodes"][0]["attributes"]["react_attributes"] = {"caption": "y" * 2000}
        return graph

    second = _edited(tiny_session(name, "spot", "s2", seed=1), _edit_json("backend/dsg.json", big))
    _problem(_upload(open_client, name, second), 413, "REACT_MAX_ATTRIBUTE_BYTES")


def test_upload_duplicate_instance_views_refused_422(open_client: TestClient) -> None:
    """Two instance_views entries for one node are refused naming the entry, instead of the last one winning."""
    name = _name()
    twice = _edit_json("instance_views/instance_views.json", lambda entries: [*entries, entries[0]])
    session = tiny_session(name, "spot", "s1", with_images=True)
    _problem(_upload(open_client, name, _edited(session, twice)), 422, "listed twice", "instance_views.json: [4]")
    assert open_client.get(f"/maps/{name}").status_code == 404


def test_upload_unknown_labelspace_id_refused_422(open_client: TestClient) -> None:
    """A node whose integer label is missing from the file's labelspace is refused naming the node and label."""
    name = _name()

    def unknown(graph: Any) -> Any:
        graph["nodes"][0]["attributes"]["semantic_label"] = 977
        return graph

    edited = _edited(tiny_session(name, "spot", "s1"), _edit_json("backend/dsg.json", unknown))
    _problem(_upload(open_client, name, edited), 422, "semantic_label 977 is not in the labelspace")


def test_provisional_changes_unchanged_session_computed_once(
    open_client: TestClient, caplog: pytest.LogCaptureFixture
) -> None:
    """GET changes of an open session re-matches only when the session's stored state changed since the last ask."""
    caplog.set_level(logging.DEBUG, logger="service.ingest")
    name = _name()
    assert _upload(open_client, name, tarball(tiny_session(name, "spot", "s1"))).status_code == 201
    ingestor = open_client.app.state.resources.ingestor  # type: ignore[attr-defined]
    second = tiny_session(name, "spot", "s2", seed=3)
    session_id = ingestor.store(second)  # stored, not finished: the session stays open
    url = f"/maps/{name}/sessions/{session_id}/changes"

    def computed() -> int:
        return sum("provisional change set computed" in r.getMessage() for r in caplog.records)

    answers = [open_client.get(url).json() for _ in range(3)]
    assert answers[0]["provisional"] and answers[0] == answers[1] == answers[2]
    assert computed() == 1
    moved = replace(second, objects=tuple(replace(o, position=o.position + 1.0) for o in second.objects))
    ingestor.store(moved)
    after = open_client.get(url).json()
    assert computed() == 2 and after["total_travel_distance"] != answers[0]["total_travel_distance"]

"""API keys end to end: hashed storage, roles, map scopes, robot ownership, revocation and expiry."""

from __future__ import annotations

import io
import stat
import tarfile
import uuid
from collections.abc import Callable, Iterator
from datetime import UTC, datetime, timedelta
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient
from sqlalchemy import select

from graph_store import database, keys, maps
from graph_store.models import ApiKey, Role
from react_sg_client.dump import write_dump
from react_sg_client.session import ObjectNode, SessionData
from service.app import create_app
from service.settings import DatabaseSettings, Settings, ZenohSettings


@pytest.fixture
def app_client(app_settings: Callable[..., Settings]) -> Iterator[TestClient]:
    """The app with auth on, its state (the first admin token) in a fresh directory."""
    with TestClient(create_app(app_settings())) as client:
        yield client


def _key(database_url: str, role: Role, **scope: object) -> str:
    engine = database.make_engine(database_url, pool_size=1)
    try:
        with database.make_sessionmaker(engine).begin() as db:
            map_name = scope.pop("map_name", None)
            map_id = maps.find_map_by_name(db, name=str(map_name)).id if map_name else None  # type: ignore[union-attr]
            _, token = keys.add_api_key(db, name=f"test-{role.value}", role=role, map_id=map_id, **scope)  # type: ignore[arg-type]
            return token
    finally:
        engine.dispose()


def _bearer(token: str) -> dict[str, str]:
    return {"authorization": f"Bearer {token}"}


def test_first_start_writes_admin_token_file_readable_only_by_owner(
    create_database: Callable[[str], str], public_tmp: Path
) -> None:
    """On a fresh database the first start creates an admin key in admin.token (0600); a restart keeps it."""
    url = create_database("react_first_start")
    settings = Settings(database=DatabaseSettings(url=url), state_dir=public_tmp, zenoh=ZenohSettings(enabled=False))
    with TestClient(create_app(settings)) as client:
        path = public_tmp / "admin.token"
        token = path.read_text().strip()
        assert stat.S_IMODE(path.stat().st_mode) == 0o600
        assert client.post("/maps", json={"name": "first"}, headers=_bearer(token)).status_code == 201
    path.unlink()
    with TestClient(create_app(settings)) as client:
        assert not path.exists()  # an admin key exists: no second one is minted
        assert client.get("/maps", headers=_bearer(token)).status_code == 200


def test_missing_or_wrong_token_is_401_problem(app_client: TestClient) -> None:
    """No token and a made-up token are both refused with 401 and a Bearer challenge."""
    missing = app_client.get("/maps")
    assert missing.status_code == 401 and missing.headers["www-authenticate"] == "Bearer"
    assert missing.headers["content-type"].startswith("application/problem+json")
    assert app_client.get("/maps", headers=_bearer("rsg_nothere_secret")).status_code == 401
    assert app_client.get("/health").status_code == 200  # liveness needs no key


def test_reader_reads_but_cannot_write(app_client: TestClient, database_url: str) -> None:
    """A reader may list maps but not create one or write a session (403 names the role)."""
    admin = _key(database_url, Role.ADMIN)
    name = f"m-{uuid.uuid4().hex[:6]}"
    app_client.post("/maps", json={"name": name}, headers=_bearer(admin))
    reader = _key(database_url, Role.READER)
    assert app_client.get(f"/maps/{name}", headers=_bearer(reader)).status_code == 200
    denied = app_client.post("/maps", json={"name": "x" + name}, headers=_bearer(reader))
    assert denied.status_code == 403 and "reader" in denied.json()["detail"]
    upload = app_client.post(f"/maps/{name}/sessions", content=b"x", headers=_bearer(reader))
    assert upload.status_code == 403


def test_map_scoped_robot_key_refused_on_other_map_and_for_map_creation(
    app_client: TestClient, database_url: str
) -> None:
    """A robot key scoped to one map cannot read another map, nor create maps."""
    admin = _key(database_url, Role.ADMIN)
    mine, other = f"a-{uuid.uuid4().hex[:6]}", f"b-{uuid.uuid4().hex[:6]}"
    for name in (mine, other):
        app_client.post("/maps", json={"name": name}, headers=_bearer(admin))
    robot = _key(database_url, Role.ROBOT, map_name=mine, robot="spot")
    assert app_client.get(f"/maps/{mine}/objects", headers=_bearer(robot)).status_code == 200
    scoped = app_client.get(f"/maps/{other}/objects", headers=_bearer(robot))
    assert scoped.status_code == 403 and mine in scoped.json()["detail"]
    assert app_client.post("/maps", json={"name": "c" + mine}, headers=_bearer(robot)).status_code == 403


def test_revoked_and_expired_keys_are_refused(database_url: str, app_client: TestClient) -> None:
    """A revoked key and an expired key both get 401."""
    token = _key(database_url, Role.READER)
    assert app_client.get("/maps", headers=_bearer(token)).status_code == 200
    engine = database.make_engine(database_url, pool_size=1)
    try:
        with database.make_sessionmaker(engine).begin() as db:
            keys.revoke_api_key(db, prefix=token.split("_")[1])
    finally:
        engine.dispose()
    assert app_client.get("/maps", headers=_bearer(token)).status_code == 401
    expired = _key(database_url, Role.READER, expires_at=datetime.now(UTC) - timedelta(seconds=1))
    assert app_client.get("/maps", headers=_bearer(expired)).status_code == 401


def test_keys_stored_hashed_never_in_clear(database_url: str) -> None:
    """The database holds a digest of the secret, never the token or the secret itself."""
    token = _key(database_url, Role.ADMIN)
    prefix, secret = token.split("_", 2)[1:]
    engine = database.make_engine(database_url, pool_size=1)
    try:
        with database.make_sessionmaker(engine).begin() as db:
            row = db.scalars(select(ApiKey).where(ApiKey.prefix == prefix)).one()
            assert secret not in row.secret_hash and token not in row.secret_hash and len(row.secret_hash) == 64
    finally:
        engine.dispose()


def test_robot_key_cannot_upload_another_robots_session(
    app_client: TestClient, database_url: str, tmp_path: Path
) -> None:
    """A robot key for 'spot' may not upload a session recorded by 'atlas'; nothing is stored."""
    name = f"m-{uuid.uuid4().hex[:6]}"
    app_client.post("/maps", json={"name": name}, headers=_bearer(_key(database_url, Role.ADMIN)))
    chair = ObjectNode(symbol="O(1)", semantic_label="chair", position=np.zeros(3))
    session = SessionData(map_name=name, robot="atlas", session_id="s1", started_at=datetime.now(UTC), objects=(chair,))
    root = write_dump(session, tmp_path / "dump")
    buffer = io.BytesIO()
    with tarfile.open(fileobj=buffer, mode="w:gz") as tar:
        tar.add(root, arcname="dump")
    spot = _key(database_url, Role.ROBOT, robot="spot")
    denied = app_client.post(f"/maps/{name}/sessions", content=buffer.getvalue(), headers=_bearer(spot))
    assert denied.status_code == 403 and "atlas" in denied.json()["detail"]
    sessions = app_client.get(f"/maps/{name}/sessions", headers=_bearer(spot)).json()
    assert sessions["count"] == 0
    atlas = _key(database_url, Role.ROBOT, robot="atlas")
    allowed = app_client.post(f"/maps/{name}/sessions", content=buffer.getvalue(), headers=_bearer(atlas))
    assert allowed.status_code == 201 and len(allowed.json()["new"]) == 1


def test_first_start_existing_0644_token_file_replaced_with_0600(
    create_database: Callable[[str], str], public_tmp: Path
) -> None:
    """A world-readable admin.token left from an earlier install is replaced by a 0600 file with the new token."""
    url = create_database("react_token_mode")
    path = public_tmp / "admin.token"
    path.write_text("stale\n")
    path.chmod(0o644)
    settings = Settings(
        database=DatabaseSettings(url=url),
        state_dir=public_tmp,
        zenoh=ZenohSettings(enabled=False),
        preload_model=False,
    )
    with TestClient(create_app(settings)) as client:
        token = path.read_text().strip()
        assert token != "stale" and stat.S_IMODE(path.stat().st_mode) == 0o600
        assert client.get("/maps", headers=_bearer(token)).status_code == 200
    assert sorted(p.name for p in public_tmp.iterdir() if p.name.startswith(".admin.token")) == []


def test_first_start_symlinked_token_file_refused_target_untouched_no_key(
    create_database: Callable[[str], str], public_tmp: Path
) -> None:
    """admin.token as a symlink: the start fails, the link's target keeps its content, and no admin key is left."""
    url = create_database("react_token_link")
    target = public_tmp / "elsewhere"
    target.write_text("precious\n")
    path = public_tmp / "admin.token"
    path.symlink_to(target)
    settings = Settings(
        database=DatabaseSettings(url=url),
        state_dir=public_tmp,
        zenoh=ZenohSettings(enabled=False),
        preload_model=False,
    )
    with pytest.raises(PermissionError, match="symbolic link"), TestClient(create_app(settings)):
        pass
    assert target.read_text() == "precious\n" and path.is_symlink()
    engine = database.make_engine(url, pool_size=1)
    try:
        with database.make_sessionmaker(engine).begin() as db:
            assert not keys.has_admin_key(db)
    finally:
        engine.dispose()
    path.unlink()
    with TestClient(create_app(settings)):
        assert stat.S_IMODE(path.stat().st_mode) == 0o600 and path.read_text().startswith("rsg_")

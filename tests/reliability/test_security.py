"""Security beyond tests/service/test_auth.py: tokens never logged, writes to other maps refused, uploads that
try to leave the scratch directory refused with nothing written outside it."""

from __future__ import annotations

import io
import logging
import tarfile
import tempfile
import uuid
from collections.abc import Callable
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from graph_store import database, keys, maps
from graph_store.models import Role
from lab.fleet.sessions import tarball, tiny_session
from service.app import create_app
from service.settings import AuthSettings, Settings


def _key(database_url: str, role: Role, *, map_name: str | None = None, robot: str | None = None) -> str:
    engine = database.make_engine(database_url, pool_size=1)
    try:
        with database.make_sessionmaker(engine).begin() as db:
            found = maps.find_map_by_name(db, name=map_name) if map_name else None
            map_id = found.id if found is not None else None
            return keys.add_api_key(db, name=f"sec-{role.value}", role=role, map_id=map_id, robot=robot)[1]
    finally:
        engine.dispose()


def _bearer(token: str) -> dict[str, str]:
    return {"authorization": f"Bearer {token}", "content-type": "application/gzip"}


def test_tokens_never_logged_during_auth_flows(
    app_settings: Callable[..., Settings], database_url: str, caplog: pytest.LogCaptureFixture
) -> None:
    """First start, good, wrong, revoked and scoped tokens, uploads and refusals log no token or secret."""
    caplog.set_level(logging.DEBUG)
    settings = app_settings()
    with TestClient(create_app(settings)) as client:
        admin_file = settings.state_dir / "admin.token"
        tokens = [admin_file.read_text().strip()] if admin_file.exists() else []
        admin = tokens[0] if tokens else _key(database_url, Role.ADMIN)
        tokens.append(admin)
        name = f"sec-{uuid.uuid4().hex[:6]}"
        assert (
            client.post(
                "/maps", json={"name": name}, headers=_bearer(admin) | {"content-type": "application/json"}
            ).status_code
            == 201
        )
        robot = _key(database_url, Role.ROBOT, map_name=name, robot="spot")
        reader = _key(database_url, Role.READER)
        tokens += [robot, reader]
        assert (
            client.post(
                f"/maps/{name}/sessions", content=tarball(tiny_session(name, "spot", "s1")), headers=_bearer(robot)
            ).status_code
            == 201
        )
        assert client.post(f"/maps/{name}/sessions", content=b"x", headers=_bearer(reader)).status_code == 403
        wrong = robot[:-4] + "abcd"
        assert client.get("/maps", headers=_bearer(wrong)).status_code == 401
        engine = database.make_engine(database_url, pool_size=1)
        try:
            with database.make_sessionmaker(engine).begin() as db:
                keys.revoke_api_key(db, prefix=robot.split("_")[1])
        finally:
            engine.dispose()
        assert client.get("/maps", headers=_bearer(robot)).status_code == 401
    text = caplog.text + "".join(str(r.args) for r in caplog.records)
    assert caplog.records, "the flows above log something; the check must see it"
    for token in [*tokens, wrong]:
        secret = token.split("_", 2)[2]
        assert token not in text and secret not in text


def test_scoped_robot_key_cannot_write_another_map(app_settings: Callable[..., Settings], database_url: str) -> None:
    """A robot key scoped to map A may not upload to map B nor add attributes there; B stays untouched."""
    with TestClient(create_app(app_settings())) as client:
        admin = _key(database_url, Role.ADMIN)
        mine, other = f"a-{uuid.uuid4().hex[:6]}", f"b-{uuid.uuid4().hex[:6]}"
        for name in (mine, other):
            client.post("/maps", json={"name": name}, headers={"authorization": f"Bearer {admin}"})
        body = tarball(tiny_session(other, "spot", "s1"))
        seeded = client.post(f"/maps/{other}/sessions", content=body, headers=_bearer(admin)).json()
        robot = _key(database_url, Role.ROBOT, map_name=mine, robot="spot")
        denied = client.post(
            f"/maps/{other}/sessions", content=tarball(tiny_session(other, "spot", "s2")), headers=_bearer(robot)
        )
        assert denied.status_code == 403 and mine in denied.json()["detail"]
        object_id = seeded["new"][0]["object_id"]
        attribute = client.post(
            f"/maps/{other}/objects/{object_id}/attributes",
            json={"key": "caption", "value": "mine now"},
            headers={"authorization": f"Bearer {robot}"},
        )
        assert attribute.status_code == 403
        new_map = client.post(f"/maps/{uuid.uuid4().hex[:6]}/sessions", content=body, headers=_bearer(robot))
        assert new_map.status_code == 403  # nor create a map by uploading to a new name
        after = client.get(f"/maps/{other}/sessions", headers={"authorization": f"Bearer {admin}"}).json()
        assert after["count"] == 1
        attrs = client.get(
            f"/maps/{other}/objects/{object_id}/attributes", headers={"authorization": f"Bearer {admin}"}
        )
        assert attrs.json()["count"] == 0


def _hostile_tarball(kind: str, valid: bytes) -> bytes:
    """A valid dump's tarball with one hostile member added."""
    buffer = io.BytesIO()
    with (
        tarfile.open(fileobj=io.BytesIO(valid), mode="r:gz") as source,
        tarfile.open(fileobj=buffer, mode="w:gz") as tar,
    ):
        for member in source.getmembers():
            tar.addfile(member, source.extractfile(member) if member.isfile() else None)
        payload = b"escaped"
        if kind in ("dotdot", "absolute", "deep-dotdot"):
            name = {
                "dotdot": "../escaped.txt",
                "absolute": "/tmp/react-escaped.txt",
                "deep-dotdot": "s1/../../escaped.txt",
            }[kind]
            info = tarfile.TarInfo(name)
            info.size = len(payload)
            tar.addfile(info, io.BytesIO(payload))
        else:
            info = tarfile.TarInfo("s1/map_views/link.png")
            info.type = tarfile.SYMTYPE if kind == "symlink" else tarfile.LNKTYPE
            info.linkname = "/etc/passwd" if kind == "symlink" else "../../escaped.txt"
            tar.addfile(info)
    return buffer.getvalue()


@pytest.mark.parametrize("kind", ["dotdot", "deep-dotdot", "absolute", "symlink", "hardlink"])
def test_upload_member_escaping_scratch_refused_nothing_written_outside(
    app_settings: Callable[..., Settings], kind: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Tar members with '..', absolute paths, symlinks or hard links are refused with 422; nothing lands outside."""
    scratch_parent = tmp_path / "tmp"
    scratch_parent.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(scratch_parent))
    name = f"esc-{uuid.uuid4().hex[:6]}"
    valid = tarball(tiny_session(name, "spot", "s1"))
    settings = app_settings(auth=AuthSettings(enabled=False))
    with TestClient(create_app(settings)) as client:
        response = client.post(f"/maps/{name}/sessions", content=_hostile_tarball(kind, valid))
        assert response.status_code == 422, response.text
        assert "only files and directories inside the dump" in response.json()["detail"]
        assert client.get(f"/maps/{name}").status_code == 404
    assert list(scratch_parent.iterdir()) == []  # the scratch directory is gone and nothing sits beside it
    assert not (tmp_path / "escaped.txt").exists() and not Path("/tmp/react-escaped.txt").exists()

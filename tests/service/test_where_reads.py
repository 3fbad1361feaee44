"""The "where is" route runs on the event loop through its own pool, without a ping before each use: a connection the
database dropped in the meantime costs a retry, never an error."""

from __future__ import annotations

import uuid
from collections.abc import Callable

from fastapi.testclient import TestClient
from sqlalchemy import text

from lab.fleet.sessions import tarball, tiny_session
from service.app import create_app
from service.settings import AuthSettings, Settings

READ_BACKENDS = (
    "SELECT pid FROM pg_stat_activity WHERE application_name = 'react-sg reads' AND datname = current_database()"
)


def test_where_is_answers_after_the_database_dropped_its_pooled_connections(
    app_settings: Callable[..., Settings],
) -> None:
    map_name = f"reads-{uuid.uuid4().hex[:6]}"
    with TestClient(create_app(app_settings(auth=AuthSettings(enabled=False)))) as client:
        body = tarball(tiny_session(map_name, "spot", "s0", objects=3))
        upload = client.post(f"/maps/{map_name}/sessions", content=body, headers={"content-type": "application/gzip"})
        assert upload.status_code == 201, upload.text
        object_id = client.get(f"/maps/{map_name}/objects").json()["data"][0]["id"]
        first = client.get(f"/maps/{map_name}/objects/{object_id}")
        assert first.status_code == 200, first.text

        engine = client.app.state.resources.engine  # type: ignore[attr-defined]
        with engine.connect() as connection:
            pooled = set(connection.execute(text(READ_BACKENDS)).scalars())
            assert pooled, "the where-is pool holds no connection to drop"
            for pid in pooled:
                connection.execute(text("SELECT pg_terminate_backend(:pid)"), {"pid": pid})

        again = client.get(f"/maps/{map_name}/objects/{object_id}")
        assert again.status_code == 200, again.text
        assert again.json() == first.json()
        with engine.connect() as connection:
            assert not pooled & set(connection.execute(text(READ_BACKENDS)).scalars())

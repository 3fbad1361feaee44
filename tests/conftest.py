"""Shared fixtures: a real PostgreSQL with pgvector, migrated once, and a rolled-back transaction per test.

Without ``REACT_TEST_DATABASE_URL`` the suite starts a throw-away embedded server; with it, the suite creates
its scratch databases on that server instead (the URL's user needs CREATEDB).
"""

from __future__ import annotations

import os
import shutil
import tempfile
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from sqlalchemy import Engine, create_engine, make_url, text
from sqlalchemy.orm import Session

from graph_store import database
from graph_store.embedded import EmbeddedPostgres
from service.settings import DatabaseSettings, Settings, ZenohSettings


def _public_tmp_dir(prefix: str) -> Path:
    """A fresh directory the embedded server's own system user can reach.

    Not under pytest's basetemp: every pytest process that starts resets that tree to mode 0700, which would
    lock a running server (it runs as another user when we are root) out of its data directory.
    """
    return Path(tempfile.mkdtemp(prefix=prefix))


@pytest.fixture
def public_tmp() -> Iterator[Path]:
    """A per-test directory an embedded server may live in (see ``_public_tmp_dir``); removed afterwards."""
    root = _public_tmp_dir("react-test-")
    yield root
    shutil.rmtree(root, ignore_errors=True)


@pytest.fixture(scope="session")
def server_url() -> Iterator[str]:
    """URL of a database on a real server, used only to create the suite's scratch databases."""
    given = os.environ.get("REACT_TEST_DATABASE_URL")
    if given:
        yield given
        return
    root = _public_tmp_dir("react-test-pg-")
    try:
        with EmbeddedPostgres(root, delete_on_stop=True) as server:
            yield server.url
    finally:
        shutil.rmtree(root, ignore_errors=True)


@pytest.fixture(scope="session")
def create_database(server_url: str) -> Iterator[Callable[[str], str]]:
    """A factory of fresh, empty databases on the test server; all are dropped at the end."""
    admin = create_engine(database.driver_url(server_url), isolation_level="AUTOCOMMIT")
    created: list[str] = []

    def create(prefix: str) -> str:
        name = f"{prefix}_{uuid.uuid4().hex[:8]}"
        with admin.connect() as connection:
            connection.execute(text(f'CREATE DATABASE "{name}"'))
        created.append(name)
        return make_url(database.driver_url(server_url)).set(database=name).render_as_string(hide_password=False)

    yield create
    with admin.connect() as connection:
        for name in created:
            connection.execute(text(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)'))
    admin.dispose()


@pytest.fixture(scope="session")
def database_url(create_database: Callable[[str], str]) -> str:
    """A database migrated to the latest revision, shared by the whole suite."""
    url = create_database("react_test")
    database.upgrade(url)
    return url


@pytest.fixture(scope="session")
def engine(database_url: str) -> Iterator[Engine]:
    """The suite's engine on the migrated database."""
    engine = database.make_engine(database_url, pool_size=4)
    yield engine
    engine.dispose()


@pytest.fixture
def db(engine: Engine) -> Iterator[Session]:
    """A session inside a transaction that is rolled back after the test; commits become savepoints."""
    with engine.connect() as connection:
        transaction = connection.begin()
        session = Session(bind=connection, join_transaction_mode="create_savepoint", expire_on_commit=False)
        try:
            yield session
        finally:
            session.close()
            transaction.rollback()


@pytest.fixture
def app_settings(database_url: str, public_tmp: Path) -> Callable[..., Settings]:
    """Service settings on the suite's database, state in a fresh directory, zenoh off (HTTP-only tests).

    The model is not preloaded and the upload reader not started: most HTTP tests never embed nor upload, and
    those that do load and start them on first use.

    Keyword arguments override fields, e.g. ``app_settings(auth=AuthSettings(enabled=False))``.
    """

    def build(**overrides: Any) -> Settings:
        given: dict[str, Any] = {
            "database": DatabaseSettings(url=database_url),
            "state_dir": public_tmp,
            "zenoh": ZenohSettings(enabled=False),
            "torch_threads": 2,
            "preload_model": False,
            "start_upload_reader": False,
            **overrides,
        }
        return Settings(**given)

    return build

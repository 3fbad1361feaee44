"""Engine, sessions and migrations: how the rest of the code gets a database to talk to."""

from __future__ import annotations

import contextlib
import logging
import uuid
from collections.abc import Iterator
from pathlib import Path

from alembic import command
from alembic.config import Config
from sqlalchemy import Engine, create_engine, make_url, text
from sqlalchemy.ext.asyncio import AsyncEngine, AsyncSession, async_sessionmaker, create_async_engine
from sqlalchemy.orm import Session, sessionmaker

from graph_store.embedded import EmbeddedPostgres

logger = logging.getLogger(__name__)

MIGRATIONS_DIR = Path(__file__).resolve().parent.parent / "migrations"


def driver_url(url: str) -> str:
    """``url`` with the psycopg 3 driver named, so plain ``postgresql://`` URLs work as users write them."""
    if url.startswith("postgresql://") or url.startswith("postgres://"):
        return "postgresql+psycopg://" + url.split("://", 1)[1]
    return url


def make_engine(url: str, *, pool_size: int = 10, application_name: str = "react-sg") -> Engine:
    """A pooled engine for ``url``; its connections show as ``application_name`` in ``pg_stat_activity``."""
    return create_engine(
        driver_url(url),
        pool_size=pool_size,
        max_overflow=pool_size,
        pool_pre_ping=True,
        connect_args={"application_name": application_name},
    )


def make_sessionmaker(engine: Engine) -> sessionmaker[Session]:
    """Sessions that keep loaded values after commit (repository functions return plain values anyway)."""
    return sessionmaker(engine, expire_on_commit=False)


def make_read_sessionmaker(engine: Engine) -> sessionmaker[Session]:
    """Sessions for read-only work whose every statement stands alone: no BEGIN and COMMIT round trips.

    On the same pool as ``engine``; psycopg switches autocommit on the client, so checking a connection out
    this way costs nothing extra. Never write through these (each statement would commit by itself).
    """
    return sessionmaker(engine.execution_options(isolation_level="AUTOCOMMIT"), expire_on_commit=False)


def make_async_read_engine(url: str, *, pool_size: int = 10, application_name: str = "react-sg reads") -> AsyncEngine:
    """An asyncio engine for read-only routes that run on the event loop; every statement stands alone.

    At most ``pool_size`` connections and no overflow: requests beyond that wait for a connection on the event
    loop, which costs nothing, instead of opening (and, after the burst, closing) a connection of their own.
    No ping before each use (a round trip per request): a caller retries a read that finds its connection
    dropped, and the pool then replaces every connection that predates the drop.
    """
    return create_async_engine(
        driver_url(url),
        pool_size=pool_size,
        max_overflow=0,
        isolation_level="AUTOCOMMIT",
        connect_args={"application_name": application_name},
    )


def make_async_read_sessionmaker(engine: AsyncEngine) -> async_sessionmaker[AsyncSession]:
    """Sessions on ``engine`` whose ``run_sync`` runs the (synchronous) repository functions on the event loop."""
    return async_sessionmaker(engine, expire_on_commit=False)


def alembic_config(url: str) -> Config:
    """An Alembic config pointing at our migrations and at ``url``."""
    config = Config()
    config.set_main_option("script_location", str(MIGRATIONS_DIR))
    # ConfigParser interpolation would eat '%' in passwords.
    config.set_main_option("sqlalchemy.url", url.replace("%", "%%"))
    return config


def upgrade(url: str, revision: str = "head") -> None:
    """Bring the schema at ``url`` to ``revision`` (idempotent; safe for several replicas at once)."""
    command.upgrade(alembic_config(url), revision)


def server_versions(engine: Engine) -> dict[str, str]:
    """PostgreSQL and pgvector versions of the server (raises when the database is unreachable)."""
    with engine.connect() as connection:
        postgres = connection.execute(text("SHOW server_version")).scalar_one()
        vector = connection.execute(
            text("SELECT extversion FROM pg_extension WHERE extname = 'vector'")
        ).scalar_one_or_none()
    return {"postgres": str(postgres), "pgvector": str(vector) if vector is not None else "missing"}


@contextlib.contextmanager
def scratch_database(server_url: str | None, directory: Path) -> Iterator[str]:
    """The URL of a new, empty database that is gone afterwards: for benchmarks and checks, never for a map.

    With ``server_url`` (any Postgres with pgvector, as a role that may create databases) it is a database of
    its own on that server, ``react_scratch_<random>``, dropped on exit; without, an embedded server under
    ``directory``, stopped and deleted on exit. Nothing else on the server is read or written.
    """
    if server_url is None:
        with EmbeddedPostgres(directory, delete_on_stop=True) as server:
            yield server.url
        return
    name = f"react_scratch_{uuid.uuid4().hex[:12]}"
    admin = create_engine(driver_url(server_url), isolation_level="AUTOCOMMIT")
    try:
        with admin.connect() as connection:
            connection.execute(text(f'CREATE DATABASE "{name}"'))
        logger.info("scratch database %s created", name)
        try:
            yield make_url(driver_url(server_url)).set(database=name).render_as_string(hide_password=False)
        finally:
            with admin.connect() as connection:
                connection.execute(text(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)'))
            logger.info("scratch database %s dropped", name)
    finally:
        admin.dispose()

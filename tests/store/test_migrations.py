"""Alembic migrations: upgrade to head, no drift between models and schema, and a clean round trip."""

from __future__ import annotations

from collections.abc import Callable

from alembic import command
from sqlalchemy import create_engine, inspect, text

from graph_store import database


def test_migrations_upgrade_check_downgrade_upgrade_round_trip(create_database: Callable[[str], str]) -> None:
    """upgrade head, alembic check (no drift), downgrade base leaves nothing, upgrade head again works."""
    url = create_database("react_migrations")
    config = database.alembic_config(url)
    command.upgrade(config, "head")
    command.check(config)  # raises when the models and the migrated schema differ
    engine = create_engine(database.driver_url(url))
    try:
        with engine.connect() as connection:
            tables = set(inspect(connection).get_table_names())
            assert {"map", "session", "observation", "view", "object", "cluster", "change_set"} <= tables
            vector = connection.execute(text("SELECT extversion FROM pg_extension WHERE extname = 'vector'"))
            assert vector.scalar_one_or_none() is not None
        command.downgrade(config, "base")
        with engine.connect() as connection:
            assert set(inspect(connection).get_table_names()) == {"alembic_version"}
            types = connection.execute(text("SELECT typname FROM pg_type WHERE typname = 'session_status'"))
            assert types.first() is None
        command.upgrade(config, "head")
        command.check(config)
    finally:
        engine.dispose()

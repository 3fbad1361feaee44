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


def test_migration_0007_float32_view_indexes_become_half_and_back(create_database: Callable[[str], str]) -> None:
    """Upgrading past 0007 replaces the view and observation HNSW indexes by halfvec ones; downgrading restores them."""
    url = create_database("react_migrations_half")
    config = database.alembic_config(url)
    command.upgrade(config, "0006")
    engine = create_engine(database.driver_url(url))

    def hnsw() -> set[str]:
        with engine.connect() as connection:
            found = connection.execute(text("SELECT indexname FROM pg_indexes WHERE indexname LIKE 'ix_hnsw_%'"))
            return set(found.scalars())

    try:
        with engine.begin() as connection:
            # What the service made for a registered 4-d model before 0007.
            connection.execute(
                text("INSERT INTO embedding_model (name, version, dim, card) VALUES ('m', '1', 4, '{}')")
            )
            for table in ("view", "observation", "object"):
                connection.execute(
                    text(
                        f'CREATE INDEX ix_hnsw_{table}_embedding_4 ON "{table}" USING hnsw '
                        "((embedding::vector(4)) vector_l2_ops) WHERE embedding_dim = 4"
                    )
                )
        command.upgrade(config, "head")
        assert hnsw() == {
            "ix_hnsw_view_embedding_half_4",
            "ix_hnsw_observation_embedding_half_4",
            "ix_hnsw_object_embedding_4",
        }
        command.downgrade(config, "0006")
        assert hnsw() == {"ix_hnsw_view_embedding_4", "ix_hnsw_observation_embedding_4", "ix_hnsw_object_embedding_4"}
    finally:
        engine.dispose()

"""Alembic environment: runs our migrations online against the configured URL, one replica at a time."""

from __future__ import annotations

from typing import Any

from alembic import context
from sqlalchemy import text

from graph_store.database import make_engine
from graph_store.models import HNSW_INDEX_PREFIX, Base

# Any number only our migrations use, so concurrent replicas starting together migrate one after another.
MIGRATION_LOCK_ID = 0x5EAC7


def include_object(obj: Any, name: str | None, type_: str, reflected: bool, compare_to: Any) -> bool:
    """Per-dimension HNSW indexes are created at run time (graph_store.vectors), not by migrations."""
    return not (type_ == "index" and name is not None and name.startswith(HNSW_INDEX_PREFIX))


def run_migrations_online() -> None:
    url = context.config.get_main_option("sqlalchemy.url")
    assert url is not None, "sqlalchemy.url must be set on the Alembic config"
    engine = make_engine(url, pool_size=1)
    try:
        with engine.connect() as connection:
            connection.execute(text("SELECT pg_advisory_lock(:id)"), {"id": MIGRATION_LOCK_ID})
            try:
                context.configure(
                    connection=connection,
                    target_metadata=Base.metadata,
                    include_object=include_object,
                    compare_type=True,
                )
                with context.begin_transaction():
                    context.run_migrations()
                connection.commit()
            finally:
                connection.execute(text("SELECT pg_advisory_unlock(:id)"), {"id": MIGRATION_LOCK_ID})
                connection.commit()
    finally:
        engine.dispose()


run_migrations_online()

"""Alembic migrations: upgrade to head, no drift between models and schema, and a clean round trip."""

from __future__ import annotations

import uuid
from collections.abc import Callable

import numpy as np
import pytest
from alembic import command
from sqlalchemy import create_engine, inspect, text
from sqlalchemy.orm import Session

from graph_store import changes, database, maps, queries, sessions
from graph_store.records import ObservationRecord
from matcher import ChangeSet, ClusterUpdate, NewObject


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
        # Not to head: from 0012 on, views are indexed per map (tests/store/test_view_index.py).
        command.upgrade(config, "0011")
        assert hnsw() == {
            "ix_hnsw_view_embedding_half_4",
            "ix_hnsw_observation_embedding_half_4",
            "ix_hnsw_object_embedding_4",
        }
        command.downgrade(config, "0006")
        assert hnsw() == {"ix_hnsw_view_embedding_4", "ix_hnsw_observation_embedding_4", "ix_hnsw_object_embedding_4"}
    finally:
        engine.dispose()


def test_migration_0010_history_symbols_filled_from_observations(create_database: Callable[[str], str]) -> None:
    """Entries written before 0010 (no symbol column) read their observation's symbol after the upgrade."""
    url = create_database("react_migrations_history")
    config = database.alembic_config(url)
    command.upgrade(config, "head")
    engine = database.make_engine(url, pool_size=1)
    try:
        with Session(engine) as db, db.begin():
            model = maps.ensure_embedding_model(db, name="m", version="1", dim=2)
            lab = maps.add_map(db, name="lab", visual_threshold=0.5, embedding_model_id=model.id)
            info = sessions.ensure_session(db, map_id=lab.id, robot="spot", external_id="s1")
            chair = ObservationRecord(symbol="O(4)", semantic_label="chair", position=(1.0, 2.0, 0.0))
            sessions.replace_observations(db, session_id=info.id, observations=[chair])
            cluster = ClusterUpdate("new:0", None, "chair", ("O(4)",), np.array([1.0, 0.0]), 1, None)
            new = (NewObject("O(4)", "new:0"),)
            change_set = ChangeSet(
                matched=(), absent=(), new=new, unobserved=(), clusters=(cluster,), visual_threshold=0.5
            )
            object_id = changes.apply_change_set(db, session_id=info.id, change_set=change_set).object_ids["O(4)"]
        command.downgrade(config, "0009")
        with engine.connect() as connection:
            columns = {c["name"] for c in inspect(connection).get_columns("position_history")}
            assert "observation_symbol" not in columns
        command.upgrade(config, "head")
        with Session(engine) as db:
            (entry,) = queries.get_object_history(db, object_id=object_id)
        assert (entry.sequence, entry.observation_symbol, entry.position) == (1, "O(4)", (1.0, 2.0, 0.0))
    finally:
        engine.dispose()


def _seed_view(url: str, values: str, *, drop_index: bool = False) -> None:
    """One map, session, frame, observation and a 4-d view embedding (``values``, pgvector text) in raw SQL."""
    engine = create_engine(database.driver_url(url))
    try:
        with Session(engine) as s, s.begin():
            model = maps.ensure_embedding_model(s, name="m", version="1", dim=4)
            robot = maps.ensure_robot(s, name="r")
            map_id = maps.ensure_map(s, name="flat", visual_threshold=0.45, embedding_model_id=model.id).id
            if drop_index:
                # Made by the service at model registration before 0012 (graph_store.vectors makes it no more).
                s.execute(text("DROP INDEX IF EXISTS ix_hnsw_view_embedding_half_4"))
            session_id = uuid.uuid4()
            s.execute(
                text(
                    "INSERT INTO session (id, map_id, robot_id, external_id, status, started_at, sequence, parameters) "
                    "VALUES (:id, :map, :robot, 'pass-0', 'applied', now(), 1, '{}')"
                ),
                {"id": session_id, "map": map_id, "robot": robot},
            )
            s.execute(
                text(
                    "INSERT INTO frame (session_id, external_id, width, height, media_type, image) "
                    "VALUES (:id, 'f0', 8, 1, 'image/png', '\\x00')"
                ),
                {"id": session_id},
            )
            s.execute(
                text(
                    "INSERT INTO observation (session_id, symbol, semantic_label, x, y, z, view_count, attributes) "
                    "VALUES (:id, 'O(1)', 'chair', 0, 0, 0, 1, '{}')"
                ),
                {"id": session_id},
            )
            s.execute(
                text(
                    "INSERT INTO view (observation_id, frame_id, mask_box, mask, embedding, embedding_dim) "
                    "SELECT o.id, f.id, '{0,0,8,1}', '\\xff', CAST(:v AS vector), 4 FROM observation o, frame f"
                ),
                {"v": values},
            )
    finally:
        engine.dispose()


def test_migration_0009_view_embeddings_become_half_rounded_and_back(create_database: Callable[[str], str]) -> None:
    """Past 0009 a stored float32 view vector reads back rounded to half precision, still indexed; down, float32."""
    url = create_database("react_migrations_0009")
    config = database.alembic_config(url)
    command.upgrade(config, "0008")
    _seed_view(url, "[0.1,-2.5,1000.3,65504]")
    # Not to head: from 0012 on, views are indexed per map (tests/store/test_view_index.py).
    command.upgrade(config, "0011")
    engine = create_engine(database.driver_url(url))
    try:
        with engine.connect() as connection:
            column = "SELECT format_type(atttypid, atttypmod) FROM pg_attribute WHERE attrelid = 'view'::regclass "
            column += "AND attname = 'embedding'"
            assert connection.execute(text(column)).scalar_one() == "halfvec"
            stored = connection.execute(text("SELECT embedding::real[] FROM view")).scalar_one()
            expected = np.array([0.1, -2.5, 1000.3, 65504.0], dtype=np.float32).astype(np.float16).astype(np.float32)
            assert np.array_equal(np.array(stored, dtype=np.float32), expected)
            indexes = connection.execute(text("SELECT indexname FROM pg_indexes WHERE tablename = 'view'"))
            assert "ix_hnsw_view_embedding_half_4" in set(indexes.scalars())
        command.downgrade(config, "0008")
        with engine.connect() as connection:
            assert connection.execute(text(column)).scalar_one() == "vector"
            stored = connection.execute(text("SELECT embedding::real[] FROM view")).scalar_one()
            assert np.array_equal(np.array(stored, dtype=np.float32), expected)
            indexes = connection.execute(text("SELECT indexname FROM pg_indexes WHERE tablename = 'view'"))
            assert "ix_hnsw_view_embedding_half_4" in set(indexes.scalars())
    finally:
        engine.dispose()


def test_migration_0009_value_beyond_half_range_refused_naming_view(create_database: Callable[[str], str]) -> None:
    """A stored view value beyond ±65,504 stops the upgrade with a message naming the view and value."""
    url = create_database("react_migrations_0009_wide")
    config = database.alembic_config(url)
    command.upgrade(config, "0008")
    # The half index of 0007 refuses such a value at insert: a store from before 0007 could hold one.
    _seed_view(url, "[0,0,-70000,1]", drop_index=True)
    with pytest.raises(RuntimeError, match=r"view \d+ has an embedding value -70000, beyond half precision's ±65504"):
        command.upgrade(config, "head")

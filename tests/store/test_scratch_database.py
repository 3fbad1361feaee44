"""Scratch databases for benchmarks: a database of its own on a given server, gone afterwards."""

from __future__ import annotations

from pathlib import Path

from sqlalchemy import create_engine, text

from graph_store import database, maps


def _databases(server_url: str) -> set[str]:
    engine = create_engine(database.driver_url(server_url))
    try:
        with engine.connect() as connection:
            return {row[0] for row in connection.execute(text("SELECT datname FROM pg_database"))}
    finally:
        engine.dispose()


def test_scratch_database_on_a_given_server_is_migratable_and_dropped(server_url: str, tmp_path: Path) -> None:
    """On a given server the scratch database is a new one that takes the schema and a map, and is dropped on
    exit; the server's other databases are untouched."""
    before = _databases(server_url)
    with database.scratch_database(server_url, tmp_path) as url:
        name = url.rsplit("/", 1)[1].split("?", 1)[0]
        assert name.startswith("react_scratch_") and name not in before
        database.upgrade(url)
        engine = database.make_engine(url, pool_size=1)
        try:
            with database.make_sessionmaker(engine).begin() as session:
                model = maps.ensure_embedding_model(session, name="efficientnet-lite0", version="scratch", dim=4)
                maps.ensure_map(session, name="scratch", visual_threshold=0.4, embedding_model_id=model.id)
        finally:
            engine.dispose()
        assert _databases(server_url) == before | {name}
    assert _databases(server_url) == before
    assert not any(tmp_path.iterdir())  # no embedded server was started

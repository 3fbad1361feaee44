"""Per-map view indexes: nearest views through the map's own HNSW index (half vectors below 1,024 dimensions,
binary codes from there), created with the map's first views, dropped with the map, built by migration 0012."""

from __future__ import annotations

import dataclasses
import uuid
from collections.abc import Callable

import numpy as np
import pytest
from alembic import command
from sqlalchemy import create_engine, select, text
from sqlalchemy.orm import Session

from graph_store import database, maps, queries, reembed, sessions, vectors
from graph_store.errors import NotFoundError
from graph_store.models import Frame, Map, View
from graph_store.records import FrameRecord, MapInfo, ObservationRecord, ViewRecord

DIM = 16  # indexed as half vectors
BINARY_DIM = 1280  # the default model's, indexed as binary codes


def _map(db: Session, name: str, dim: int = DIM) -> MapInfo:
    model = maps.ensure_embedding_model(db, name="view-index-model", version=f"v{dim}", dim=dim)
    return maps.add_map(db, name=name, visual_threshold=0.5, embedding_model_id=model.id)


def _store_views(db: Session, lab: MapInfo, points: np.ndarray, name: str) -> list[int]:
    """A new session of ``lab`` with one observation whose views are embedded at ``points`` (n, d); view ids
    in the order of the points."""
    info = sessions.ensure_session(db, map_id=lab.id, robot="spot", external_id=name)
    frames = [
        FrameRecord(external_id=f"f{i}", width=4, height=2, media_type="image/png", image=b"\x89PNG")
        for i in range(len(points))
    ]
    sessions.add_frames(db, session_id=info.id, frames=frames)
    views = tuple(
        ViewRecord(frame_external_id=f"f{i}", mask_box=(0, 0, 2, 2), mask=b"\xf0", embedding=p)
        for i, p in enumerate(points)
    )
    observation = ObservationRecord(
        symbol="O(1)", semantic_label="chair", position=(0.0, 0.0, 0.0), embedding=points[0], view_count=len(views)
    )
    sessions.replace_observations(db, session_id=info.id, observations=[dataclasses.replace(observation, views=views)])
    by_frame = dict(
        db.execute(
            select(Frame.external_id, View.id).join(View, View.frame_id == Frame.id).where(Frame.session_id == info.id)
        ).all()
    )
    return [by_frame[f"f{i}"] for i in range(len(points))]


@pytest.mark.parametrize("dim", [DIM, BINARY_DIM])
def test_nearest_views_small_map_equals_exact_search(db: Session, dim: int) -> None:
    """On a map of 150 views (fewer than the candidates asked), the index answers exactly what brute force does."""
    rng = np.random.default_rng(7)
    lab = _map(db, "lab", dim)
    _map(db, "other", dim)
    points = rng.normal(size=(150, dim)).astype(np.float32)
    ids = np.array(_store_views(db, lab, points, "s1"))
    stored = points.astype(np.float16).astype(np.float32)
    for query in rng.normal(size=(20, dim)).astype(np.float32):
        hits = queries.nearest_views(db, map_id=lab.id, vector=query, k=10)
        distances = np.linalg.norm(stored - query, axis=1)
        order = np.lexsort((ids, distances))[:10]
        assert [h.id for h in hits] == ids[order].tolist()
        np.testing.assert_allclose([h.distance for h in hits], distances[order], rtol=1e-5)


def test_nearest_views_other_maps_closer_views_never_returned(db: Session) -> None:
    """Views of other maps, even right at the query, never come back; asking more than the map has returns its all."""
    rng = np.random.default_rng(8)
    lab = _map(db, "lab")
    other = _map(db, "other")
    query = rng.normal(size=DIM).astype(np.float32)
    own = _store_views(db, lab, (query + 5 + rng.normal(size=(12, DIM))).astype(np.float32), "s1")
    _store_views(db, other, (query + 0.01 * rng.normal(size=(40, DIM))).astype(np.float32), "s1")
    hits = queries.nearest_views(db, map_id=lab.id, vector=query, k=50)
    assert sorted(h.id for h in hits) == sorted(own)
    assert [h.distance for h in hits] == sorted(h.distance for h in hits)


@pytest.mark.parametrize("dim", [DIM, BINARY_DIM])
def test_nearest_views_plan_uses_the_maps_own_index(db: Session, dim: int) -> None:
    """EXPLAIN of the statement nearest_views runs names the asked map's index, not the other map's."""
    rng = np.random.default_rng(9)
    lab = _map(db, "lab", dim)
    other = _map(db, "other", dim)
    _store_views(db, lab, rng.normal(size=(30, dim)).astype(np.float32), "s1")
    _store_views(db, other, rng.normal(size=(30, dim)).astype(np.float32), "s1")
    db.execute(text("SET LOCAL enable_sort = off"))  # as nearest_in_view_index runs it
    query = "[" + ",".join(repr(float(x)) for x in rng.normal(size=dim).astype(np.float32)) + "]"
    statement = vectors.view_search_statement(lab.id, dim)
    plan = "\n".join(db.execute(text("EXPLAIN " + statement), {"query": query, "candidates": 100, "k": 5}).scalars())
    assert vectors.view_index_name(lab.id, dim) in plan
    assert vectors.view_index_name(other.id, dim) not in plan


def test_view_index_new_map_gets_its_index_with_its_first_views(db: Session) -> None:
    """A map has no view index before its first views are stored, and one of its model's dimension after."""
    lab = _map(db, "lab")
    assert vectors.list_view_indexes(db, map_id=lab.id) == {}
    _store_views(db, lab, np.eye(DIM, dtype=np.float32)[:3], "s1")
    assert vectors.list_view_indexes(db, map_id=lab.id) == {vectors.view_index_name(lab.id, DIM): (lab.id, DIM)}


def test_delete_map_drops_its_view_index_and_views_only(db: Session) -> None:
    """Deleting a map drops its view index and views; another map's index and views stay and still answer."""
    lab = _map(db, "lab")
    other = _map(db, "other")
    _store_views(db, lab, np.eye(DIM, dtype=np.float32)[:3], "s1")
    kept = _store_views(db, other, np.eye(DIM, dtype=np.float32)[3:6], "s1")
    maps.delete_map(db, map_id=lab.id)
    assert vectors.list_view_indexes(db, map_id=lab.id) == {}
    assert db.get(Map, lab.id) is None
    assert db.scalars(select(View.id).where(View.map_id == lab.id)).all() == []
    assert set(vectors.list_view_indexes(db, map_id=other.id)) == {vectors.view_index_name(other.id, DIM)}
    hits = queries.nearest_views(db, map_id=other.id, vector=np.eye(DIM, dtype=np.float32)[4], k=1)
    assert [h.id for h in hits] == [kept[1]]


def test_delete_map_unknown_id_raises_not_found(db: Session) -> None:
    """Deleting a map that does not exist raises NotFoundError naming it."""
    missing = uuid.uuid4()
    try:
        maps.delete_map(db, map_id=missing)
    except NotFoundError as error:
        assert str(missing) in str(error)
    else:
        raise AssertionError("delete_map of an unknown map did not raise")


def test_migration_0012_upgrade_keeps_vectors_fills_map_builds_index(create_database: Callable[[str], str]) -> None:
    """From 0011: every view vector stays bit for bit, views get their map, each map its index; and back."""
    url = create_database("react_migrations_view_index")
    config = database.alembic_config(url)
    command.upgrade(config, "0011")
    engine = create_engine(database.driver_url(url))
    rng = np.random.default_rng(12)
    try:
        with engine.begin() as connection:
            connection.execute(
                text("INSERT INTO embedding_model (name, version, dim, card) VALUES ('m', '1', 4, '{}')")
            )
            connection.execute(
                text(
                    'CREATE INDEX ix_hnsw_view_embedding_half_4 ON "view" USING hnsw '
                    "((embedding::halfvec(4)) halfvec_l2_ops) WHERE embedding_dim = 4"
                )
            )
            map_ids = [uuid.uuid4(), uuid.uuid4()]
            robot = uuid.uuid4()
            connection.execute(text("INSERT INTO robot (id, name) VALUES (:r, 'spot')"), {"r": robot})
            for m, map_id in enumerate(map_ids):
                session_id = uuid.uuid4()
                connection.execute(
                    text(
                        "INSERT INTO map (id, name, description, visual_threshold, applied_sessions) "
                        "VALUES (:m, :name, '', 0.5, 0)"
                    ),
                    {"m": map_id, "name": f"map-{m}"},
                )
                connection.execute(
                    text(
                        "INSERT INTO session (id, map_id, robot_id, external_id, status, started_at, parameters) "
                        "VALUES (:s, :m, :r, 'pass', 'open', now(), '{}')"
                    ),
                    {"s": session_id, "m": map_id, "r": robot},
                )
                obs = connection.execute(
                    text(
                        "INSERT INTO observation (session_id, symbol, semantic_label, x, y, z, view_count, "
                        "attributes) VALUES (:s, 'O(1)', 'chair', 0, 0, 0, 3, '{}') RETURNING id"
                    ),
                    {"s": session_id},
                ).scalar_one()
                dim = (4, BINARY_DIM)[m]
                for f in range(3):
                    frame = connection.execute(
                        text(
                            "INSERT INTO frame (session_id, external_id, width, height, media_type, image) "
                            "VALUES (:s, :f, 4, 2, 'image/png', '\\x00') RETURNING id"
                        ),
                        {"s": session_id, "f": f"f{f}"},
                    ).scalar_one()
                    vector = "[" + ",".join(repr(float(x)) for x in rng.normal(size=dim).astype(np.float16)) + "]"
                    connection.execute(
                        text(
                            "INSERT INTO view (observation_id, frame_id, mask_box, mask, embedding, embedding_dim) "
                            "VALUES (:o, :f, '{0,0,1,1}', '\\x01', CAST(:e AS halfvec), :d)"
                        ),
                        {"o": obs, "f": frame, "e": vector, "d": dim},
                    )
        with engine.connect() as connection:
            before = dict(connection.execute(text("SELECT id, embedding::text FROM view")).all())
        command.upgrade(config, "head")
        with engine.connect() as connection:
            after = {i: (e, m) for i, e, m in connection.execute(text("SELECT id, embedding::text, map_id FROM view"))}
            owners = dict(
                connection.execute(
                    text(
                        "SELECT v.id, s.map_id FROM view v JOIN observation o ON o.id = v.observation_id "
                        "JOIN session s ON s.id = o.session_id"
                    )
                ).all()
            )
            names = set(
                connection.execute(
                    text("SELECT indexname FROM pg_indexes WHERE indexname LIKE 'ix_hnsw_view%'")
                ).scalars()
            )
        assert {i: e for i, (e, _) in after.items()} == before
        assert {i: m for i, (_, m) in after.items()} == owners
        assert names == {f"ix_hnsw_view_{map_ids[0].hex}_h4", f"ix_hnsw_view_{map_ids[1].hex}_b{BINARY_DIM}"}
        with Session(engine) as s:
            for target, (vector, map_id) in after.items():
                query = np.array(vector.strip("[]").split(","), dtype=np.float32)
                hits = queries.nearest_views(s, map_id=map_id, vector=query, k=1)
                assert [h.id for h in hits] == [target]
        command.downgrade(config, "0011")
        with engine.connect() as connection:
            names = set(
                connection.execute(
                    text("SELECT indexname FROM pg_indexes WHERE indexname LIKE 'ix_hnsw_view%'")
                ).scalars()
            )
            assert dict(connection.execute(text("SELECT id, embedding::text FROM view")).all()) == before
        assert names == {"ix_hnsw_view_embedding_half_4"}
    finally:
        engine.dispose()


def test_switch_map_model_new_dimension_replaces_the_maps_view_index(db: Session) -> None:
    """A model switch to another dimension leaves the map one index, of the new dimension, which answers."""
    rng = np.random.default_rng(13)
    lab = _map(db, "lab", DIM)
    ids = _store_views(db, lab, rng.normal(size=(5, DIM)).astype(np.float32), "s1")
    model = maps.ensure_embedding_model(db, name="view-index-model", version="wide", dim=BINARY_DIM)
    wide = rng.normal(size=(5, BINARY_DIM)).astype(np.float32)
    reembed.switch_map_model(
        db, map_id=lab.id, model_id=model.id, visual_threshold=0.5, view_embeddings=dict(zip(ids, wide, strict=True))
    )
    assert vectors.list_view_indexes(db, map_id=lab.id) == {
        vectors.view_index_name(lab.id, BINARY_DIM): (lab.id, BINARY_DIM)
    }
    hits = queries.nearest_views(db, map_id=lab.id, vector=wide[3], k=2)
    assert hits[0].id == ids[3]


def test_nearest_views_map_without_its_index_answers_by_exact_search(db: Session) -> None:
    """With the map's index gone (views written by hand), the search compares every view of the map instead."""
    rng = np.random.default_rng(14)
    lab = _map(db, "lab")
    other = _map(db, "other")
    points = rng.normal(size=(40, DIM)).astype(np.float32)
    ids = np.array(_store_views(db, lab, points, "s1"))
    _store_views(db, other, points + 0.001, "s1")
    vectors.drop_view_indexes(db, map_id=lab.id)
    query = rng.normal(size=DIM).astype(np.float32)
    hits = queries.nearest_views(db, map_id=lab.id, vector=query, k=5)
    distances = np.linalg.norm(points.astype(np.float16).astype(np.float32) - query, axis=1)
    assert [h.id for h in hits] == ids[np.lexsort((ids, distances))[:5]].tolist()

"""What many maps cost the view table: one HNSW index per map (``graph_store.vectors.ensure_view_index``).

PostgreSQL locks every index of a table while it plans a query on it (and while it inserts into it), and
holds those locks until the transaction ends, in a lock table of ``max_locks_per_transaction`` x
``max_connections`` entries. This creates ``--maps`` maps with a few views each (so each has its index),
then measures, for a query on ``view`` that no view index answers (one observation's views, the commonest
kind): its planning time, with the same query at one map as the baseline, and how many transactions holding
such a query can be open at once before the server runs out of lock table, up to ``--connections``.

Run: ``.venv/bin/python benchmarks/view_index_maps.py [--maps 500] [--connections 40]``
"""

from __future__ import annotations

import argparse
import os
import shutil
import tempfile
import time
import uuid
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
from sqlalchemy import Engine, insert, text
from sqlalchemy.exc import OperationalError
from sqlalchemy.orm import Session, sessionmaker

from graph_store import database, maps
from graph_store.models import MappingSession, SessionStatus
from graph_store.vectors import ensure_view_index, list_view_indexes

DIM = 1280


def add_maps(db: sessionmaker[Session], first: int, count: int, model_id: int) -> None:
    """Maps ``first`` .. ``first + count - 1``, each with one session, observation and 3 views, and its index."""
    with db.begin() as s:
        robot = maps.ensure_robot(s, name="robot-0")
        for m in range(first, first + count):
            map_id = maps.ensure_map(s, name=f"map-{m}", visual_threshold=0.45, embedding_model_id=model_id).id
            session_id = uuid.uuid4()
            s.execute(
                insert(MappingSession),
                [
                    {
                        "id": session_id,
                        "map_id": map_id,
                        "robot_id": robot,
                        "external_id": "pass-0",
                        "status": SessionStatus.APPLIED,
                        "started_at": datetime(2025, 1, 1, tzinfo=UTC),
                        "sequence": 1,
                        "parameters": {},
                    }
                ],
            )
            s.execute(
                text(
                    "WITH f AS (INSERT INTO frame (session_id, external_id, width, height, media_type, image) "
                    "SELECT :sid, 'f' || i, 4, 2, 'image/png', '\\x00' FROM generate_series(0, 2) i RETURNING id), "
                    "o AS (INSERT INTO observation (session_id, symbol, semantic_label, x, y, z, view_count, "
                    "attributes) VALUES (:sid, 'O(1)', 'chair', 0, 0, 0, 3, '{}') RETURNING id) "
                    "INSERT INTO view (observation_id, frame_id, map_id, mask_box, mask, embedding, embedding_dim) "
                    "SELECT o.id, f.id, :map, '{0,0,1,1}', '\\x01', "
                    "array_fill(random()::real, ARRAY[:dim])::halfvec, :dim FROM o, f"
                ),
                {"sid": session_id, "map": map_id, "dim": DIM},
            )
            ensure_view_index(s, map_id=map_id, dim=DIM)


def planning_ms(engine: Engine, repeats: int = 50) -> float:
    """Median planning time (ms) of one observation's views, in a fresh transaction each time."""
    times = []
    with engine.connect() as connection:
        for _ in range(repeats):
            with connection.begin():
                plan = connection.execute(
                    text("EXPLAIN (SUMMARY, FORMAT JSON) SELECT id FROM view WHERE observation_id = 1")
                ).scalar_one()
                times.append(float(plan[0]["Planning Time"]))
    return float(np.median(times))


def open_transactions(engine: Engine, most: int) -> tuple[int, str]:
    """How many transactions that ran the query can stay open together (up to ``most``), and why it stopped."""
    held = []
    reason = f"all {most} held"
    try:
        for _ in range(most):
            connection = engine.connect()
            held.append(connection)
            connection.begin()
            connection.execute(text("SELECT id FROM view WHERE observation_id = 1")).all()
    except OperationalError as error:
        reason = str(error.orig).splitlines()[0]
        held.pop().close()
    finally:
        count = len(held)
        for connection in held:
            connection.close()
    return count, reason


def main(args: argparse.Namespace) -> None:
    root = Path(tempfile.mkdtemp(prefix="react-view-maps-"))
    try:
        with database.scratch_database(args.database_url, root / "db") as url:
            database.upgrade(url)
            engine = database.make_engine(url, pool_size=args.connections + 2)
            db = database.make_sessionmaker(engine)
            with db.begin() as s:
                model = maps.ensure_embedding_model(s, name="efficientnet-lite0", version="maps-bench", dim=DIM)
                settings = {
                    name: s.execute(text(f"SHOW {name}")).scalar_one()
                    for name in ("max_locks_per_transaction", "max_connections", "server_version")
                }
            add_maps(db, 0, 1, model.id)
            base = planning_ms(engine)
            base_open, _ = open_transactions(engine, args.connections)
            t0 = time.perf_counter()
            add_maps(db, 1, args.maps - 1, model.id)
            create_s = time.perf_counter() - t0
            with db() as s:
                indexes = len(list_view_indexes(s))
            many = planning_ms(engine)
            many_open, reason = open_transactions(engine, args.connections)
            engine.dispose()
    finally:
        shutil.rmtree(root, ignore_errors=True)
    print(f"server {settings}")
    print(
        f"{args.maps} maps, {indexes} view indexes, made in {create_s:.1f} s "
        f"({1e3 * create_s / args.maps:.0f} ms a map)"
    )
    print(
        f"planning a query on view: {many:.2f} ms at {args.maps} maps, baseline {base:.2f} ms at 1 ({many / base:.1f}x)"
    )
    print(f"open transactions that queried view: {many_open} at {args.maps} maps ({reason}); {base_open} at 1")
    print(
        f"summary: {args.maps} maps: planning {many / base:.1f}x one map's, {many_open} of {args.connections} "
        f"transactions open at once (load {os.getloadavg()[0]:.1f})"
    )


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--maps", type=int, default=500)
    parser.add_argument("--connections", type=int, default=40)
    parser.add_argument(
        "--database-url",
        default=None,
        help="a Postgres server with pgvector to run on, as a role that may create databases: the run uses a "
        "scratch database of its own there and drops it (default: an embedded server)",
    )
    main(parser.parse_args())

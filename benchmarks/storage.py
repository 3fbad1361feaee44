"""Storage: bytes per session by table, growth over many sessions of one map, history and as_of at the last.

Sessions of ``--objects`` objects x ``--views`` views on ``--frames`` frames of 320x240 (real PNGs of smooth
images with camera-like noise, real bit-packed masks, synthetic view embeddings of ``--dim`` under a
registered model, as ``benchmarks/online_latency.py`` makes them) are stored and applied one after the
other into one map of an embedded PostgreSQL in a temp dir, the way ``react-sg ingest`` does
(``Ingestor.store`` then ``Ingestor.finish``); objects move a little from session to session.

Figures: the growth of every table (``pg_total_relation_size``: heap, TOAST and indexes) per session,
averaged over all sessions after the first; the database size at checkpoints; p99 of one object's history
(``get_object_history``) and of the map as of its last session (``list_objects(as_of_session=...)``), and at the
last session also p99 of the history *route* (``GET /maps/{map}/objects/{id}/history`` through the service's app
in-process, with FastAPI's test client), beside the where-is route's in the same minutes: the cost of the HTTP
path itself (the test client, the middleware, the event loop) for an answer of one object.
Baselines in the same run: for bytes, the payload itself (PNG frames + packed masks + float32 embeddings),
so the ratio is the store's overhead; for the queries, the same queries after the ``--early`` th session, so
the ratio is what ``--sessions`` sessions of history cost. Goals: <= 10 MB per session, p99 <= 20 ms.

``--history-sessions N`` takes the query figures after N sessions where ingesting them all would take hours:
the sessions beyond ``--sessions`` are appended in SQL (``extend_history``: a session, an observation and a
history entry per object, as an applied session leaves them), so that as_of and history read a map's year.

The machine is shared and has 2 cores; expect noise.

Run: ``.venv/bin/python benchmarks/storage.py [--sessions 1000] [--objects 50] [--views 20] [--frames 60]
[--history-sessions 1000]``
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
import uuid
from collections.abc import Callable
from pathlib import Path

import numpy as np
from fastapi.testclient import TestClient
from sqlalchemy import text
from sqlalchemy.orm import Session, sessionmaker

from graph_store import database, maps, queries
from lab.camera_sessions import MAP_NAME, box_session, smooth_frames, store_view_embeddings
from service.app import create_app
from service.convert import frame_record, observation_records
from service.ingest import Ingestor
from service.settings import AuthSettings, DatabaseSettings, Settings, ZenohSettings
from service.views import ViewEmbedder

GOAL_MB_PER_SESSION = 10.0
GOAL_P99_MS = 20.0


def table_sizes(db: sessionmaker[Session]) -> dict[str, int]:
    """Bytes of every table of the public schema, with its TOAST and indexes."""
    with db() as s:
        rows = s.execute(
            text(
                "SELECT c.relname, pg_total_relation_size(c.oid) FROM pg_class c "
                "JOIN pg_namespace n ON n.oid = c.relnamespace WHERE n.nspname = 'public' AND c.relkind = 'r'"
            )
        ).all()
    return {str(name): int(size) for name, size in rows}


def p99_ms(call: Callable[[], object], n: int) -> float:
    """p99 latency (ms) of ``n`` calls one after the other, after a few warm-up calls."""
    for _ in range(min(5, n)):
        call()
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        call()
        times.append(time.perf_counter() - t0)
    return float(np.percentile(times, 99)) * 1e3


def query_p99(
    db: sessionmaker[Session], map_id: uuid.UUID, last: uuid.UUID, rng: np.random.Generator
) -> tuple[float, float]:
    """p99 ms of one random object's history, and of the whole map as of session ``last``."""
    with db() as s:
        ids = [o.id for o in queries.list_objects(s, map_id=map_id)]
    picks = iter(rng.choice(len(ids), size=400).tolist())

    def history() -> None:
        with db() as s:
            queries.get_object_history(s, object_id=ids[next(picks)])

    def as_of() -> None:
        with db() as s:
            queries.list_objects(s, map_id=map_id, as_of_session=last)

    return p99_ms(history, 200), p99_ms(as_of, 50)


def route_p99(
    url: str, state_dir: Path, map_id: uuid.UUID, db: sessionmaker[Session], n: int
) -> tuple[float, float, float, float]:
    """p99 ms of the history route and of the where-is route of random objects, in alternating blocks of 50, then
    the medians of both."""
    settings = Settings(
        database=DatabaseSettings(url=url),
        state_dir=state_dir,
        zenoh=ZenohSettings(enabled=False),
        auth=AuthSettings(enabled=False),
        preload_model=False,
        start_upload_reader=False,
    )
    with db() as s:
        ids = [o.id for o in queries.list_objects(s, map_id=map_id)]
    picks = np.random.default_rng(5).choice(len(ids), size=2 * n + 10).tolist()
    times: dict[str, list[float]] = {"history": [], "where": []}
    with TestClient(create_app(settings)) as client:
        paths = {"history": "/maps/" + MAP_NAME + "/objects/{}/history", "where": "/maps/" + MAP_NAME + "/objects/{}"}
        for path in paths.values():
            for k in picks[:5]:
                assert client.get(path.format(ids[k])).status_code == 200
        for block in range(0, n, 50):
            for name, path in paths.items() if block % 100 == 0 else reversed(paths.items()):
                for k in picks[2 * block : 2 * block + 50]:
                    t0 = time.perf_counter()
                    response = client.get(path.format(ids[k]))
                    times[name].append(time.perf_counter() - t0)
                    assert response.status_code == 200, response.text
    history, where = np.array(times["history"]) * 1e3, np.array(times["where"]) * 1e3
    return (
        float(np.percentile(history, 99)),
        float(np.percentile(where, 99)),
        float(np.median(history)),
        float(np.median(where)),
    )


def extend_history(db: sessionmaker[Session], map_id: uuid.UUID, count: int) -> uuid.UUID:
    """Append ``count`` applied sessions to the map in SQL, each seeing every object of the last real session
    again a little moved (an observation per object, no views or frames); returns the last one's id.

    What as_of and history read (sessions, observations, position history) grows as ``count`` sessions of
    ingest would grow it, in seconds instead of hours; the bytes per session are not measured on these.
    """
    with db.begin() as s:
        first = int(s.execute(text("SELECT applied_sessions FROM map WHERE id = :m"), {"m": map_id}).scalar_one())
        s.execute(
            text(
                "INSERT INTO session (id, map_id, robot_id, external_id, status, started_at, ended_at, applied_at, "
                "sequence, parameters, snapshot_sequence) "
                "SELECT gen_random_uuid(), :m, (SELECT robot_id FROM session WHERE map_id = :m LIMIT 1), "
                "'history-' || g, 'applied', now(), now(), now(), :first + g, '{}', 0 FROM generate_series(1, :n) g"
            ),
            {"m": map_id, "first": first, "n": count},
        )
        # The objects as the last real session saw them, each under the symbol it had there.
        s.execute(
            text(
                "CREATE TEMP TABLE seen ON COMMIT DROP AS SELECT o.id, ob.symbol, ob.semantic_label, o.x, o.y, o.z "
                "FROM object o JOIN observation ob ON ob.object_id = o.id JOIN session ss ON ss.id = ob.session_id "
                "WHERE o.map_id = :m AND ss.sequence = :first"
            ),
            {"m": map_id, "first": first},
        )
        s.execute(
            text(
                "INSERT INTO observation (session_id, symbol, semantic_label, x, y, z, view_count, attributes, "
                "object_id) SELECT ss.id, seen.symbol, seen.semantic_label, seen.x + (random() - 0.5) * 0.4, "
                "seen.y + (random() - 0.5) * 0.4, seen.z, 0, '{}', seen.id FROM seen CROSS JOIN session ss "
                "WHERE ss.map_id = :m AND ss.sequence > :first"
            ),
            {"m": map_id, "first": first},
        )
        s.execute(
            text(
                "INSERT INTO position_history (object_id, session_id, sequence, state, x, y, z, observation_id, "
                "observation_symbol) SELECT ob.object_id, ss.id, ss.sequence, 'present', ob.x, ob.y, ob.z, ob.id, "
                "ob.symbol FROM observation ob "
                "JOIN session ss ON ss.id = ob.session_id WHERE ss.map_id = :m AND ss.sequence > :first"
            ),
            {"m": map_id, "first": first},
        )
        s.execute(text("UPDATE map SET applied_sessions = :last WHERE id = :m"), {"m": map_id, "last": first + count})
        last = s.execute(
            text("SELECT id FROM session WHERE map_id = :m AND sequence = :last"), {"m": map_id, "last": first + count}
        ).scalar_one()
    return uuid.UUID(str(last))


def main(args: argparse.Namespace) -> None:
    rng = np.random.default_rng(args.seed)
    root = Path(tempfile.mkdtemp(prefix="react-storage-"))
    mib = 2**20
    try:
        with database.scratch_database(args.database_url, root / "db") as url:
            database.upgrade(url)
            engine = database.make_engine(url, pool_size=2)
            db = database.make_sessionmaker(engine)
            with db.begin() as s:
                model = maps.ensure_embedding_model(s, name="efficientnet-lite0", version="storage-bench", dim=args.dim)
                map_id = maps.ensure_map(s, name=MAP_NAME, visual_threshold=0.45, embedding_model_id=model.id).id
            ingestor = Ingestor(db, ViewEmbedder("efficientnet-lite0"), default_visual_threshold=0.45)
            sizes = [table_sizes(db)]
            payload = 0
            checkpoints: list[tuple[int, int, float]] = []
            early: tuple[float, float] | None = None
            t0 = time.perf_counter()
            last = uuid.UUID(int=0)
            for k in range(args.sessions):
                data = box_session(
                    f"pass-{k:04d}", args.objects, args.views, smooth_frames(args.frames, rng), rng, shift=0.2
                )
                if k == 1:
                    # The payload of one session as the store receives it: encoded frames, packed masks, vectors.
                    payload = sum(len(frame_record(f).image) for f in data.frames) + sum(
                        len(v.mask) + 4 * args.dim for r in observation_records(data) for v in r.views
                    )
                last = ingestor.store(data)
                # The same kinds every session: the map's 50 objects come back (and move), as a map's do.
                store_view_embeddings(db, last, model.id, args.dim, seed=k, kinds_seed=args.seed)
                ingestor.finish(last)
                if k == 0:
                    sizes.append(table_sizes(db))
                if k + 1 == args.early:
                    early = query_p99(db, map_id, last, rng)
                if (k + 1) in {1, 10, 100, args.sessions // 2, args.sessions} or (k + 1) % 250 == 0:
                    total = sum(table_sizes(db).values())
                    checkpoints.append((k + 1, total, time.perf_counter() - t0))
                    elapsed = time.perf_counter() - t0
                    print(f"  after {k + 1:>5} sessions: database {total / mib:8.1f} MiB, {elapsed:7.1f} s")
            with engine.connect().execution_options(isolation_level="AUTOCOMMIT") as connection:
                connection.execute(text("VACUUM ANALYZE"))
            final = table_sizes(db)
            with db() as s:
                map_objects = sum(queries.count_objects_by_label(s, map_id=map_id).values())
            queried_at = args.sessions
            if args.history_sessions > args.sessions:
                last = extend_history(db, map_id, args.history_sessions - args.sessions)
                queried_at = args.history_sessions
                with engine.connect().execution_options(isolation_level="AUTOCOMMIT") as connection:
                    connection.execute(text("VACUUM ANALYZE"))
            late = query_p99(db, map_id, last, rng)
            routes = route_p99(url, root / "state", map_id, db, 200)
            engine.dispose()
    finally:
        shutil.rmtree(root, ignore_errors=True)

    after_first = sizes[1]
    later = max(1, args.sessions - 1)
    growth = {t: (final.get(t, 0) - after_first.get(t, 0)) / later for t in final}
    print(
        f"{args.sessions} sessions of {args.objects} objects x {args.views} views on {args.frames} frames "
        f"320x240, dim {args.dim}; the map holds {map_objects} objects; bytes per session after the first, by table:"
    )
    for table, grew in sorted(growth.items(), key=lambda item: -item[1]):
        if grew > 0:
            print(f"  {table:<22} {grew / mib:8.3f} MiB")
    per_session = sum(growth.values())
    first = sum(after_first.values()) - sum(sizes[0].values())
    print(f"  {'total':<22} {per_session / mib:8.3f} MiB (the first session: {first / mib:.3f} MiB)")
    print(
        f"baseline, the payload of one session: {payload / mib:.3f} MiB; stored / payload {per_session / payload:.2f}x"
    )
    extended = f" ({queried_at - args.sessions} of them appended in SQL)" if queried_at > args.sessions else ""
    if early is not None:
        print(
            f"history p99 {late[0]:.2f} ms, as_of p99 {late[1]:.2f} ms after {queried_at} sessions{extended}; "
            f"baseline after {args.early}: {early[0]:.2f} ms, {early[1]:.2f} ms"
        )
    print(
        f"history route p99 {routes[0]:.2f} ms (median {routes[2]:.2f}) after {queried_at} sessions (the app "
        f"in-process); where-is route beside it p99 {routes[1]:.2f} ms (median {routes[3]:.2f})"
    )
    ok_bytes = per_session / mib <= GOAL_MB_PER_SESSION
    ok_query = max(late) <= GOAL_P99_MS
    ratio = "" if early is None else f" ({late[0] / early[0]:.1f}x, {late[1] / early[1]:.1f}x session {args.early}'s)"
    print(
        f"summary: storage {per_session / mib:.2f} MiB per session ({'meets' if ok_bytes else 'MISSES'} "
        f"<= {GOAL_MB_PER_SESSION:.0f} MB; {per_session / payload:.2f}x the payload), "
        f"{checkpoints[-1][1] / mib:.0f} MiB after {args.sessions} sessions; history p99 {late[0]:.1f} ms, "
        f"as_of p99 {late[1]:.1f} ms at session {queried_at}{ratio} "
        f"({'meets' if ok_query else 'MISSES'} <= {GOAL_P99_MS:.0f} ms); history route p99 {routes[0]:.1f} ms "
        f"({'meets' if routes[0] <= GOAL_P99_MS else 'MISSES'}; where-is route {routes[1]:.1f} ms)"
    )


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sessions", type=int, default=1000)
    parser.add_argument("--objects", type=int, default=50)
    parser.add_argument("--views", type=int, default=20, help="views per object")
    parser.add_argument("--frames", type=int, default=60, help="frames per session")
    parser.add_argument("--dim", type=int, default=1280)
    parser.add_argument(
        "--history-sessions",
        type=int,
        default=0,
        help="take the query figures after this many sessions, those beyond --sessions appended in SQL",
    )
    parser.add_argument("--early", type=int, default=10, help="session after which the query baseline is taken")
    parser.add_argument("--seed", type=int, default=11)
    parser.add_argument(
        "--database-url",
        default=None,
        help="a Postgres server with pgvector to run on, as a role that may create databases: the run uses a "
        "scratch database of its own there and drops it (default: an embedded server)",
    )
    main(parser.parse_args())

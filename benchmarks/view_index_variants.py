"""View index variants on the same data, in the same minutes: which index ``nearest_views`` should use.

Seeds ``--n`` views over ``--maps`` maps as ``benchmarks/vector_search.py`` does, then for each variant builds an
HNSW index, times ``--queries`` searches for the 10 nearest views of one map, and drops it again:

- ``shared`` (one index over every map, the map a filter, ``hnsw.iterative_scan = relaxed_order``) or ``map`` (a
  partial index of the asked map alone, ``WHERE embedding_dim = d AND map_id = ...``);
- what it holds: ``half`` (the whole half-precision vector), ``binary`` (``binary_quantize``, hamming),
  ``sub640`` (the first half of the dimensions);
- ``--candidates``: how many the index hands over, ranked again by the float32 query's exact distance.

Baseline in the same run: exact search (every view of the map compared). Reported per variant: build time, index
size and bytes per view of the map, p50 and p99 latency, recall@10 against the exact answer. The machine is
shared: compare variants of one run, and note the load average beside the figures.

Run: ``.venv/bin/python benchmarks/view_index_variants.py [--n 20000] [--queries 100]``
"""

from __future__ import annotations

import argparse
import os
import shutil
import tempfile
import time
import uuid
from pathlib import Path

import numpy as np
from sqlalchemy import text
from sqlalchemy.orm import Session, sessionmaker
from vector_search import query_vectors, seed

from graph_store import database

K = 10


def _index_sql(scope: str, holds: str, dim: int, map_id: uuid.UUID) -> tuple[str, str, str]:
    """(CREATE INDEX statement, ORDER BY expression with :q, WHERE of the candidates)."""
    where = f"embedding_dim = {dim}" + (f" AND map_id = '{map_id}'" if scope == "map" else "")
    if holds == "half":
        expr, ops, order = f"(embedding::halfvec({dim}))", "halfvec_l2_ops", f"embedding::halfvec({dim}) <-> :q"
    elif holds == "binary":
        expr, ops = f"(binary_quantize(embedding)::bit({dim}))", "bit_hamming_ops"
        order = f"binary_quantize(embedding)::bit({dim}) <~> binary_quantize(:q)"
    else:
        half = dim // 2
        expr, ops = f"(subvector(embedding, 1, {half})::halfvec({half}))", "halfvec_l2_ops"
        order = f"subvector(embedding, 1, {half})::halfvec({half}) <-> subvector(:q, 1, {half})"
    create = f"CREATE INDEX bench_variant ON view USING hnsw ({expr} {ops}) WHERE {where}"
    return create, order, where + f" AND map_id = '{map_id}'"


def _search(
    db: sessionmaker[Session], vectors: np.ndarray, order: str | None, where: str, candidates: int, dim: int
) -> tuple[list[float], list[list[int]]]:
    times, answers = [], []
    for vector in vectors:
        q = "[" + ",".join(f"{x:.6g}" for x in vector) + "]"
        with db.begin() as s:
            if order is None:
                s.execute(text("SET LOCAL enable_indexscan = off"))
                sql = (
                    f"SELECT id, embedding::vector({dim}) <-> CAST(:f AS vector) AS d FROM view WHERE {where} "
                    f"ORDER BY d LIMIT {K}"
                )
            else:
                s.execute(text(f"SET LOCAL hnsw.ef_search = {max(40, candidates)}"))
                s.execute(text("SET LOCAL hnsw.iterative_scan = relaxed_order"))
                s.execute(text("SET LOCAL enable_sort = off"))
                s.execute(text("SET LOCAL plan_cache_mode = force_custom_plan"))
                inner = order.replace(":q", f"CAST(:h AS halfvec({dim}))")
                sql = (
                    f"SELECT id, d FROM (SELECT id, embedding::vector({dim}) <-> CAST(:f AS vector) AS d FROM view "
                    f"WHERE {where} ORDER BY {inner} LIMIT {candidates}) c ORDER BY d, id LIMIT {K}"
                )
            t0 = time.perf_counter()
            rows = s.execute(text(sql), {"f": q, "h": q}).all()
            times.append(time.perf_counter() - t0)
        answers.append([(int(i), float(d)) for i, d in rows])
    return times, answers


def _quality(found: list[list[tuple[int, float]]], exact: list[list[tuple[int, float]]], mask: np.ndarray) -> str:
    """recall@10 and how much farther the answers are than the exact ones (mean of the 10th distance's excess)."""
    if not mask.any():
        return "none"
    recall = [len({i for i, _ in a} & {i for i, _ in b}) / K for a, b, m in zip(found, exact, mask, strict=True) if m]
    excess = [a[-1][1] / b[-1][1] - 1 for a, b, m in zip(found, exact, mask, strict=True) if m and a and b[-1][1] > 0]
    return f"recall {np.mean(recall):.3f}, 10th distance +{100 * np.mean(excess):.2f}% ({int(mask.sum())} queries)"


def _real_vectors(directory: Path, dim: int, scenes: str) -> np.ndarray:
    """Every view embedding of dimension ``dim`` in the embedding cache files (``*-views-v1.npz``) of the scene
    folders ``scenes`` (a glob) under ``directory``, in file and then view order: (m, dim)."""
    arrays = []
    for path in sorted(directory.glob(f"{scenes}/*-views-v1.npz")):
        with np.load(path) as data:
            arrays += [data[k] for k in sorted(data.files) if k.endswith("_emb") and data[k].shape[1:] == (dim,)]
    return np.concatenate(arrays).astype(np.float32)


def _store_real(db: sessionmaker[Session], vectors: np.ndarray) -> None:
    """Overwrite the seeded views' embeddings, in id order, by ``vectors`` (one per view)."""
    with db.begin() as s:
        ids = [int(i) for (i,) in s.execute(text("SELECT id FROM view ORDER BY id"))]
        rows = [{"id": i, "e": "[" + ",".join(f"{x:.5g}" for x in v) + "]"} for i, v in zip(ids, vectors, strict=True)]
        s.execute(text("UPDATE view SET embedding = CAST(:e AS halfvec) WHERE id = :id"), rows)


def main(args: argparse.Namespace) -> None:
    rng = np.random.default_rng(args.seed)
    real = None if args.real is None else _real_vectors(args.real, args.dim, args.real_scenes)
    held_out = np.zeros(0, dtype=np.int64)
    if real is not None:
        # Every view of the cache is stored but ``--queries`` of them, spread over the part that becomes the asked
        # map (the first, in id order), asked instead: their true neighbours are the other views of the same
        # object, as a new view of a known object would find.
        held_out = np.linspace(0, len(real) // args.maps - 1, args.queries).astype(np.int64)
        args.n = len(real) - len(held_out)
    root = Path(tempfile.mkdtemp(prefix="react-variants-"))
    rows = []
    try:
        with database.scratch_database(args.database_url, root / "db") as url:
            database.upgrade(url)
            engine = database.make_engine(url, pool_size=2)
            db = database.make_sessionmaker(engine)
            map_ids = seed(db, n=args.n, maps_count=args.maps, dim=args.dim, kinds=args.kinds, seed_value=args.seed)
            if real is not None:
                with db() as s:
                    seeded = int(s.execute(text("SELECT count(*) FROM view")).scalar_one())
                _store_real(db, np.delete(real, held_out, axis=0)[:seeded])
                args.n = seeded
            with engine.connect().execution_options(isolation_level="AUTOCOMMIT") as connection:
                connection.execute(text("VACUUM ANALYZE"))
            # The seeding may leave the service's own view indexes: this benchmark compares its own alone.
            with db.begin() as s:
                for (name,) in s.execute(
                    text("SELECT indexname FROM pg_indexes WHERE tablename = 'view' AND indexname LIKE 'ix_hnsw_%'")
                ).all():
                    s.execute(text(f'DROP INDEX "{name}"'))
            target = map_ids[0]
            with db() as s:
                map_views = int(s.execute(text("SELECT count(*) FROM view WHERE map_id = :m"), {"m": target}).scalar())
            # query_vectors draws its kinds first from a fresh generator: the same draw tells which ones the map holds.
            picks = np.random.default_rng(args.seed).integers(args.kinds, size=args.queries)
            vectors = query_vectors(db, args.queries, args.kinds, rng) if real is None else real[held_out]
            with db() as s:
                held = set(
                    s.execute(
                        text(
                            "SELECT DISTINCT (hashint8(o.id) & 2147483647) % :kinds FROM observation o "
                            'JOIN "session" x ON x.id = o.session_id WHERE x.map_id = :m'
                        ),
                        {"kinds": args.kinds, "m": target},
                    ).scalars()
                )
            known = np.array([int(k) in held for k in picks])
            base_where = f"embedding_dim = {args.dim} AND map_id = '{target}'"
            _search(db, vectors[:5], None, base_where, 0, args.dim)
            exact_times, exact = _search(db, vectors, None, base_where, 0, args.dim)
            for variant in args.variants:
                scope, holds = variant.split("-")
                create, order, where = _index_sql(scope, holds, args.dim, target)
                t0 = time.perf_counter()
                with db.begin() as s:
                    s.execute(text(f"SET LOCAL maintenance_work_mem = '{args.maintenance_work_mem}'"))
                    s.execute(text(create))
                build_s = time.perf_counter() - t0
                with db() as s:
                    size = int(s.execute(text("SELECT pg_relation_size('bench_variant')")).scalar_one())
                indexed = map_views if scope == "map" else args.n
                for candidates in args.candidates:
                    _search(db, vectors[:5], order, where, candidates, args.dim)
                    times, found = _search(db, vectors, order, where, candidates, args.dim)
                    recall = float(
                        np.mean(
                            [len({i for i, _ in a} & {i for i, _ in b}) / K for a, b in zip(found, exact, strict=True)]
                        )
                    )
                    rows.append((variant, candidates, build_s, size, size / indexed, times, recall))
                    print(
                        f"{variant:12s} candidates {candidates:4d}: build {build_s:6.1f} s, index {size / 2**20:6.1f} "
                        f"MiB ({size / indexed:5.0f} B/view), p50 {np.percentile(times, 50) * 1e3:6.1f} ms, "
                        f"p99 {np.percentile(times, 99) * 1e3:6.1f} ms, recall@10 {recall:.3f}",
                        flush=True,
                    )
                    if real is None:
                        print(
                            f"    queries of a kind the map holds: {_quality(found, exact, known)}; "
                            f"of a kind it does not: {_quality(found, exact, ~known)}",
                            flush=True,
                        )
                with db.begin() as s:
                    s.execute(text("DROP INDEX bench_variant"))
            engine.dispose()
    finally:
        shutil.rmtree(root, ignore_errors=True)
    e50, e99 = np.percentile(exact_times, 50) * 1e3, np.percentile(exact_times, 99) * 1e3
    print(f"baseline exact search over the map's {map_views:,} views: p50 {e50:.1f} ms, p99 {e99:.1f} ms")
    best = min((r for r in rows if r[6] >= 0.95), key=lambda r: np.percentile(r[5], 99), default=None)
    load = os.getloadavg()[0]
    if best is None:
        print(f"summary: no variant reached recall 0.95 (load {load:.1f})")
    else:
        p99 = np.percentile(best[5], 99) * 1e3
        print(
            f"summary: fastest variant at recall >= 0.95: {best[0]} with {best[1]} candidates, p99 {p99:.1f} ms "
            f"({e99 / p99:.1f}x faster than exact), recall {best[6]:.3f}, {best[4]:.0f} B/view (load {load:.1f})"
        )


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=20_000)
    parser.add_argument("--maps", type=int, default=5)
    parser.add_argument("--dim", type=int, default=1280)
    parser.add_argument("--kinds", type=int, default=500)
    parser.add_argument("--queries", type=int, default=100)
    parser.add_argument(
        "--variants",
        nargs="+",
        default=["map-binary", "map-sub640", "map-half", "shared-binary", "shared-half"],
    )
    parser.add_argument("--candidates", type=int, nargs="+", default=[40, 100, 200])
    parser.add_argument("--maintenance-work-mem", default="1GB")
    parser.add_argument("--seed", type=int, default=13)
    parser.add_argument(
        "--database-url",
        default=None,
        help="a Postgres server with pgvector to run on, as a role that may create databases: the run uses a "
        "scratch database of its own there and drops it (default: an embedded server)",
    )
    parser.add_argument(
        "--real",
        type=Path,
        help="a directory of embedding cache files (benchmarks/identity_accuracy.py --cache) "
        "whose view embeddings replace the generated ones; queries are held-out views of them",
    )
    parser.add_argument(
        "--real-scenes",
        default="identity_0[0-9][0-9]",
        help="scene folders to read (glob): by default the 20 tuning scenes, never the held-out ones",
    )
    main(parser.parse_args())

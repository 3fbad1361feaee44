"""Ingest throughput: a whole session from upload to change set, in views per second, against the model alone.

Two sessions of one place (``--objects`` objects x ``--views`` views on ``--frames`` 320x240 frames: real
PNGs, real box masks, as ``benchmarks/online_latency.py`` makes them, each view a real crop for the model)
go through ``Ingestor.ingest`` as ``react-sg ingest`` and the upload route run it: store frames, masks and
the graph in one transaction, embed every view with the default model, match against the map, apply the
change set. The first session builds the map and warms the process; the second is timed, whole and by
step (store, embed, match + apply). The model is loaded once per process, before either, and its load time
is reported on its own.

Baseline in the same run: the end-to-end rate of ``benchmarks/embedding_speed.py`` (the same embedder's
``embed_views`` on 320x240 frame + mask pairs: preprocessing and forward pass) on the second session's own
views, already decoded in memory. Goal: ingest >= 0.8x that rate.

The machine is shared and has 2 cores; expect noise.

Run: ``.venv/bin/python benchmarks/ingest_throughput.py [--objects 25] [--views 9] [--frames 54] [--threads 2]``
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
from sqlalchemy.orm import Session, sessionmaker

from graph_store import database, maps
from graph_store.embedded import EmbeddedPostgres
from lab.camera_sessions import MAP_NAME, box_session, smooth_frames
from matcher.embedding import DEFAULT_BACKBONE
from service.ingest import Ingestor
from service.views import ViewEmbedder

GOAL_RATIO = 0.8


def timed_ingest(ingestor: Ingestor, db: sessionmaker[Session], data: object) -> tuple[float, float, float, float]:
    """Seconds of (whole, store, embed, match + apply) for one session, step by step as ``ingest`` runs them."""
    t0 = time.perf_counter()
    session_id = ingestor.store(data)  # type: ignore[arg-type]
    t1 = time.perf_counter()
    ingestor.embed(session_id)
    t2 = time.perf_counter()
    ingestor.finish(session_id)
    t3 = time.perf_counter()
    return t3 - t0, t1 - t0, t2 - t1, t3 - t2


def main(args: argparse.Namespace) -> None:
    rng = np.random.default_rng(args.seed)
    root = Path(tempfile.mkdtemp(prefix="react-ingest-"))
    try:
        with EmbeddedPostgres(root / "db", delete_on_stop=True) as server:
            database.upgrade(server.url)
            engine = database.make_engine(server.url, pool_size=2)
            db = database.make_sessionmaker(engine)
            embedder = ViewEmbedder(DEFAULT_BACKBONE, num_threads=args.threads)
            t0 = time.perf_counter()
            model = embedder.embedder()
            load_s = time.perf_counter() - t0
            with db.begin() as s:
                info = embedder.register(s)
                maps.ensure_map(s, name=MAP_NAME, visual_threshold=0.45, embedding_model_id=info.id)
            ingestor = Ingestor(db, embedder, default_visual_threshold=0.45)
            frames = smooth_frames(args.frames, rng)
            first = box_session("pass-0", args.objects, args.views, frames, rng, shift=0.0)
            ingestor.ingest(first)
            second = box_session("pass-1", args.objects, args.views, smooth_frames(args.frames, rng), rng, shift=0.2)
            whole, store, embed, apply = timed_ingest(ingestor, db, second)
            engine.dispose()
    finally:
        shutil.rmtree(root, ignore_errors=True)

    rgb_of = {f.id: f.rgb for f in second.frames}
    views = [(rgb_of[v.frame_id], v.mask) for node in second.objects for v in node.views]
    model.embed_views(views[:16])
    passes = []
    for _ in range(3):
        t0 = time.perf_counter()
        model.embed_views(views)
        passes.append(len(views) / (time.perf_counter() - t0))
    e2e = max(passes)
    rate = len(views) / whole
    print(
        f"session: {args.objects} objects, {len(views)} views on {args.frames} frames 320x240; model "
        f"{DEFAULT_BACKBONE} loaded once in {load_s:.1f} s; torch threads {args.threads}"
    )
    print(
        f"ingest, upload to change set: {whole:.2f} s = store {store:.2f} s + embed {embed:.2f} s + match and "
        f"apply {apply:.2f} s: {rate:.1f} views/s (embedding step alone {len(views) / embed:.1f} views/s)"
    )
    # Every pass, not only the best: on this machine one pass of the same views right after another runs up to
    # half again as fast, and the ingest's embedding step is one pass.
    print(
        f"baseline, the embedder end to end on the same views in memory: {e2e:.1f} crops/s, the best of passes "
        f"at {', '.join(f'{r:.1f}' for r in passes)} crops/s"
    )
    verdict = "meets" if rate >= GOAL_RATIO * e2e else "MISSES"
    print(
        f"summary: ingest {rate:.1f} views/s, {rate / e2e:.2f}x the embedder's end-to-end {e2e:.1f} crops/s "
        f"({verdict} >= {GOAL_RATIO}x)"
    )


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--objects", type=int, default=25)
    parser.add_argument("--views", type=int, default=9, help="views per object")
    parser.add_argument("--frames", type=int, default=54)
    parser.add_argument("--threads", type=int, default=2, help="torch threads, as embedding_speed.py's default")
    parser.add_argument("--seed", type=int, default=17)
    main(parser.parse_args())

"""Ingest throughput: a whole session from upload to change set, in views per second, against the model alone.

Sessions of one place (``--objects`` objects x ``--views`` views on ``--frames`` 320x240 frames: real PNGs,
real box masks, as ``benchmarks/online_latency.py`` makes them, each view a real crop for the model), each
written as a session dump of PNG files before its clock starts (what a robot hands over), go through the steps
``react-sg ingest`` and the upload route run: read the dump (every PNG decoded), store frames, masks and the
graph in one transaction (the frames as the files they were read from), embed every view with the default model
(from the frames just decoded), match against the map, apply the change set. The first session builds the map
and warms the process; each of ``--rounds`` more is timed, whole and by step (read, store, embed, match +
apply). The model is loaded once per process, before all of them, and its load time is reported on its own.

Baseline in the same run: the end-to-end rate of ``benchmarks/embedding_speed.py`` (the same embedder
instance's ``embed_views`` on 320x240 frame + mask pairs: preprocessing and forward pass) on each timed
session's own views, already decoded in memory: one pass per round, right before or right after that round's
ingest, the order alternating, so that load coming and going on this shared machine hits both alike. Goal:
the best ingest >= 0.8x the best baseline pass; the median of the rounds' own ratios is printed beside it.

The machine is shared and has 2 cores; expect noise.

Run: ``.venv/bin/python benchmarks/ingest_throughput.py [--objects 25] [--views 9] [--frames 54] [--threads 2]
[--rounds 3]``
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from graph_store import database, maps
from lab.camera_sessions import MAP_NAME, box_session, smooth_frames
from matcher.embedding import DEFAULT_BACKBONE
from react_sg_client.dump import read_dump, write_dump
from react_sg_client.session import SessionData
from service.convert import frame_pixels
from service.ingest import Ingestor
from service.views import ViewEmbedder

GOAL_RATIO = 0.8


def timed_ingest(ingestor: Ingestor, dump: Path) -> tuple[float, float, float, float, float]:
    """Seconds of (whole, read, store, embed, match + apply) for one session dump, step by step as ``react-sg
    ingest`` runs them: the dump read (its PNGs decoded, as the upload route's reader does), then stored (the
    frames as the PNG files they were read from), its views embedded from the frames just decoded, matched and
    applied."""
    t0 = time.perf_counter()
    data = read_dump(dump)
    t1 = time.perf_counter()
    session_id = ingestor.store(data)
    t2 = time.perf_counter()
    ingestor.embed(session_id, frames=frame_pixels(data))
    t3 = time.perf_counter()
    ingestor.finish(session_id)
    t4 = time.perf_counter()
    return t4 - t0, t1 - t0, t2 - t1, t3 - t2, t4 - t3


def session_views(data: SessionData) -> list[tuple[np.ndarray, np.ndarray]]:
    """Every view of the session as the embedder takes it: (frame pixels, mask), decoded, in memory."""
    rgb_of = {f.id: f.rgb for f in data.frames}
    return [(rgb_of[v.frame_id], v.mask) for node in data.objects for v in node.views]


def main(args: argparse.Namespace) -> None:
    rng = np.random.default_rng(args.seed)
    root = Path(tempfile.mkdtemp(prefix="react-ingest-"))
    # Per round: (whole, read, store, embed, match + apply) of the ingest, and the baseline's crops/s.
    rounds: list[tuple[tuple[float, float, float, float, float], float]] = []
    try:
        with database.scratch_database(args.database_url, root / "db") as url:
            database.upgrade(url)
            engine = database.make_engine(url, pool_size=2)
            db = database.make_sessionmaker(engine)
            embedder = ViewEmbedder(DEFAULT_BACKBONE, num_threads=args.threads)
            t0 = time.perf_counter()
            model = embedder.embedder()
            load_s = time.perf_counter() - t0
            with db.begin() as s:
                info = embedder.register(s)
                maps.ensure_map(s, name=MAP_NAME, visual_threshold=0.45, embedding_model_id=info.id)
            ingestor = Ingestor(db, embedder, default_visual_threshold=0.45)
            # The first session builds the map and warms the process (the model, the pool, the statements).
            first = box_session("pass-0", args.objects, args.views, smooth_frames(args.frames, rng), rng, shift=0.0)
            ingestor.ingest(first)
            model.embed_views(session_views(first)[:16])
            for r in range(args.rounds):
                data = box_session(
                    f"pass-{r + 1}", args.objects, args.views, smooth_frames(args.frames, rng), rng, shift=0.2
                )
                views = session_views(data)
                # What the robot hands over: a dump of PNG files, written before the clock starts.
                dump = write_dump(data, root / "dumps" / data.session_id)
                # The same model instance, the same views, one right after the other, the order alternating by
                # round: load that comes and goes on this shared machine hits both sides alike.
                if r % 2:
                    t0 = time.perf_counter()
                    model.embed_views(views)
                    baseline = len(views) / (time.perf_counter() - t0)
                    steps = timed_ingest(ingestor, dump)
                else:
                    steps = timed_ingest(ingestor, dump)
                    t0 = time.perf_counter()
                    model.embed_views(views)
                    baseline = len(views) / (time.perf_counter() - t0)
                rounds.append((steps, baseline))
            engine.dispose()
    finally:
        shutil.rmtree(root, ignore_errors=True)

    n_views = args.objects * args.views
    rates = [n_views / steps[0] for steps, _ in rounds]
    baselines = [baseline for _, baseline in rounds]
    print(
        f"session: {args.objects} objects, {n_views} views on {args.frames} frames 320x240; model "
        f"{DEFAULT_BACKBONE} loaded once in {load_s:.1f} s; torch threads {args.threads}; {args.rounds} rounds, "
        "each an ingest and a baseline pass of the same views, alternating which goes first"
    )
    for r, ((whole, read, store, embed, apply), baseline) in enumerate(rounds):
        print(
            f"round {r + 1}: ingest {whole:.2f} s = read {read:.2f} s + store {store:.2f} s + embed {embed:.2f} s "
            f"+ match and apply "
            f"{apply:.2f} s: {n_views / whole:.1f} views/s (embedding step alone {n_views / embed:.1f}); "
            f"baseline {baseline:.1f} crops/s; {n_views / whole / baseline:.2f}x"
        )
    best, best_base = max(rates), max(baselines)
    paired = statistics.median(rate / base for rate, base in zip(rates, baselines, strict=True))
    print(
        f"baseline, the embedder end to end on the same views in memory: best {best_base:.1f} crops/s of passes at "
        f"{', '.join(f'{b:.1f}' for b in baselines)}"
    )
    verdict = "meets" if best >= GOAL_RATIO * best_base else "MISSES"
    print(
        f"summary: ingest {best:.1f} views/s at best, {best / best_base:.2f}x the embedder's best {best_base:.1f} "
        f"crops/s ({verdict} >= {GOAL_RATIO}x); median of the rounds' own ratios {paired:.2f}x"
    )


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--objects", type=int, default=25)
    parser.add_argument("--views", type=int, default=9, help="views per object")
    parser.add_argument("--frames", type=int, default=54)
    parser.add_argument("--threads", type=int, default=2, help="torch threads, as embedding_speed.py's default")
    parser.add_argument("--rounds", type=int, default=3, help="timed sessions, each beside one baseline pass")
    parser.add_argument("--seed", type=int, default=17)
    parser.add_argument(
        "--database-url",
        default=None,
        help="a Postgres server with pgvector to run on, as a role that may create databases: the run uses a "
        "scratch database of its own there and drops it (default: an embedded server)",
    )
    main(parser.parse_args())

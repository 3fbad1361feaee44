"""Online latency: from an object-layer snapshot of an open session to its provisional change set.

A robot streaming a session resends its object layer as it grows; each snapshot is stored
(``Ingestor.replace_layers``: unchanged views keep their rows and embeddings) and answered with a provisional
change set (``Ingestor.provisional``: embed what is pending, then match against the map). This times that
cycle for a ``--objects``-object session whose views are all embedded already, against a map built by an
earlier session of the same place, in an embedded PostgreSQL in a temp dir.

Views carry synthetic embeddings stored under a registered model (objects of one kind share a mean, views
scatter around their object), so no network runs and the cycle does exactly what it does with cached
embeddings; frames are real 320x240 PNGs and masks real bit-packed boxes. Each cycle moves a few objects, as a
growing snapshot does. The baseline, measured in the same run, is the matcher alone (``match_session``) on the
same observations, view embeddings and map state, already in memory, with the parameters the service matches
the session with (its matching settings and the map's γ, so viewpoint whitening included, its fit remembered
between calls as it is between snapshots). Issue 17's goal is the cycle at most 5x that baseline; DESIGN.md's
is 150 ms. Both the cycle and the baseline run with one BLAS thread, as the service sets for its whole process
(service/resources.py); the matcher is also timed with NumPy's default threads and with every cue off.

The machine is shared and has 2 cores; expect noise.

Run: ``.venv/bin/python benchmarks/online_latency.py [--objects 50] [--views 20] [--cycles 40]``
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import gc
import shutil
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
from threadpoolctl import ThreadpoolController, threadpool_limits  # type: ignore[import-untyped]

from graph_store import changes, database, maps, sessions
from graph_store.records import ObservationRecord
from lab.camera_sessions import MAP_NAME, box_session, smooth_frames, store_view_embeddings
from matcher import MatchParameters, match_session
from service.convert import frame_record, matcher_observations, observation_records
from service.ingest import Ingestor
from service.matching import parameters_for
from service.settings import Settings
from service.views import ViewEmbedder

GOAL_MS = 150.0
#: Issue 17: snapshot -> provisional at most this many times the matcher alone, on the same run.
GOAL_RATIO = 5.0


def main(args: argparse.Namespace) -> None:
    rng = np.random.default_rng(args.seed)
    root = Path(tempfile.mkdtemp(prefix="react-online-"))
    try:
        with database.scratch_database(args.database_url, root / "db") as url:
            database.upgrade(url)
            engine = database.make_engine(url, pool_size=2)
            db = database.make_sessionmaker(engine)
            # A model row of this process's name: the embedder is never asked to run, since no view is pending.
            with db.begin() as s:
                model = maps.ensure_embedding_model(s, name="efficientnet-lite0", version="online-bench", dim=args.dim)
                maps.ensure_map(s, name=MAP_NAME, visual_threshold=0.45, embedding_model_id=model.id)
            # The service's matching settings, as `react-sg serve` passes them (whitening reads the session's views).
            matching = Settings().matching.parameters()
            ingestor = Ingestor(
                db, ViewEmbedder("efficientnet-lite0"), default_visual_threshold=0.45, matching=matching
            )
            # As the service does for its whole process (service/resources.py).
            threadpool_limits(limits=1, user_api="blas")

            frames = smooth_frames(args.frames, rng)
            first = box_session("pass-0", args.objects, args.views, frames, rng, shift=0.0)
            first_id = ingestor.store(first)
            store_view_embeddings(db, first_id, model.id, args.dim, seed=1)
            ingestor.finish(first_id)

            second = box_session("pass-1", args.objects, args.views, frames, rng, shift=0.3)
            info = ingestor.open_session(map_name=MAP_NAME, robot="robot-0", external_id="pass-1")
            ingestor.add_frames(info.id, [frame_record(f) for f in second.frames])
            layer = observation_records(second)
            ingestor.replace_layers(info.id, layer)
            store_view_embeddings(db, info.id, model.id, args.dim, seed=1)
            ingestor.provisional(info.id)  # node embeddings from the cached views

            def snapshot(cycle: int) -> list[ObservationRecord]:
                moved = rng.choice(len(layer), size=3, replace=False)
                return [
                    dataclasses.replace(r, position=(r.position[0] + 0.05 * cycle, r.position[1], r.position[2]))
                    if i in moved
                    else r
                    for i, r in enumerate(layer)
                ]

            # The service takes what start-up left (torch, the app, SQLAlchemy) out of the collector's view
            # (service/app.py); without that, a full collection walks it all and adds ~90 ms to one cycle in ten.
            gc.collect()
            gc.freeze()
            stored, provisional, total = [], [], []
            for cycle in range(args.cycles + 3):
                observations = snapshot(cycle)
                t0 = time.perf_counter()
                ingestor.replace_layers(info.id, observations)
                t1 = time.perf_counter()
                change_set = ingestor.provisional(info.id)
                t2 = time.perf_counter()
                if cycle >= 3:  # the first cycles warm caches and the connection pool
                    stored.append(t1 - t0)
                    provisional.append(t2 - t1)
                    total.append(t2 - t0)

            with db.begin() as s:
                graph = sessions.get_session_graph(s, session_id=info.id, with_views=False)
                views = sessions.list_view_embeddings(s, session_id=info.id)
                state = changes.get_map_state(s, map_id=info.map_id)
                params = parameters_for(s, info.id, matching)
            observations_m = matcher_observations(graph.observations, views)
            cues_off = MatchParameters(visual_threshold=params.visual_threshold)
            alone = match_session(observations_m, state, params)
            if (alone.matched, alone.absent, alone.new, alone.visual_scale) != (
                change_set.matched,
                change_set.absent,
                change_set.new,
                change_set.visual_scale,
            ):
                raise SystemExit("the matcher alone does not give the service's provisional change set")
            # The matcher alone: the baseline with the BLAS threads the service runs it with, then NumPy's
            # default, then every cue off; interleaved so that all see the same machine.
            controller = ThreadpoolController()
            matcher_alone: list[float] = []
            matcher_default_blas: list[float] = []
            matcher_cues_off: list[float] = []
            for _ in range(args.cycles):
                for limit, p, out in (
                    (1, params, matcher_alone),
                    (None, params, matcher_default_blas),
                    (1, cues_off, matcher_cues_off),
                ):
                    with controller.limit(limits=limit, user_api="blas") if limit else contextlib.nullcontext():
                        t0 = time.perf_counter()
                        match_session(observations_m, state, p)
                        out.append(time.perf_counter() - t0)
            engine.dispose()
    finally:
        shutil.rmtree(root, ignore_errors=True)

    def ms(values: list[float], q: float) -> float:
        return float(np.percentile(values, q)) * 1e3

    views_stored = sum(len(r.views) for r in layer)
    print(
        f"session: {args.objects} objects, {views_stored} views (all embedded, dim {args.dim}), map of "
        f"{len(state.objects)} objects; last change set: {len(change_set.matched)} matched, "
        f"{len(change_set.absent)} absent, {len(change_set.new)} new"
    )
    print(f"store snapshot (replace_layers):    median {ms(stored, 50):7.1f} ms  p95 {ms(stored, 95):7.1f} ms")
    print(
        f"provisional change set:             median {ms(provisional, 50):7.1f} ms  p95 {ms(provisional, 95):7.1f} ms"
    )
    print(f"snapshot -> provisional, total:     median {ms(total, 50):7.1f} ms  p95 {ms(total, 95):7.1f} ms")
    whitened = "whitening on" if change_set.visual_scale is not None else "whitening did not run"
    print(
        f"baseline, matcher alone, service settings ({whitened}), 1 BLAS thread: "
        f"median {ms(matcher_alone, 50):7.1f} ms  p95 {ms(matcher_alone, 95):7.1f} ms"
    )
    print(
        f"matcher alone, service settings, default BLAS threads: median {ms(matcher_default_blas, 50):7.1f} ms  "
        f"p95 {ms(matcher_default_blas, 95):7.1f} ms"
    )
    print(
        f"matcher alone, every cue off, 1 BLAS thread:           median {ms(matcher_cues_off, 50):7.1f} ms  "
        f"p95 {ms(matcher_cues_off, 95):7.1f} ms"
    )
    ratio = statistics.median(total) / statistics.median(matcher_alone)
    verdict = "meets" if ms(total, 95) <= GOAL_MS else "MISSES"
    ratio_verdict = "meets" if ratio <= GOAL_RATIO else "MISSES"
    print(
        f"summary: online snapshot -> provisional, {args.objects} objects x {args.views} views cached: "
        f"median {ms(total, 50):.0f} ms, p95 {ms(total, 95):.0f} ms (p95 {verdict} <= {GOAL_MS:.0f} ms); "
        f"median {ratio:.1f}x the matcher alone with the service's settings ({ms(matcher_alone, 50):.1f} ms; "
        f"{ratio_verdict} <= {GOAL_RATIO:.0f}x)"
    )


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--objects", type=int, default=50)
    parser.add_argument("--views", type=int, default=20, help="views per object")
    parser.add_argument("--frames", type=int, default=60)
    parser.add_argument("--cycles", type=int, default=40, help="timed snapshot -> provisional cycles")
    parser.add_argument("--dim", type=int, default=1280)
    parser.add_argument("--seed", type=int, default=5)
    parser.add_argument(
        "--database-url",
        default=None,
        help="a Postgres server with pgvector to run on, as a role that may create databases: the run uses a "
        "scratch database of its own there and drops it (default: an embedded server)",
    )
    main(parser.parse_args())

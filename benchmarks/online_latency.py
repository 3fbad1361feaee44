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
same observations and map state, already in memory.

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
import uuid
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
from sqlalchemy.orm import Session, sessionmaker
from threadpoolctl import ThreadpoolController

from graph_store import changes, database, maps, sessions
from graph_store.embedded import EmbeddedPostgres
from graph_store.records import ObservationRecord
from matcher import MatchParameters, match_session
from react_sg_client.session import CameraIntrinsics, Frame, ObjectNode, SessionData, View
from service.convert import frame_record, matcher_observations, observation_records
from service.ingest import Ingestor
from service.views import ViewEmbedder

MAP_NAME = "online-bench"
WIDTH, HEIGHT = 320, 240
GOAL_MS = 150.0


def _frames(count: int, rng: np.random.Generator) -> tuple[Frame, ...]:
    intrinsics = CameraIntrinsics(width=WIDTH, height=HEIGHT, fx=250.0, fy=250.0, cx=WIDTH / 2, cy=HEIGHT / 2)
    # Smooth images (a gradient plus noise) compress like camera frames, not like pure noise.
    base = np.linspace(0, 200, WIDTH, dtype=np.float64)[None, :, None] + np.zeros((HEIGHT, 1, 3))
    return tuple(
        Frame(
            id=i,
            rgb=np.clip(base + rng.normal(0, 8, (HEIGHT, WIDTH, 3)), 0, 255).astype(np.uint8),
            world_T_camera=np.eye(4),
            intrinsics=intrinsics,
            stamp=float(i),
        )
        for i in range(count)
    )


def _session(
    external_id: str, objects: int, views: int, frames: tuple[Frame, ...], rng: np.random.Generator, shift: float
) -> SessionData:
    """``objects`` objects (symbols O(0).. with fixed classes), each with ``views`` box masks on random frames."""
    nodes = []
    for k in range(objects):
        masks = []
        for f in sorted(rng.choice(len(frames), size=min(views, len(frames)), replace=False).tolist()):
            mask = np.zeros((HEIGHT, WIDTH), dtype=np.bool_)
            x0, y0 = int(rng.integers(0, WIDTH - 60)), int(rng.integers(0, HEIGHT - 60))
            mask[y0 : y0 + int(rng.integers(20, 60)), x0 : x0 + int(rng.integers(20, 60))] = True
            masks.append(View(frame_id=f, mask=mask))
        position = np.array([(k % 10) * 1.5, (k // 10) * 1.5, 0.4]) + rng.normal(0, shift, 3) * (1, 1, 0)
        nodes.append(ObjectNode(symbol=f"O({k})", semantic_label=f"class-{k % 8}", position=position, views=masks))
    return SessionData(
        map_name=MAP_NAME,
        robot="robot-0",
        session_id=external_id,
        started_at=datetime(2025, 1, 1, tzinfo=UTC),
        frames=frames,
        objects=tuple(nodes),
    )


def _embed_views(
    db: sessionmaker[Session], session_id: uuid.UUID, model_id: int, dim: int, seed: int, kinds_seed: int | None = None
) -> int:
    """Store synthetic embeddings for every pending view of the session: what a model run would have cached.

    The 8 kinds' centres come from ``kinds_seed`` when given (so that sessions seeded differently show the same
    objects), else from ``seed`` with the views' noise.
    """
    rng = np.random.default_rng(seed)
    kinds = (rng if kinds_seed is None else np.random.default_rng(kinds_seed)).normal(size=(8, dim))
    with db.begin() as s:
        pending = sessions.list_views_to_embed(s, session_id=session_id, model_id=model_id)
        vectors = {}
        for view in pending:
            k = int(view.observation_symbol[2:-1])
            # Objects of one class look alike; every fifth one differs more (another design of the same class).
            vector = kinds[k % 8] + rng.normal(0, 0.05, dim) + (0 if k % 5 else rng.normal(0, 0.2, dim))
            vectors[view.view_id] = (vector / np.linalg.norm(vector)).astype(np.float32)
        sessions.set_view_embeddings(s, model_id=model_id, embeddings=vectors)
    return len(vectors)


def main(args: argparse.Namespace) -> None:
    rng = np.random.default_rng(args.seed)
    root = Path(tempfile.mkdtemp(prefix="react-online-"))
    try:
        with EmbeddedPostgres(root / "db", delete_on_stop=True) as server:
            database.upgrade(server.url)
            engine = database.make_engine(server.url, pool_size=2)
            db = database.make_sessionmaker(engine)
            # A model row of this process's name: the embedder is never asked to run, since no view is pending.
            with db.begin() as s:
                model = maps.ensure_embedding_model(s, name="efficientnet-lite0", version="online-bench", dim=args.dim)
                maps.ensure_map(s, name=MAP_NAME, visual_threshold=0.45, embedding_model_id=model.id)
            ingestor = Ingestor(db, ViewEmbedder("efficientnet-lite0"), default_visual_threshold=0.45)

            frames = _frames(args.frames, rng)
            first = _session("pass-0", args.objects, args.views, frames, rng, shift=0.0)
            first_id = ingestor.store(first)
            _embed_views(db, first_id, model.id, args.dim, seed=1)
            ingestor.finish(first_id)

            second = _session("pass-1", args.objects, args.views, frames, rng, shift=0.3)
            info = ingestor.open_session(map_name=MAP_NAME, robot="robot-0", external_id="pass-1")
            ingestor.add_frames(info.id, [frame_record(f) for f in second.frames])
            layer = observation_records(second)
            ingestor.replace_layers(info.id, layer)
            _embed_views(db, info.id, model.id, args.dim, seed=1)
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
                graph = sessions.get_session_graph(s, session_id=info.id)
                state = changes.get_map_state(s, map_id=info.map_id)
            observations_m = matcher_observations(graph.observations)
            params = MatchParameters(visual_threshold=0.45)
            # The matcher alone, with the BLAS threads the service runs it with and with NumPy's default,
            # interleaved so that both see the same machine.
            controller = ThreadpoolController()
            matcher_alone, matcher_default_blas = [], []
            for _ in range(args.cycles):
                for limit, out in ((1, matcher_alone), (None, matcher_default_blas)):
                    with controller.limit(limits=limit, user_api="blas") if limit else contextlib.nullcontext():
                        t0 = time.perf_counter()
                        match_session(observations_m, state, params)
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
    print(
        f"baseline, matcher alone, 1 BLAS thread: median {ms(matcher_alone, 50):7.1f} ms  "
        f"p95 {ms(matcher_alone, 95):7.1f} ms"
    )
    print(
        f"matcher alone, default BLAS threads: median {ms(matcher_default_blas, 50):7.1f} ms  "
        f"p95 {ms(matcher_default_blas, 95):7.1f} ms"
    )
    verdict = "meets" if ms(total, 95) <= GOAL_MS else "MISSES"
    print(
        f"summary: online snapshot -> provisional, {args.objects} objects x {args.views} views cached: "
        f"median {ms(total, 50):.0f} ms, p95 {ms(total, 95):.0f} ms (p95 {verdict} <= {GOAL_MS:.0f} ms); "
        f"{statistics.median(total) / statistics.median(matcher_alone):.0f}x the matcher alone "
        f"({ms(matcher_alone, 50):.1f} ms)"
    )


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--objects", type=int, default=50)
    parser.add_argument("--views", type=int, default=20, help="views per object")
    parser.add_argument("--frames", type=int, default=60)
    parser.add_argument("--cycles", type=int, default=40, help="timed snapshot -> provisional cycles")
    parser.add_argument("--dim", type=int, default=1280)
    parser.add_argument("--seed", type=int, default=5)
    main(parser.parse_args())

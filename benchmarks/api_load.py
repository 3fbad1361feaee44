""" "Where is X" under load: 100,000 objects over 100 sessions stored, 200 requests/s against the real service.

Seeds an embedded PostgreSQL (in a temp dir) directly with the graph store's ORM models, in bulk: one map,
four robots, ``--sessions`` applied sessions that each add ``objects / sessions`` new objects and see as many
earlier ones again (a tenth of those moved to another place). Every sighting is an observation row and a
position-history row, every session has its rooms, places and edges (object -> place -> room), so "where is"
does the same work as on a real map; objects carry ``--dim`` embeddings (the default model's 1,280). Not
seeded, because "where is" never reads them: views and frames, observation embeddings, audit decisions, the
history rows of absent / unobserved verdicts, and the HNSW indexes (building them would dominate the run).

Then it starts ``react-sg serve`` (auth off, zenoh off) on loopback and drives
``GET /maps/{map}/objects/{id}`` for random objects from an open-loop schedule: request i is due at
``t0 + i / rate`` whatever happened before, latency is measured from that due time (so it includes any
queueing in the client), and at most ``--concurrency`` requests are in flight. The baseline, measured in the
same run, is the same query issued directly through the graph store in this process (the repository call
the route makes, one statement), one after the other; the floor is the same open loop against a do-nothing
HTTP server in its own process, which shows what the load generator and the machine add by themselves.

The machine is shared and has 2 cores, which the load generator, the service and PostgreSQL split. A 1 ms
sleeper in its own process runs beside the measured load and reports how late it woke: when other work on
the machine delays even it by more than the goal, the tail measured is the machine's as much as the
service's, and the summary says so.

Run: ``.venv/bin/python benchmarks/api_load.py [--objects 100000] [--sessions 100] [--rate 200] [--seconds 30]``
"""

from __future__ import annotations

import argparse
import asyncio
import gc
import os
import shutil
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
import uuid
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import httpx
import numpy as np
from sqlalchemy import insert, text
from sqlalchemy.orm import Session, sessionmaker

from graph_store import database, maps, queries
from graph_store.models import (
    HNSW_INDEX_PREFIX,
    ChangeSetRow,
    Cluster,
    MapObjectRow,
    MappingSession,
    ObjectStateDb,
    Observation,
    PositionHistory,
    SceneEdge,
    SceneNode,
    SessionStatus,
)

MAP_NAME = "bench-building"
LABELS = tuple(f"class-{i:02d}" for i in range(40))
ROOMS = 12
PLACES_PER_ROOM = 8
ROBOTS = 4
GOAL_P99_MS = 20.0


@dataclass(frozen=True)
class Seeded:
    """What the load generator needs to know about the seeded map."""

    object_ids: list[uuid.UUID]
    rows: int
    seconds: float


def _insert(db: Session, model: Any, rows: list[dict[str, Any]], batch: int = 5000) -> int:
    for start in range(0, len(rows), batch):
        db.execute(insert(model), rows[start : start + batch])
    return len(rows)


def seed(db: sessionmaker[Session], *, objects: int, session_count: int, dim: int, rng: np.random.Generator) -> Seeded:
    """Fill a migrated, empty database with one map of ``objects`` objects over ``session_count`` sessions."""
    t0 = time.perf_counter()
    per_session = max(1, objects // session_count)
    places = ROOMS * PLACES_PER_ROOM
    place_xy = np.stack(
        [np.repeat(np.arange(ROOMS) * 8.0, PLACES_PER_ROOM), np.tile(np.arange(PLACES_PER_ROOM) * 1.0, ROOMS)], 1
    ) + rng.uniform(0, 0.5, (places, 2))
    start = datetime(2025, 1, 1, tzinfo=UTC)
    rows = 0
    with db.begin() as s:
        model = maps.ensure_embedding_model(s, name="efficientnet-lite0", version="api-load-bench", dim=dim)
        # Building HNSW indexes over 100,000 vectors would dominate the run, and "where is" never uses them.
        for name in s.scalars(
            text("SELECT indexname FROM pg_indexes WHERE indexname LIKE :p"), {"p": HNSW_INDEX_PREFIX + "%"}
        ).all():
            s.execute(text(f'DROP INDEX "{name}"'))
        map_id = maps.ensure_map(s, name=MAP_NAME, visual_threshold=0.45, embedding_model_id=model.id).id
        robot_ids = [maps.ensure_robot(s, name=f"robot-{r}") for r in range(ROBOTS)]
        session_ids = [uuid.uuid4() for _ in range(session_count)]
        rows += _insert(
            s,
            MappingSession,
            [
                {
                    "id": sid,
                    "map_id": map_id,
                    "robot_id": robot_ids[i % ROBOTS],
                    "external_id": f"pass-{i:03d}",
                    "status": SessionStatus.APPLIED,
                    "started_at": start + timedelta(hours=i),
                    "ended_at": start + timedelta(hours=i, minutes=40),
                    "applied_at": start + timedelta(hours=i, minutes=41),
                    "sequence": i + 1,
                    "parameters": {},
                }
                for i, sid in enumerate(session_ids)
            ],
        )
        cluster_ids = [uuid.uuid4() for _ in LABELS]
        rows += _insert(
            s,
            Cluster,
            [
                {"id": cid, "map_id": map_id, "semantic_label": label, "view_count": 1, "updated_session_id": None}
                for cid, label in zip(cluster_ids, LABELS, strict=True)
            ],
        )
        nodes, edges = [], []
        for sid in session_ids:
            for r in range(ROOMS):
                nodes.append(_node(sid, 4, f"R({r})", f"room-{r}", (r * 8.0 + 3.5, 3.5, 0.0)))
            for p in range(places):
                nodes.append(_node(sid, 3, f"P({p})", None, (place_xy[p, 0], place_xy[p, 1], 0.0)))
                edges.append({"session_id": sid, "source": f"P({p})", "target": f"R({p // PLACES_PER_ROOM})"})
        rows += _insert(s, SceneNode, nodes)

        object_ids = [uuid.uuid4() for _ in range(per_session * session_count)]
        label_of = rng.integers(len(LABELS), size=len(object_ids))
        place_of = rng.integers(places, size=len(object_ids))
        first_seen = np.repeat(np.arange(session_count), per_session)
        last_seen = first_seen.copy()
        position = np.zeros((len(object_ids), 3))
        observations, history = [], []
        next_obs_id = 1
        for i, sid in enumerate(session_ids):
            new = np.arange(i * per_session, (i + 1) * per_session)
            again = rng.choice(i * per_session, size=min(per_session, i * per_session), replace=False) if i else []
            moved = set(rng.choice(again, size=len(again) // 10, replace=False).tolist()) if len(again) else set()
            for k in (*new.tolist(), *np.asarray(again).tolist()):
                if k in moved:
                    place_of[k] = rng.integers(places)
                xy = place_xy[place_of[k]] + rng.normal(0, 0.3, 2)
                position[k] = (xy[0], xy[1], rng.uniform(0, 1.5))
                last_seen[k] = i
                symbol = f"O({k})"
                observations.append(
                    {
                        "id": next_obs_id,
                        "session_id": sid,
                        "symbol": symbol,
                        "semantic_label": LABELS[label_of[k]],
                        "x": position[k, 0],
                        "y": position[k, 1],
                        "z": position[k, 2],
                        "view_count": 20,
                        "attributes": {},
                        "object_id": object_ids[k],
                    }
                )
                history.append(
                    {
                        "object_id": object_ids[k],
                        "session_id": sid,
                        "sequence": i + 1,
                        "state": ObjectStateDb.PRESENT,
                        "x": position[k, 0],
                        "y": position[k, 1],
                        "z": position[k, 2],
                        "observation_id": next_obs_id,
                        "observation_symbol": symbol,
                    }
                )
                edges.append({"session_id": sid, "source": symbol, "target": f"P({place_of[k]})"})
                next_obs_id += 1
        rows += _insert(
            s,
            MapObjectRow,
            [
                {
                    "id": oid,
                    "map_id": map_id,
                    "cluster_id": cluster_ids[label_of[k]],
                    "semantic_label": LABELS[label_of[k]],
                    "state": ObjectStateDb.PRESENT,
                    "x": position[k, 0],
                    "y": position[k, 1],
                    "z": position[k, 2],
                    "view_count": 20,
                    "first_session_id": session_ids[first_seen[k]],
                    "last_seen_session_id": session_ids[last_seen[k]],
                }
                for k, oid in enumerate(object_ids)
            ],
        )
        rows += _insert(s, Observation, observations)
        rows += _insert(s, PositionHistory, history)
        rows += _insert(s, SceneEdge, edges)
        s.execute(text("SELECT setval(pg_get_serial_sequence('observation', 'id'), :n)"), {"n": next_obs_id})
        counts: dict[str, int] = {}
        for h in history:
            counts[str(h["session_id"])] = counts.get(str(h["session_id"]), 0) + 1
        rows += _insert(
            s,
            ChangeSetRow,
            [
                {
                    "session_id": sid,
                    "map_id": map_id,
                    "sequence": i + 1,
                    "visual_threshold": 0.45,
                    "embedding_model_id": model.id,
                    "matched_count": counts[str(sid)] - per_session,
                    "absent_count": 0,
                    "new_count": per_session,
                    "unobserved_count": 0,
                    "total_travel_distance": 0.0,
                    "parameters": {},
                }
                for i, sid in enumerate(session_ids)
            ],
        )
        s.execute(text("UPDATE map SET applied_sessions = :n WHERE id = :id"), {"n": session_count, "id": map_id})
        # Random unit-scale embeddings, generated by the server: formatting 10^8 floats in Python takes minutes.
        s.execute(
            text(
                "UPDATE object SET embedding_dim = :dim, embedding = ARRAY(SELECT random() + 0 * object.x "
                "FROM generate_series(1, :dim))::real[]::vector"
            ),
            {"dim": dim},
        )
        s.execute(
            text(
                "UPDATE cluster SET embedding_dim = :dim, embedding = "
                "ARRAY(SELECT random() + 0 * cluster.view_count FROM generate_series(1, :dim))::real[]::vector"
            ),
            {"dim": dim},
        )
    return Seeded(object_ids=object_ids, rows=rows, seconds=time.perf_counter() - t0)


def _node(session_id: uuid.UUID, layer: int, symbol: str, label: str | None, xyz: Sequence[float]) -> dict[str, Any]:
    return {
        "session_id": session_id,
        "layer": layer,
        "symbol": symbol,
        "semantic_label": label,
        "x": float(xyz[0]),
        "y": float(xyz[1]),
        "z": float(xyz[2]),
        "attributes": {},
    }


def where_is_direct(db: sessionmaker[Session], object_id: uuid.UUID) -> None:
    """What GET /maps/{map}/objects/{id} asks the graph store, on the same kind of session, without HTTP."""
    with db() as s:
        queries.get_where(s, map_name=MAP_NAME, object_id=object_id)


def percentile(values: Sequence[float], q: float) -> float:
    """The q-th percentile (0-100) of ``values``."""
    return float(np.percentile(np.asarray(values), q))


def time_calls(call: Callable[[], object], n: int) -> list[float]:
    """Latencies (s) of ``n`` calls one after the other."""
    out = []
    for _ in range(n):
        t0 = time.perf_counter()
        call()
        out.append(time.perf_counter() - t0)
    return out


class _KeepAlive:
    """One HTTP/1.1 keep-alive connection to the service, speaking just enough HTTP for GETs.

    The load generator shares the 2 cores with the service and PostgreSQL: httpx's AsyncClient spent 2-5 ms
    of CPU per request here, as much as the service itself, and capped the achieved rate at ~120/s. This
    costs a tenth of that, so the rate measured is the service's.
    """

    def __init__(self, host: str, port: int) -> None:
        self.host, self.port = host, port
        self.reader: asyncio.StreamReader | None = None
        self.writer: asyncio.StreamWriter | None = None

    async def get(self, path: str) -> int:
        """The status of GET ``path`` (body read and dropped); reconnects when the server closed the socket."""
        if self.writer is None or self.reader is None or self.reader.at_eof():
            self.reader, self.writer = await asyncio.open_connection(self.host, self.port)
        self.writer.write(f"GET {path} HTTP/1.1\r\nHost: {self.host}\r\n\r\n".encode())
        status = int((await self.reader.readline()).split()[1])
        length, close = 0, False
        while (line := await self.reader.readline()) not in (b"\r\n", b""):
            name, _, value = line.partition(b":")
            name = name.strip().lower()
            if name == b"content-length":
                length = int(value)
            elif name == b"connection" and value.strip().lower() == b"close":
                close = True
        await self.reader.readexactly(length)
        if close:
            self.close()
        return status

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
        self.reader = self.writer = None


async def open_loop(
    base: str, paths: Sequence[str], *, rate: float, concurrency: int
) -> tuple[list[float], list[int], float]:
    """Issue ``paths[i]`` at t0 + i / rate; returns latencies from each due time, statuses and the wall time.

    At most ``concurrency`` requests are in flight (one per connection); a request that finds them all busy
    waits, and that wait counts in its latency.
    """
    url = httpx.URL(base)
    latencies = [float("nan")] * len(paths)
    statuses = [0] * len(paths)
    idle: asyncio.Queue[_KeepAlive] = asyncio.Queue()
    for _ in range(concurrency):
        idle.put_nowait(_KeepAlive(url.host, url.port or 80))
    loop = asyncio.get_running_loop()
    t0 = loop.time() + 0.05

    async def one(i: int) -> None:
        due = t0 + i / rate
        connection = await idle.get()
        try:
            statuses[i] = await asyncio.wait_for(connection.get(paths[i]), timeout=30.0)
        except (OSError, ValueError, IndexError, asyncio.IncompleteReadError, TimeoutError):
            statuses[i] = -1
            connection.close()
        finally:
            idle.put_nowait(connection)
        latencies[i] = loop.time() - due

    tasks = []
    for i in range(len(paths)):
        delay = t0 + i / rate - loop.time()
        if delay > 0:
            await asyncio.sleep(delay)
        tasks.append(asyncio.create_task(one(i)))
    await asyncio.gather(*tasks)
    wall = loop.time() - t0
    while not idle.empty():
        idle.get_nowait().close()
    return latencies, statuses, wall


# Sleeps 1 ms at a time and reports how late it woke: what any process on this machine suffered from others
# (the machine is shared) during the measured load. The service cannot answer faster than the machine runs it.
_STALL_PROBE = """
import sys, time
late, end = [], time.monotonic() + float(sys.argv[1])
while time.monotonic() < end:
    t = time.perf_counter()
    time.sleep(0.001)
    late.append(time.perf_counter() - t - 0.001)
late.sort()
print(late[int(len(late) * 0.99)], late[-1], sum(x > 0.02 for x in late))
"""


# The floor: an HTTP/1.1 keep-alive server that answers every GET at once with a where-is-sized body, in its
# own process. The same open loop against it measures what the load generator and the machine add by
# themselves; the service cannot do better than that.
_FLOOR_SERVER = """
import asyncio, sys
BODY = b'{"object": {}, "room": null}'.ljust(600)
HEAD = b"HTTP/1.1 200 OK\\r\\ncontent-type: application/json\\r\\ncontent-length: %d\\r\\n\\r\\n" % len(BODY)
async def serve(reader, writer):
    while await reader.readline():
        while (await reader.readline()) not in (b"\\r\\n", b""):
            pass
        writer.write(HEAD + BODY)
    writer.close()
async def main():
    server = await asyncio.start_server(serve, "127.0.0.1", int(sys.argv[1]))
    print("ready", flush=True)
    async with server:
        await server.serve_forever()
asyncio.run(main())
"""


def floor_latencies(paths: Sequence[str], *, rate: float, concurrency: int) -> list[float]:
    """The open loop's latencies against the do-nothing server (started and stopped here)."""
    port = _free_port()
    server = subprocess.Popen([sys.executable, "-c", _FLOOR_SERVER, str(port)], stdout=subprocess.PIPE, text=True)
    try:
        assert server.stdout is not None and server.stdout.readline().strip() == "ready"
        latencies, statuses, _ = asyncio.run(
            open_loop(f"http://127.0.0.1:{port}", paths, rate=rate, concurrency=concurrency)
        )
    finally:
        server.kill()
        server.wait()
    return [lat for lat, st in zip(latencies, statuses, strict=True) if st == 200]


@dataclass(frozen=True)
class Stalls:
    """How late an idle 1 ms sleeper woke during the load: its p99 and worst (s), and wake-ups over 20 ms."""

    p99: float
    worst: float
    over_goal: int


def start_stall_probe(seconds: float) -> subprocess.Popen[str]:
    """The sleeper, in its own process (in ours it would measure the load generator's GIL, not the machine)."""
    return subprocess.Popen([sys.executable, "-c", _STALL_PROBE, str(seconds)], stdout=subprocess.PIPE, text=True)


def read_stall_probe(probe: subprocess.Popen[str]) -> Stalls:
    out, _ = probe.communicate(timeout=60)
    p99, worst, over = out.split()
    return Stalls(float(p99), float(worst), int(over))


def _cpu_seconds(pid: int) -> float:
    """User + system CPU seconds a process has used (Linux /proc)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _http_stack() -> str:
    """Which event loop and HTTP parser uvicorn picks here ("auto" takes uvloop and httptools when installed)."""
    from importlib.util import find_spec

    loop = "uvloop" if find_spec("uvloop") else "asyncio"
    http = "httptools" if find_spec("httptools") else "h11"
    return f"{loop} + {http}"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def start_service(url: str, state_dir: Path, port: int) -> subprocess.Popen[bytes]:
    """``react-sg serve`` on loopback against ``url``; auth and zenoh off."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("REACT_")}
    env |= {
        "REACT_DATABASE__URL": url,
        "REACT_AUTH__ENABLED": "false",
        "REACT_ZENOH__ENABLED": "false",
        "REACT_STATE_DIR": str(state_dir),
        "REACT_LOG_LEVEL": "WARNING",
    }
    process = subprocess.Popen(
        [sys.executable, "-m", "service.cli", "serve", "--port", str(port)], env=env, stdout=subprocess.DEVNULL
    )
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        if process.poll() is not None:
            raise SystemExit(f"service exited with {process.returncode}")
        try:
            if httpx.get(f"http://127.0.0.1:{port}/health", timeout=2).status_code == 200:
                return process
        except httpx.TransportError:
            pass
        time.sleep(0.2)
    process.kill()
    raise SystemExit("service did not become healthy in 120 s")


def main(args: argparse.Namespace) -> None:
    rng = np.random.default_rng(args.seed)
    root = Path(tempfile.mkdtemp(prefix="react-api-load-"))
    process: subprocess.Popen[bytes] | None = None
    try:
        with database.scratch_database(args.database_url, root / "db") as url:
            database.upgrade(url)
            engine = database.make_engine(url, pool_size=2)
            db = database.make_sessionmaker(engine)
            seeded = seed(db, objects=args.objects, session_count=args.sessions, dim=args.dim, rng=rng)
            with engine.connect().execution_options(isolation_level="AUTOCOMMIT") as connection:
                connection.execute(text("VACUUM ANALYZE"))
                # Write the seeded pages out now, not in a checkpoint in the middle of the measured load.
                connection.execute(text("CHECKPOINT"))
            print(
                f"seeded {len(seeded.object_ids):,} objects over {args.sessions} sessions "
                f"({seeded.rows:,} rows, dim {args.dim}) in {seeded.seconds:.1f} s"
            )
            reads = database.make_read_sessionmaker(engine)
            sample = [seeded.object_ids[i] for i in rng.integers(len(seeded.object_ids), size=args.baseline)]
            it = iter(sample * 2)
            time_calls(lambda: where_is_direct(reads, next(it)), min(200, args.baseline))
            direct = time_calls(lambda: where_is_direct(reads, next(it)), args.baseline)
            engine.dispose()

            port = _free_port()
            process = start_service(url, root / "state", port)
            base = f"http://127.0.0.1:{port}"
            with httpx.Client(base_url=base, timeout=10) as client:
                sample_paths = [f"/maps/{MAP_NAME}/objects/{oid}" for oid in sample]
                for path in sample_paths[:200]:
                    client.get(path).raise_for_status()
                iter_paths = iter(sample_paths)
                unloaded = time_calls(lambda: client.get(next(iter_paths)).raise_for_status(), args.baseline)

            count = int(args.rate * args.seconds)
            picks = rng.integers(len(seeded.object_ids), size=count + int(args.rate * args.warmup))
            paths = [f"/maps/{MAP_NAME}/objects/{seeded.object_ids[i]}" for i in picks]
            warm = int(args.rate * args.warmup)
            # The seeding left millions of Python objects in this process; a full garbage collection of them in
            # the middle of the load would stall the load generator (hundreds of ms) and be charged to the
            # service. Freeze them out of the collector's view before measuring.
            gc.collect()
            gc.freeze()
            asyncio.run(open_loop(base, paths[:warm], rate=args.rate, concurrency=args.concurrency))
            # Where the time goes: the service's own histogram times each request from the moment it is read
            # until its answer is sent, so a tail seen here but not there is queueing outside the handler.
            # Read before and after, so only the measured requests count.
            with httpx.Client(base_url=base, timeout=10) as client:
                before = _route_histogram(client.get("/metrics").text)
            probe = start_stall_probe(args.seconds)
            server_cpu, client_cpu = _cpu_seconds(process.pid), time.process_time()
            latencies, statuses, wall = asyncio.run(
                open_loop(base, paths[warm:], rate=args.rate, concurrency=args.concurrency)
            )
            server_cpu = (_cpu_seconds(process.pid) - server_cpu) / count
            client_cpu = (time.process_time() - client_cpu) / count
            stalls = read_stall_probe(probe)
            with httpx.Client(base_url=base, timeout=10) as client:
                after = _route_histogram(client.get("/metrics").text)
            server_slow = _share_over({b: after[b] - before.get(b, 0.0) for b in after}, GOAL_P99_MS / 1e3)
            floor = floor_latencies(paths[warm:], rate=args.rate, concurrency=args.concurrency)
    finally:
        if process is not None and process.poll() is None:
            process.send_signal(signal.SIGTERM)
            process.wait(timeout=60)
        shutil.rmtree(root, ignore_errors=True)

    ok = [lat for lat, st in zip(latencies, statuses, strict=True) if st == 200]
    errors = len(statuses) - len(ok)
    if errors:
        kinds = Counter("transport" if st < 0 else str(st) for st in statuses if st != 200)
        print("errors by status: " + ", ".join(f"{k}: {v}" for k, v in sorted(kinds.items())))
    ms = 1e3
    d50, d99 = percentile(direct, 50) * ms, percentile(direct, 99) * ms
    u50, u99 = percentile(unloaded, 50) * ms, percentile(unloaded, 99) * ms
    p50, p99, pmax = percentile(ok, 50) * ms, percentile(ok, 99) * ms, max(ok) * ms
    achieved = len(ok) / wall
    print(f"baseline, graph store direct, sequential: p50 {d50:.2f} ms  p99 {d99:.2f} ms  (n={len(direct)})")
    print(f"HTTP, one request at a time:              p50 {u50:.2f} ms  p99 {u99:.2f} ms  (n={len(unloaded)})")
    print(
        f"HTTP, open loop at {args.rate:.0f}/s for {args.seconds:.0f} s: p50 {p50:.2f} ms  p99 {p99:.2f} ms  "
        f"max {pmax:.1f} ms  mean {statistics.fmean(ok) * ms:.2f} ms  achieved {achieved:.1f}/s  errors {errors}"
    )
    print(
        f"CPU per request: service {server_cpu * ms:.2f} ms, load generator {client_cpu * ms:.2f} ms "
        f"(HTTP stack: {_http_stack()})"
    )
    f50, f99, fmax = percentile(floor, 50) * ms, percentile(floor, 99) * ms, max(floor) * ms
    print(
        f"floor, same open loop against a do-nothing server: p50 {f50:.2f} ms  p99 {f99:.2f} ms  max {fmax:.1f} ms  "
        f"(n={len(floor)})"
    )
    print(f"service-side: {server_slow:.2%} of where-is requests took over {GOAL_P99_MS:.0f} ms inside the service")
    print(
        f"machine: an idle 1 ms sleeper woke p99 {stalls.p99 * ms:.1f} ms late, worst {stalls.worst * ms:.1f} ms, "
        f"{stalls.over_goal} times over {GOAL_P99_MS:.0f} ms"
        + ("  (the machine was busy: figures above are not the service's alone)" if stalls.over_goal else "")
    )
    verdict = "meets" if p99 <= GOAL_P99_MS and errors == 0 else "MISSES"
    print(
        f"summary: where-is {len(seeded.object_ids):,} objects x {args.sessions} sessions at {achieved:.0f}/s "
        f"(asked {args.rate:.0f}/s): p50 {p50:.1f} ms, p99 {p99:.1f} ms ({verdict} p99 <= {GOAL_P99_MS:.0f} ms), "
        f"{errors} errors; p50 {p50 / d50:.1f}x the graph store's direct {d50:.2f} ms; "
        f"p99 {p99 / f99:.1f}x the do-nothing server's {f99:.1f} ms"
    )


def _route_histogram(metrics: str) -> dict[float, float]:
    """The service's cumulative latency buckets (upper bound in s -> count) for GET where-is."""
    route = 'route="/maps/{map_name}/objects/{object_id}"'
    buckets: dict[float, float] = {}
    for line in metrics.splitlines():
        if line.startswith("react_http_request_seconds_bucket") and route in line and 'method="GET"' in line:
            bound = line.split('le="', 1)[1].split('"', 1)[0]
            buckets[float("inf") if bound == "+Inf" else float(bound)] = float(line.rsplit(" ", 1)[1])
    return buckets


def _share_over(buckets: dict[float, float], seconds: float) -> float:
    """Share of the requests in cumulative ``buckets`` above ``seconds``."""
    total = buckets.get(float("inf"), 0.0)
    within = max((count for bound, count in buckets.items() if bound <= seconds), default=0.0)
    return 0.0 if total == 0 else 1.0 - within / total


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0].strip('"'))
    parser.add_argument("--objects", type=int, default=100_000)
    parser.add_argument("--sessions", type=int, default=100)
    parser.add_argument("--rate", type=float, default=200.0, help="requests per second, open loop")
    parser.add_argument("--seconds", type=float, default=30.0, help="length of the measured load")
    parser.add_argument("--warmup", type=float, default=3.0, help="seconds of load before measuring")
    parser.add_argument("--concurrency", type=int, default=32, help="most requests in flight")
    parser.add_argument("--baseline", type=int, default=500, help="sequential calls for the baselines")
    parser.add_argument("--dim", type=int, default=1280, help="object embedding dimension")
    parser.add_argument("--seed", type=int, default=3)
    parser.add_argument(
        "--database-url",
        default=None,
        help="a Postgres server with pgvector to run on, as a role that may create databases: the run uses a "
        "scratch database of its own there and drops it (default: an embedded server)",
    )
    main(parser.parse_args())

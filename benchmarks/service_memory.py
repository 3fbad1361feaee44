"""Service memory: RSS of ``react-sg serve`` with the model loaded and 100,000 objects stored, idle and under load.

Seeds an embedded PostgreSQL (temp dir) with ``--objects`` objects over ``--sessions`` sessions exactly as
``benchmarks/api_load.py`` does (observations, position history, rooms and places, 1,280-d object and
cluster embeddings), starts ``react-sg serve`` against it (auth and zenoh off, the default embedding model
preloaded as the service does), waits until its RSS has settled, then drives "where is X"
(``GET /maps/{map}/objects/{id}``) at ``--rate`` requests/s for ``--seconds`` while sampling its RSS.

Baseline in the same run: the RSS of a bare Python process that loads only the same embedding model
(``service.views.ViewEmbedder``), so the ratio says what the service adds to the model. PostgreSQL's own
memory is not counted (it is another process, and with a database URL another machine). Goal: <= 1.5 GB.

Run: ``.venv/bin/python benchmarks/service_memory.py [--objects 100000] [--sessions 100] [--rate 200]``
"""

from __future__ import annotations

import argparse
import asyncio
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
from api_load import MAP_NAME, _free_port, open_loop, seed, start_service
from sqlalchemy import text

from graph_store import database

GOAL_MIB = 1.5 * 1024
MODEL = "efficientnet-lite0"


def rss_mib(pid: int) -> float:
    """Resident set size of a process (Linux /proc), MiB."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    raise RuntimeError(f"no VmRSS for process {pid}")


def settle(pid: int, *, quiet_s: float = 5.0, limit_s: float = 180.0) -> float:
    """Wait until the RSS of ``pid`` has not grown by more than 1 MiB for ``quiet_s``; returns it."""
    deadline = time.monotonic() + limit_s
    last, since = rss_mib(pid), time.monotonic()
    while time.monotonic() < deadline:
        time.sleep(0.5)
        now = rss_mib(pid)
        if now > last + 1.0:
            last, since = now, time.monotonic()
        elif time.monotonic() - since >= quiet_s:
            return now
    return rss_mib(pid)


def model_only_rss() -> float:
    """RSS (MiB) of a fresh Python process once it has loaded the embedding model and nothing else."""
    code = (
        "from service.views import ViewEmbedder\n"
        f"e = ViewEmbedder({MODEL!r}); e.preload(); e.join()\n"
        "print([l for l in open('/proc/self/status') if l.startswith('VmRSS:')][0].split()[1])\n"
    )
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True).stdout
    return int(out.strip().splitlines()[-1]) / 1024


def main(args: argparse.Namespace) -> None:
    rng = np.random.default_rng(args.seed)
    root = Path(tempfile.mkdtemp(prefix="react-memory-"))
    process: subprocess.Popen[bytes] | None = None
    samples: list[float] = []
    try:
        with database.scratch_database(args.database_url, root / "db") as url:
            database.upgrade(url)
            engine = database.make_engine(url, pool_size=2)
            db = database.make_sessionmaker(engine)
            seeded = seed(db, objects=args.objects, session_count=args.sessions, dim=args.dim, rng=rng)
            with engine.connect().execution_options(isolation_level="AUTOCOMMIT") as connection:
                connection.execute(text("VACUUM ANALYZE"))
            engine.dispose()
            print(f"seeded {len(seeded.object_ids):,} objects over {args.sessions} sessions in {seeded.seconds:.0f} s")
            baseline = model_only_rss()

            port = _free_port() if args.port == 0 else args.port
            process = start_service(url, root / "state", port)
            pid = process.pid
            idle = settle(pid)
            stop = threading.Event()

            def sample() -> None:
                while not stop.is_set():
                    samples.append(rss_mib(pid))
                    stop.wait(0.2)

            sampler = threading.Thread(target=sample, daemon=True)
            sampler.start()
            picks = rng.integers(len(seeded.object_ids), size=int(args.rate * args.seconds))
            paths = [f"/maps/{MAP_NAME}/objects/{seeded.object_ids[i]}" for i in picks]
            _, statuses, wall = asyncio.run(
                open_loop(f"http://127.0.0.1:{port}", paths, rate=args.rate, concurrency=32)
            )
            stop.set()
            sampler.join()
            after = rss_mib(pid)
    finally:
        if process is not None and process.poll() is None:
            process.send_signal(signal.SIGTERM)
            process.wait(timeout=60)
        shutil.rmtree(root, ignore_errors=True)

    ok = sum(1 for s in statuses if s == 200)
    peak = max(samples, default=after)
    print(f"baseline, a process with only the model {MODEL} loaded: RSS {baseline:.0f} MiB")
    print(f"react-sg serve, model loaded, {args.objects:,} objects stored, idle:   RSS {idle:.0f} MiB")
    print(
        f"under where-is at {len(paths) / wall:.0f}/s for {args.seconds:.0f} s ({ok} of {len(paths)} answered 200): "
        f"peak RSS {peak:.0f} MiB, after {after:.0f} MiB"
    )
    verdict = "meets" if max(idle, peak) <= GOAL_MIB else "MISSES"
    print(
        f"summary: service memory with {args.objects:,} objects: idle {idle:.0f} MiB, peak under load {peak:.0f} "
        f"MiB ({verdict} <= {GOAL_MIB:.0f} MiB); {peak / baseline:.1f}x the model alone ({baseline:.0f} MiB)"
    )


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--objects", type=int, default=100_000)
    parser.add_argument("--sessions", type=int, default=100)
    parser.add_argument("--dim", type=int, default=1280)
    parser.add_argument("--rate", type=float, default=200.0, help="where-is requests per second, open loop")
    parser.add_argument("--seconds", type=float, default=20.0)
    parser.add_argument("--port", type=int, default=0, help="service port (0: a free one)")
    parser.add_argument("--seed", type=int, default=3)
    parser.add_argument(
        "--database-url",
        default=None,
        help="a Postgres server with pgvector to run on, as a role that may create databases: the run uses a "
        "scratch database of its own there and drops it (default: an embedded server)",
    )
    main(parser.parse_args())

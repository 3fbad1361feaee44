"""Reliability soak: kill -9 the service N times during uploads, fuzz M inputs against the HTTP API and the wire
decoders, run a short concurrent query load, stream sessions from several robots over zenoh into one map while
planners ask where things are, and print one summary. Loopback only; every loop is bounded.

    python benchmarks/reliability.py --kills 5 --fuzz 2000 --load-seconds 10 --robots 4 --robot-sessions 25
    python benchmarks/reliability.py --abuse       # the same, then the attacks of benchmarks/abuse.py
    python benchmarks/reliability.py --abuse-only  # the attacks alone (issue 14's abuse section)

The service runs as a real ``react-sg serve`` process on an embedded Postgres in a fresh temporary directory
(auth off). Sessions lost must be 0 and 500s must be 0; the baseline of the load figures is the same queries
sent one at a time, measured in the same run. The robots' run (``lab/fleet/load.py``) must end in the
state of applying its sessions one by one in their applied order; its baseline is the same planners asking
the same map for as long once the robots are done.
"""

from __future__ import annotations

import argparse
import json
import random
import shutil
import sys
import tempfile
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # run as ``python benchmarks/reliability.py``: the repository's packages first
    sys.path.insert(0, str(ROOT))

import httpx  # noqa: E402

from lab.fleet.load import PlannerLoad, by_transport, check_sequential, planning, run_fleet  # noqa: E402
from lab.fleet.scenario import robot_sessions  # noqa: E402
from lab.fleet.service_process import CONSISTENCY_SQL, ServiceProcess, free_port, partial_sessions  # noqa: E402
from lab.fleet.sessions import tarball, tiny_session  # noqa: E402
from react_sg_client import wire  # noqa: E402

NASTY: list[Any] = [None, True, -1, 0, 2**64, 1e308, "", "\x00", "x" * 300, "../x", [], {}, [1, 2], {"a": None}]


def _upload_all(url: str, map_name: str, bodies: list[bytes], acked: dict[int, str]) -> None:
    for index, body in enumerate(bodies):
        if index in acked:
            continue
        try:
            response = httpx.post(f"{url}/maps/{map_name}/sessions", content=body, timeout=60.0)
        except httpx.TransportError:
            return
        if response.status_code != 201:
            return
        acked[index] = response.json()["session_id"]


def inject_faults(service: ServiceProcess, kills: int, sessions: int, rng: random.Random) -> tuple[int, int, int]:
    """Kill -9 ``kills`` times while ``sessions`` sessions upload; returns (faults, sessions lost, partial)."""

    map_name = "soak"
    bodies = [tarball(tiny_session(map_name, "spot", f"s{i}", objects=8, seed=i)) for i in range(sessions)]
    acked: dict[int, str] = {}
    for _ in range(kills):
        uploader = threading.Thread(target=_upload_all, args=(service.url, map_name, bodies, acked))
        uploader.start()
        time.sleep(rng.uniform(0.05, 0.8))  # the fault's moment, drawn at random
        service.kill()
        uploader.join(timeout=120)
        service.start()
    _upload_all(service.url, map_name, bodies, acked)
    stored = {s["external_id"] for s in httpx.get(f"{service.url}/maps/{map_name}/sessions").json()["data"]}
    lost = sum(1 for index in range(sessions) if f"s{index}" not in stored or index not in acked)
    partial = len(partial_sessions(service.sql(CONSISTENCY_SQL, name=map_name)))
    return kills, lost, partial


def _mutated(rng: random.Random, document: Any) -> Any:
    """``document`` with one value (anywhere) replaced by a nasty one."""
    document = json.loads(json.dumps(document))
    parent, key = None, None
    node = document
    for _ in range(rng.randint(0, 4)):
        if isinstance(node, dict) and node:
            parent, key = node, rng.choice(sorted(node))
        elif isinstance(node, list) and node:
            parent, key = node, rng.randrange(len(node))
        else:
            break
        node = parent[key]
    if parent is None:
        return rng.choice(NASTY)
    parent[key] = rng.choice(NASTY)
    return document


def fuzz(url: str, count: int, rng: random.Random) -> tuple[int, int, int]:
    """``count`` mutated HTTP requests and wire messages; returns (inputs, HTTP 500s, wire non-WireError)."""

    map_name = "soak"
    objects = httpx.get(f"{url}/maps/{map_name}/objects").json()["data"]
    object_id = objects[0]["id"]
    snapshot = json.loads(wire.encode(wire.object_layer_snapshot(tiny_session("m", "r", "s"), sequence=1)))
    requests: list[tuple[str, str, Any]] = [
        ("post", "/maps", {"name": "fz", "description": "d", "visual_threshold": 0.5}),
        ("post", f"/maps/{map_name}/search", {"vector": [0.1, 0.2], "k": 3, "attribute": "clip"}),
        ("post", f"/maps/{map_name}/objects/{object_id}/attributes", {"key": "k", "value": {"a": [1, 2]}}),
        ("get", f"/maps/{map_name}/objects", {"label": "chair", "limit": 5, "offset": 0, "region": "0,0,0,1,1,1"}),
        ("get", f"/maps/{map_name}/objects/{object_id}", {}),
    ]
    errors_500 = wire_bad = 0
    with httpx.Client(base_url=url, timeout=30.0) as client:
        for index in range(count):
            if index % 2:
                payload = json.dumps(_mutated(rng, snapshot)).encode()
                try:
                    wire.decode_snapshot(payload)
                except wire.WireError:
                    pass
                except Exception:
                    wire_bad += 1
                continue
            method, path, body = rng.choice(requests)
            mutated = _mutated(rng, body)
            if method == "get":
                params = {k: str(v) for k, v in mutated.items()} if isinstance(mutated, dict) else {}
                response = client.get(path, params=params)
            else:
                response = client.post(path, content=json.dumps(mutated), headers={"content-type": "application/json"})
            errors_500 += response.status_code >= 500
    return count, errors_500, wire_bad


def load(url: str, seconds: float, workers: int) -> tuple[int, float, float, int]:
    """Concurrent where-is and list queries for ``seconds``; returns (served, p50 ms, p99 ms, 500s)."""
    objects = httpx.get(f"{url}/maps/soak/objects").json()["data"]
    paths = [f"/maps/soak/objects/{o['id']}" for o in objects] + ["/maps/soak/objects?label=chair"]
    latencies: list[float] = []
    errors = 0
    lock = threading.Lock()
    stop = time.monotonic() + seconds

    def worker(seed: int) -> None:
        nonlocal errors
        rng = random.Random(seed)
        with httpx.Client(base_url=url, timeout=30.0) as client:
            while time.monotonic() < stop:
                start = time.perf_counter()
                response = client.get(rng.choice(paths))
                elapsed = (time.perf_counter() - start) * 1000
                with lock:
                    latencies.append(elapsed)
                    errors += response.status_code >= 500

    with ThreadPoolExecutor(workers) as pool:
        list(pool.map(worker, range(workers)))
    latencies.sort()
    p = lambda q: latencies[min(len(latencies) - 1, int(q * len(latencies)))] if latencies else float("nan")  # noqa: E731
    return len(latencies), p(0.5), p(0.99), errors


def _latencies(loads: list[PlannerLoad]) -> str:

    merged = by_transport(loads)
    return ", ".join(
        f"{t} {len(m.latencies_ms)} (p50 {m.percentile(0.5):.1f} ms, p99 {m.percentile(0.99):.1f} ms)"
        for t, m in sorted(merged.items())
    )


def fleet(
    service: ServiceProcess, robots: int, per_robot: int, planners: int, rate_hz: float, seed: int
) -> tuple[int, int, float, float, int, bool]:
    """``robots`` robots stream ``per_robot`` sessions each over zenoh into one map while planners ask where-is.

    Returns (sessions applied, where-is answered under load, their p99 ms, the idle baseline's p99 ms, errors,
    whether the map equals the one-by-one replay in applied order).
    """

    sessions = robot_sessions("fleet", robots=robots, per_robot=per_robot, seed=seed)
    run = run_fleet(
        service.url, service.zenoh_endpoint, sessions, planners=planners, rate_hz=rate_hz, timeout_s=600, seed=seed
    )
    applied = sum(r.final.applied_now for mine in run.results for r in mine)
    print(
        f"fleet: {robots} robots x {per_robot} sessions over zenoh in {run.seconds:.1f} s, {applied} applied; "
        f"where-is from {2 * planners} planners at {rate_hz:g}/s each: {_latencies(run.planners)}"
    )
    with planning(service.url, service.zenoh_endpoint, "fleet", planners=planners, rate_hz=rate_hz) as idle:
        time.sleep(run.seconds)  # the baseline: the same planners for as long, the robots done
    print(f"fleet baseline (no robots streaming): {_latencies(idle)}")
    try:
        check_sequential(service.database_url(), service.create_database("fleet_replay"), sessions)
        sequential = True
    except AssertionError as exc:
        print(f"fleet: the map differs from the one-by-one replay: {exc}")
        sequential = False
    errors = sum(sum(load.errors.values()) for load in run.planners)
    baseline_p99 = PlannerLoad("idle", [v for load in idle for v in load.latencies_ms]).percentile(0.99)
    return applied, len(run.latencies_ms), run.percentile(0.99), baseline_p99, errors, sequential


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--kills", type=int, default=5)
    parser.add_argument("--sessions", type=int, default=8)
    parser.add_argument("--fuzz", type=int, default=2000)
    parser.add_argument("--load-seconds", type=float, default=10.0)
    parser.add_argument("--workers", type=int, default=4)
    parser.add_argument("--robots", type=int, default=4, help="robots streaming over zenoh at once")
    parser.add_argument("--robot-sessions", type=int, default=25, help="sessions per robot")
    parser.add_argument("--planners", type=int, default=3, help="where-is planners per transport (HTTP, zenoh)")
    parser.add_argument("--rate", type=float, default=10.0, help="where-is requests per second of each planner")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--abuse", action="store_true", help="then run the abuse section (benchmarks/abuse.py) on a fresh service"
    )
    parser.add_argument("--abuse-only", action="store_true", help="run the abuse section alone (no soak)")
    args = parser.parse_args()
    if args.abuse_only:
        from benchmarks import abuse

        return abuse.main([])
    soak = _soak(args)
    if not args.abuse:
        return soak
    from benchmarks import abuse

    return max(soak, abuse.main([]))


def _soak(args: argparse.Namespace) -> int:
    rng = random.Random(args.seed)
    root = Path(tempfile.mkdtemp(prefix="react-soak-"))
    service = ServiceProcess(root / "state", free_port())
    try:
        service.start()
        started = time.monotonic()
        faults, lost, partial = inject_faults(service, args.kills, args.sessions, rng)
        print(
            f"faults: {faults} kill -9 in {time.monotonic() - started:.1f} s; sessions lost {lost}; partial {partial}"
        )
        started = time.monotonic()
        fuzzed, http_500, wire_bad = fuzz(service.url, args.fuzz, rng)
        print(
            f"fuzz: {fuzzed} inputs in {time.monotonic() - started:.1f} s; "
            f"HTTP 500s {http_500}; wire bare errors {wire_bad}"
        )
        base_served, base_p50, base_p99, _ = load(service.url, args.load_seconds / 2, 1)
        served, p50, p99, load_500 = load(service.url, args.load_seconds, args.workers)
        print(f"load baseline (1 client): {base_served} requests, p50 {base_p50:.1f} ms, p99 {base_p99:.1f} ms")
        print(f"load ({args.workers} clients): {served} requests, p50 {p50:.1f} ms, p99 {p99:.1f} ms, 500s {load_500}")
        ratio = (served / args.load_seconds) / max(base_served / (args.load_seconds / 2), 1e-9)
        applied, answered, fleet_p99, idle_p99, fleet_errors, sequential = fleet(
            service, args.robots, args.robot_sessions, args.planners, args.rate, args.seed
        )
        print(
            f"SUMMARY faults injected {faults}, sessions lost {lost}, partial change sets {partial}, inputs fuzzed "
            f"{fuzzed}, 500s {http_500 + load_500 + wire_bad}, requests under load {served} (p99 {p99:.1f} ms, "
            f"throughput {ratio:.2f}x the 1-client baseline); zenoh: {args.robots} robots, {applied} sessions "
            f"applied, {'equal to' if sequential else 'DIFFERENT from'} the one-by-one replay, where-is served "
            f"under load {answered} (p99 {fleet_p99:.1f} ms, idle {idle_p99:.1f} ms), {fleet_errors} failed"
        )
        ok = lost == partial == http_500 == load_500 == wire_bad == fleet_errors == 0
        return 0 if ok and sequential and applied == args.robots * args.robot_sessions else 1
    finally:
        service.stop()
        service.shutdown_database()
        shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    raise SystemExit(main())

"""Robots streaming sessions over zenoh into one map while planners ask "where is" at a steady rate.

The run of ``tests/concurrency/test_zenoh_robots.py`` (short) and of the soak in ``benchmarks/reliability.py``
(long). Each robot is a real :class:`~react_sg_client.publisher.RobotPublisher` on its own zenoh session,
streaming its sessions one after the other; all start together. Each planner is a real client, half of them over HTTP
(:class:`~react_sg_client.planner.HttpPlanner`), half over zenoh (:class:`~react_sg_client.planner.ZenohPlanner`),
asking where a random known object is on its own schedule (request k is due at ``k / rate`` seconds and its latency is
counted from then, so a stall also delays the requests queued behind it) until the last robot is done. A
planner has one request in flight, so several planners make the load, not one fast one.
Every wait is bounded: robots by their publishers' timeouts and ``timeout_s``, planners by their clients'.
"""

from __future__ import annotations

import collections
import contextlib
import itertools
import random
import threading
import time
import uuid
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

from graph_store import database
from lab.fleet.scenario import applied_order, fingerprint, replay
from react_sg_client.planner import HttpPlanner, PlannerError, ZenohPlanner
from react_sg_client.publisher import PublishResult, RobotPublisher
from react_sg_client.session import SessionData
from react_sg_client.wire import ErrorCode, zenoh_config

#: How often a planner refreshes the ids it asks about (the map grows while it runs).
_REFRESH_S = 0.5


@dataclass
class PlannerLoad:
    """What one planner saw: latencies (ms, from each request's due time) and failures by kind."""

    transport: str
    latencies_ms: list[float] = field(default_factory=list)
    errors: collections.Counter[str] = field(default_factory=collections.Counter)

    def percentile(self, q: float) -> float:
        """The ``q`` quantile (0..1) of the latencies; NaN with none."""
        ordered = sorted(self.latencies_ms)
        return ordered[min(len(ordered) - 1, int(q * len(ordered)))] if ordered else float("nan")


@dataclass(frozen=True)
class FleetRun:
    """Every robot's publish results (result[r] in robot r's order), the planners' loads, the wall time."""

    results: list[list[PublishResult]]
    planners: list[PlannerLoad]
    seconds: float

    @property
    def latencies_ms(self) -> list[float]:
        """All planners' latencies together."""
        return [v for p in self.planners for v in p.latencies_ms]

    def percentile(self, q: float) -> float:
        """The ``q`` quantile of all planners' latencies together."""
        return PlannerLoad("all", self.latencies_ms).percentile(q)


def _plan(
    load: PlannerLoad,
    ask: Callable[[str], Any],
    known: Callable[[], list[str]],
    rate_hz: float,
    stop: threading.Event,
    seed: int,
) -> None:
    """Ask ``ask(id)`` for a random id of ``known()`` every ``1 / rate_hz`` seconds until ``stop``."""
    rng = random.Random(seed)
    ids: list[str] = []
    refresh_at = 0.0
    start = time.monotonic()
    for k in itertools.count():
        if time.monotonic() >= refresh_at:  # before the request's due time, so not inside its latency
            try:
                ids = known()
            except PlannerError as exc:
                if exc.code is not ErrorCode.NOT_FOUND and exc.status != 404:
                    load.errors[f"listing: {exc}"] += 1
            refresh_at = time.monotonic() + _REFRESH_S
        due = start + k / rate_hz
        if stop.wait(max(0.0, due - time.monotonic())):
            return
        if not ids:
            continue  # the first session has not created the map yet
        asked = rng.choice(ids)
        try:
            answer = ask(asked)
        except PlannerError as exc:
            load.errors[str(exc.code or exc.status)] += 1
            continue
        load.latencies_ms.append((time.monotonic() - due) * 1000)
        if answer != asked:
            load.errors["answered another object"] += 1


def _http_planner(url: str, map_name: str, load: PlannerLoad, rate_hz: float, stop: threading.Event, seed: int) -> None:
    with HttpPlanner(url, timeout_s=30.0) as planner:
        _plan(
            load,
            lambda i: str(planner.where(map_name, i).object.id),
            lambda: [str(o.id) for o in planner.objects(map_name)],
            rate_hz,
            stop,
            seed,
        )


def _zenoh_planner(
    endpoint: str, map_name: str, load: PlannerLoad, rate_hz: float, stop: threading.Event, seed: int
) -> None:
    with ZenohPlanner(zenoh_config(connect=[endpoint]), timeout_s=30.0) as planner:
        _plan(
            load,
            lambda i: str(planner.where(map_name, uuid.UUID(i)).object.id),
            lambda: [str(o.object.id) for o in planner.find(map_name, limit=1000)],
            rate_hz,
            stop,
            seed,
        )


@contextlib.contextmanager
def planning(
    url: str, zenoh_endpoint: str, map_name: str, *, planners: int, rate_hz: float, seed: int = 0
) -> Iterator[list[PlannerLoad]]:
    """``planners`` HTTP and as many zenoh planners, each asking where-is at ``rate_hz``, for the with-block."""
    stop = threading.Event()
    loads = [PlannerLoad("http") for _ in range(planners)] + [PlannerLoad("zenoh") for _ in range(planners)]
    with ThreadPoolExecutor(len(loads)) as pool:
        futures = [
            pool.submit(_http_planner, url, map_name, load, rate_hz, stop, seed + k)
            if load.transport == "http"
            else pool.submit(_zenoh_planner, zenoh_endpoint, map_name, load, rate_hz, stop, seed + k)
            for k, load in enumerate(loads)
        ]
        try:
            yield loads
        finally:
            stop.set()
        for future in futures:
            future.result(timeout=60)


def by_transport(loads: Sequence[PlannerLoad]) -> dict[str, PlannerLoad]:
    """The planners' loads merged per transport (``http``, ``zenoh``)."""
    merged: dict[str, PlannerLoad] = {}
    for load in loads:
        into = merged.setdefault(load.transport, PlannerLoad(load.transport))
        into.latencies_ms += load.latencies_ms
        into.errors += load.errors
    return merged


def run_fleet(
    url: str,
    zenoh_endpoint: str,
    per_robot: Sequence[Sequence[SessionData]],
    *,
    planners: int,
    rate_hz: float,
    timeout_s: float,
    seed: int = 0,
) -> FleetRun:
    """Stream ``per_robot[r]`` from robot r, all robots at once, while the planners of :func:`planning` ask.

    Raises whatever a robot raised (a :class:`~react_sg_client.publisher.PublishError`), or TimeoutError when the
    robots are not done within ``timeout_s`` (each publish is bounded by its publisher's timeouts too).
    """
    map_name = per_robot[0][0].map_name
    start = threading.Barrier(len(per_robot), timeout=60)

    def robot(mine: Sequence[SessionData]) -> list[PublishResult]:
        config = zenoh_config(connect=[zenoh_endpoint])
        with RobotPublisher(config, match_timeout_s=30.0, end_timeout_s=timeout_s) as publisher:
            start.wait()
            return [publisher.publish(data) for data in mine]

    with planning(url, zenoh_endpoint, map_name, planners=planners, rate_hz=rate_hz, seed=seed) as loads:
        began = time.monotonic()
        with ThreadPoolExecutor(len(per_robot)) as pool:
            running = [pool.submit(robot, mine) for mine in per_robot]
            results = [f.result(timeout=max(1.0, began + timeout_s - time.monotonic())) for f in running]
        seconds = time.monotonic() - began
    return FleetRun(results=results, planners=loads, seconds=seconds)


def check_sequential(url: str, replay_url: str, per_robot: Sequence[Sequence[SessionData]]) -> list[tuple[str, str]]:
    """Assert the map at ``url`` equals applying its sessions one by one in their applied order (into the empty
    database at ``replay_url``), and that each robot's sessions kept that robot's order; returns the order."""
    map_name = per_robot[0][0].map_name
    engine = database.make_engine(url, pool_size=1)
    try:
        db = database.make_sessionmaker(engine)
        order = applied_order(db, map_name)
        concurrent = fingerprint(db, map_name)
    finally:
        engine.dispose()
    for mine in per_robot:
        robot = mine[0].robot
        assert [s for r, s in order if r == robot] == [d.session_id for d in mine], (robot, order)
    by_key = {(d.robot, d.session_id): d for mine in per_robot for d in mine}
    assert sorted(order) == sorted(by_key), order
    assert concurrent == replay(replay_url, [by_key[key] for key in order])
    return order

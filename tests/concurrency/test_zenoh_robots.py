"""Four robots stream sessions over zenoh into one map at once while planners ask where things are."""

from __future__ import annotations

import uuid
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from lab.fleet.load import check_sequential, run_fleet
from lab.fleet.scenario import robot_sessions
from lab.fleet.service_process import ServiceProcess, free_port

ROBOTS = 4
PER_ROBOT = 4


@pytest.fixture
def service(create_database: Callable[[str], str], public_tmp: Path) -> Iterator[tuple[ServiceProcess, str]]:
    """A ``react-sg serve`` process (zenoh on, auth off) on a fresh database of the test server, and its URL."""
    url = create_database("conc_zenoh")
    process = ServiceProcess(public_tmp / "state", free_port(), environment={"REACT_DATABASE__URL": url})
    try:
        yield process.start(), url
    finally:
        process.stop()


def test_zenoh_robots_under_where_load_equal_sequential_replay(
    service: tuple[ServiceProcess, str], create_database: Callable[[str], str]
) -> None:
    """Every session applied once, each robot's in its order, the map as if applied one by one in sequence
    order, and every where-is of both planners answered (none failed, none hung) while the robots streamed."""
    process, url = service
    map_name = f"fleet-{uuid.uuid4().hex[:6]}"
    per_robot = robot_sessions(map_name, robots=ROBOTS, per_robot=PER_ROBOT, seed=3)
    run = run_fleet(process.url, process.zenoh_endpoint, per_robot, planners=2, rate_hz=10.0, timeout_s=120.0)
    finals = [r.final for mine in run.results for r in mine]
    assert all(f.applied_now for f in finals)
    assert sorted(f.change_set.sequence or 0 for f in finals) == list(range(1, ROBOTS * PER_ROBOT + 1))
    check_sequential(url, create_database("conc_zenoh_replay"), per_robot)
    for load in run.planners:
        assert load.latencies_ms and not load.errors, (load.transport, load.errors)

"""Sessions of several robots on one map applied at once by threads sharing one Ingestor."""

from __future__ import annotations

import threading
import uuid
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor

from graph_store import database
from lab.fleet.scenario import applied_order, fingerprint, ingestor, replay, robot_sessions
from service.ingest import IngestOutcome

ROBOTS = 4
PER_ROBOT = 3


def test_ingestor_concurrent_robots_equal_sequential_replay(create_database: Callable[[str], str]) -> None:
    """Four robots ingesting into one new map at once end where one-by-one application in sequence order ends."""
    map_name = f"shared-{uuid.uuid4().hex[:6]}"
    per_robot = robot_sessions(map_name, robots=ROBOTS, per_robot=PER_ROBOT, seed=1)
    url = create_database("conc_threads")
    database.upgrade(url)
    engine = database.make_engine(url, pool_size=ROBOTS)
    try:
        db = database.make_sessionmaker(engine)
        pipeline = ingestor(db)
        # Every robot's first session creates the map if it is not there yet: all of them race for it.
        start = threading.Barrier(ROBOTS, timeout=30)

        def robot(r: int) -> list[IngestOutcome]:
            start.wait()
            return [pipeline.ingest(data) for data in per_robot[r]]

        with ThreadPoolExecutor(ROBOTS) as pool:
            outcomes = [f.result(timeout=120) for f in [pool.submit(robot, r) for r in range(ROBOTS)]]
        assert all(o.applied_now for mine in outcomes for o in mine)
        order = applied_order(db, map_name)
        concurrent = fingerprint(db, map_name)
    finally:
        engine.dispose()

    # A robot's own sessions keep its order; between robots, the order is whoever took the map lock first.
    for r in range(ROBOTS):
        mine = [k for robot_name, k in order if robot_name == f"robot-{r}"]
        assert mine == [f"pass-{k}" for k in range(PER_ROBOT)]
    by_key = {(d.robot, d.session_id): d for mine in per_robot for d in mine}
    assert concurrent == replay(create_database("conc_replay"), [by_key[key] for key in order])
    # The sessions overlap enough that another order ends elsewhere: the comparison above can see a lost update.
    reordered = replay(create_database("conc_reorder"), [by_key[key] for key in reversed(order)])
    assert reordered["objects"] != concurrent["objects"]

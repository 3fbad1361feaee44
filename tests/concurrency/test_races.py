"""Races the map lock must win, each forced deterministically: the test holds a lock until the racers wait on it."""

from __future__ import annotations

import threading
import time
import uuid
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor

import pytest
from sqlalchemy import Engine, text
from sqlalchemy.orm import Session, sessionmaker

from graph_store import database, maps, sessions
from lab.fleet.scenario import ingestor, robot_sessions


@pytest.fixture
def scratch(create_database: Callable[[str], str]) -> Iterator[tuple[Engine, sessionmaker[Session]]]:
    """A migrated database of its own: these tests commit from several connections."""
    url = create_database("conc_races")
    database.upgrade(url)
    engine = database.make_engine(url, pool_size=4)
    yield engine, database.make_sessionmaker(engine)
    engine.dispose()


def _wait_for_lock_waiters(engine: Engine, count: int, deadline_s: float = 30.0) -> None:
    """Return once ``count`` other connections of this database are blocked on a lock (fail at the deadline)."""
    deadline = time.monotonic() + deadline_s
    with engine.connect() as connection:
        while time.monotonic() < deadline:
            waiting = connection.execute(
                text(
                    "SELECT count(*) FROM pg_stat_activity "
                    "WHERE datname = current_database() AND wait_event_type = 'Lock'"
                )
            ).scalar_one()
            if waiting >= count:
                return
            connection.rollback()
            threading.Event().wait(0.01)
    raise AssertionError(f"fewer than {count} connections were waiting on a lock by the deadline")


def test_ensure_map_created_concurrently_returns_the_one_map(scratch: tuple[Engine, sessionmaker[Session]]) -> None:
    """A second creator of a new map waits for the first one's transaction and gets its row, not a unique violation."""
    engine, db = scratch
    name = f"new-{uuid.uuid4().hex[:6]}"
    with db.begin() as first, ThreadPoolExecutor(1) as pool:
        created = maps.ensure_map(first, name=name, visual_threshold=0.5)

        def second() -> uuid.UUID:
            with db.begin() as s:
                return maps.ensure_map(s, name=name, visual_threshold=0.9).id

        racer = pool.submit(second)
        _wait_for_lock_waiters(engine, 1)
        first.commit()
        assert racer.result(timeout=30) == created.id
    with db.begin() as s:
        assert maps.get_map(s, map_id=created.id).visual_threshold == 0.5


def test_ingestor_finish_same_session_twice_at_once_applies_it_once(
    scratch: tuple[Engine, sessionmaker[Session]],
) -> None:
    """Two finishers of one session (a resent upload on two replicas) queue on the map lock; the second is a no-op."""
    engine, db = scratch
    pipeline = ingestor(db)
    data = robot_sessions(f"resent-{uuid.uuid4().hex[:6]}", robots=1, per_robot=1)[0][0]
    session_id = pipeline.store(data)
    with db.begin() as s:
        map_id = sessions.get_session(s, session_id=session_id).map_id
    with db.begin() as holder, ThreadPoolExecutor(2) as pool:
        maps.lock_map(holder, map_id=map_id)
        racers = [pool.submit(pipeline.finish, session_id) for _ in range(2)]
        _wait_for_lock_waiters(engine, 2)
        holder.commit()
        outcomes = [r.result(timeout=30) for r in racers]
    assert sorted(o.applied_now for o in outcomes) == [False, True]
    with db.begin() as s:
        assert maps.get_map(s, map_id=map_id).applied_sessions == 1


def test_ingestor_same_upload_twice_at_once_stores_and_applies_it_once(
    scratch: tuple[Engine, sessionmaker[Session]],
) -> None:
    """Two copies of one upload racing from the start open one session, store it in turn and apply it once."""
    engine, db = scratch
    pipeline = ingestor(db)
    data = robot_sessions(f"twice-{uuid.uuid4().hex[:6]}", robots=1, per_robot=1)[0][0]
    # The map and the robot exist already, so both copies go straight for the new session's row.
    warmup = pipeline.open_session(map_name=data.map_name, robot=data.robot, external_id="warmup", with_images=False)
    with db.begin() as holder, ThreadPoolExecutor(2) as pool:
        # A full row lock on the map holds both inserts at their foreign-key check, then lets them go together.
        holder.execute(text("SELECT 1 FROM map WHERE id = :id FOR UPDATE"), {"id": warmup.map_id})
        racers = [pool.submit(pipeline.ingest, data) for _ in range(2)]
        _wait_for_lock_waiters(engine, 2)
        holder.commit()
        outcomes = [r.result(timeout=30) for r in racers]
    assert outcomes[0].session_id == outcomes[1].session_id
    assert sorted(o.applied_now for o in outcomes) == [False, True]
    with db.begin() as s:
        assert maps.get_map(s, map_id=warmup.map_id).applied_sessions == 1
        observations = sessions.list_observations(s, session_id=outcomes[0].session_id)
    assert [o.symbol for o in observations] == sorted(o.symbol for o in data.objects)


def test_lock_map_held_new_session_of_map_opens_without_waiting(
    scratch: tuple[Engine, sessionmaker[Session]],
) -> None:
    """While one session is matched under the map lock, another robot can still open its session on that map."""
    _, db = scratch
    with db.begin() as s:
        map_id = maps.ensure_map(s, name=f"busy-{uuid.uuid4().hex[:6]}", visual_threshold=0.5).id
    with db.begin() as holder:
        maps.lock_map(holder, map_id=map_id)
        with db.begin() as other:
            # Fail fast instead of hanging if the insert's foreign-key check has to wait for the lock holder.
            other.execute(text("SET LOCAL lock_timeout = '5s'"))
            opened = sessions.ensure_session(other, map_id=map_id, robot="robot-b", external_id="pass-0")
        assert opened.map_id == map_id

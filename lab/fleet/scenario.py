"""Image-less robot sessions that overlap on one map, a sequential replay, and a fingerprint of a map's state.

Sessions carry objects with a class and a position only, so nothing loads an embedding model and matching is
by class and travel distance. Every session sees most of one shared set of objects, some of them moved, so the
result of applying a session depends on which sessions came before it: a lost update changes the fingerprint.
"""

from __future__ import annotations

from datetime import UTC, datetime, timedelta
from typing import Any

import numpy as np
from sqlalchemy import select
from sqlalchemy.orm import Session, sessionmaker

from graph_store import database, maps, queries, sessions
from graph_store.models import MappingSession, Robot, SessionStatus
from react_sg_client.session import ObjectNode, SessionData
from service.ingest import Ingestor
from service.views import ViewEmbedder

LABELS = ("chair", "table", "plant", "lamp")


def robot_sessions(map_name: str, *, robots: int, per_robot: int, seed: int = 0) -> list[list[SessionData]]:
    """``per_robot`` sessions for each of ``robots`` robots on ``map_name``; result[r] is robot r's, in order.

    A world of 16 objects in 4 classes; each session misses two of them, sees three moved by up to 1.5 m and
    sometimes one object nobody saw before.
    """
    rng = np.random.default_rng(seed)
    world = [(LABELS[i % len(LABELS)], rng.uniform(0.0, 12.0, size=3) * (1.0, 1.0, 0.1)) for i in range(16)]
    start = datetime(2025, 1, 1, tzinfo=UTC)
    out: list[list[SessionData]] = []
    for r in range(robots):
        mine = []
        for k in range(per_robot):
            missing = set(rng.choice(len(world), size=2, replace=False).tolist())
            moved = set(rng.choice(len(world), size=3, replace=False).tolist())
            objects = []
            for i, (label, position) in enumerate(world):
                if i in missing:
                    continue
                offset = rng.uniform(-1.5, 1.5, size=3) * (1.0, 1.0, 0.0) if i in moved else rng.normal(0, 0.02, 3)
                objects.append(ObjectNode(symbol=f"O({i})", semantic_label=label, position=position + offset))
            if rng.random() < 0.5:
                label = LABELS[int(rng.integers(len(LABELS)))]
                objects.append(ObjectNode(symbol="O(99)", semantic_label=label, position=rng.uniform(0, 12, 3)))
            mine.append(
                SessionData(
                    map_name=map_name,
                    robot=f"robot-{r}",
                    session_id=f"pass-{k}",
                    started_at=start + timedelta(hours=k, minutes=r),
                    objects=tuple(objects),
                )
            )
        out.append(mine)
    return out


def ingestor(db: sessionmaker[Session]) -> Ingestor:
    """An ingestion pipeline like the service's; image-less sessions never load its model."""
    return Ingestor(db, ViewEmbedder("efficientnet-lite0"), default_visual_threshold=0.45)


def applied_order(db: sessionmaker[Session], map_name: str) -> list[tuple[str, str]]:
    """(robot, session id) of every session of the map, in the order of the sequence it was applied with."""
    with db.begin() as s:
        found = maps.find_map_by_name(s, name=map_name)
        assert found is not None
        infos = sessions.list_sessions(s, map_id=found.id)
    assert all(i.status is SessionStatus.APPLIED for i in infos), [(i.robot, i.external_id, i.status) for i in infos]
    assert [i.sequence for i in infos] == list(range(1, len(infos) + 1))
    return [(i.robot, i.external_id) for i in infos]


def replay(url: str, ordered: list[SessionData]) -> Any:
    """The fingerprint of a fresh database after ingesting ``ordered`` one by one."""
    database.upgrade(url)
    engine = database.make_engine(url, pool_size=1)
    try:
        db = database.make_sessionmaker(engine)
        pipeline = ingestor(db)
        for data in ordered:
            pipeline.ingest(data)
        return fingerprint(db, ordered[0].map_name)
    finally:
        engine.dispose()


def _position(values: tuple[float, float, float]) -> tuple[float, ...]:
    return tuple(round(v, 9) for v in values)


def fingerprint(db: sessionmaker[Session], map_name: str) -> Any:
    """Everything about the map that does not depend on generated ids: sessions in order, objects, histories.

    Each object is described by its class, state, position and every session's verdict on it (sequence,
    state, position, the observation symbol), so two maps built by the same sessions in the same order have
    equal fingerprints however their ids were drawn.
    """
    with db.begin() as s:
        found = maps.find_map_by_name(s, name=map_name)
        assert found is not None
        infos = sessions.list_sessions(s, map_id=found.id)
        order = [(i.sequence, i.robot, i.external_id) for i in infos]
        counts = [
            (c.matched_count, c.absent_count, c.new_count, c.unobserved_count)
            for c in (queries.get_change_set(s, session_id=i.id) for i in infos)
        ]
        objects = []
        for obj in queries.list_objects(s, map_id=found.id):
            history = tuple(
                (h.sequence, h.state.value, _position(h.position), h.observation_symbol)
                for h in queries.get_object_history(s, object_id=obj.id)
            )
            objects.append((obj.semantic_label, obj.state.value, _position(obj.position), history))
        clusters = sorted((c.semantic_label, len(c.member_ids)) for c in queries.list_clusters(s, map_id=found.id))
        # The robot rows behind the map's sessions (the table is shared by every map of the database).
        mine = select(MappingSession.robot_id).where(MappingSession.map_id == found.id)
        robots = s.scalars(select(Robot.name).where(Robot.id.in_(mine)).order_by(Robot.name)).all()
    return {
        "applied_sessions": found.applied_sessions,
        "order": order,
        "counts": counts,
        "objects": sorted(objects),
        "clusters": clusters,
        "robots": list(robots),
    }

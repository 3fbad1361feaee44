"""The change-set read model: one projection of a session's change set, whichever transport asks.

A change set is read from its audit record once applied (:func:`stored_change_set`), or projected from the
matcher's result while it is in memory: a provisional one of an open session, or the one a session was just
applied with (:func:`computed_change_set`, which gives what :func:`stored_change_set` reads back, without
reading it back). Both go through :func:`_project`, so HTTP and zenoh answer the same document.
"""

from __future__ import annotations

import uuid
from collections.abc import Sequence

from sqlalchemy.orm import Session

from graph_store import queries
from graph_store.models import DecisionKindDb
from graph_store.records import AppliedChangeSet, DecisionInfo
from matcher import ChangeSet
from react_sg_client.schemas import ChangeSetRead, MatchedRead, NewRead


def _project(
    session_id: uuid.UUID,
    *,
    sequence: int | None,
    visual_threshold: float,
    visual_scale: float | None,
    total_travel_distance: float,
    decisions: Sequence[DecisionInfo],
) -> ChangeSetRead:
    """The read model of a change set from its decisions, in their order (provisional: ``sequence`` None)."""
    matched, new, absent, unobserved = [], [], [], []
    for d in decisions:
        reason = d.reason or None
        if d.kind is DecisionKindDb.MATCHED and d.object_id is not None:
            matched.append(
                MatchedRead(
                    object_id=d.object_id,
                    observation=d.observation_symbol or "",
                    travel_distance=d.travel_distance or 0.0,
                    visual_distance=d.visual_distance,
                    size_difference=d.size_difference,
                    unmatched_cost=d.unmatched_cost,
                    novelty=d.novelty,
                    reason=reason,
                )
            )
        elif d.kind is DecisionKindDb.NEW:
            new.append(
                NewRead(
                    object_id=d.object_id,
                    observation=d.observation_symbol or "",
                    visual_distance=d.visual_distance,
                    size_difference=d.size_difference,
                    unmatched_cost=d.unmatched_cost,
                    nearest_travel_distance=d.nearest_travel_distance,
                    novelty=d.novelty,
                    reason=reason,
                )
            )
        elif d.kind is DecisionKindDb.ABSENT and d.object_id is not None:
            absent.append(d.object_id)
        elif d.kind is DecisionKindDb.UNOBSERVED and d.object_id is not None:
            unobserved.append(d.object_id)
    return ChangeSetRead(
        session_id=session_id,
        provisional=sequence is None,
        sequence=sequence,
        visual_threshold=visual_threshold,
        visual_scale=visual_scale,
        matched=matched,
        absent=absent,
        new=new,
        unobserved=unobserved,
        total_travel_distance=total_travel_distance,
    )


def stored_change_set(db: Session, session_id: uuid.UUID) -> ChangeSetRead:
    """An applied change set, from its audit record (raises NotFoundError when the session has none)."""
    summary = queries.get_change_set(db, session_id=session_id)
    return _project(
        session_id,
        sequence=summary.sequence,
        visual_threshold=summary.visual_threshold,
        visual_scale=summary.visual_scale,
        total_travel_distance=summary.total_travel_distance,
        decisions=queries.list_decisions(db, session_id=session_id),
    )


def computed_change_set(
    session_id: uuid.UUID, change_set: ChangeSet, applied: AppliedChangeSet | None = None
) -> ChangeSetRead:
    """The read model of a matcher result: provisional (new objects have no identity yet) until ``applied``.

    Decisions become the records :func:`graph_store.changes.apply_change_set` stores for them, so an applied
    result reads exactly as :func:`stored_change_set` reads it back.
    """
    new_ids = {} if applied is None else applied.object_ids
    decisions = [
        DecisionInfo(
            kind=DecisionKindDb(d.kind.value),
            observation_symbol=d.observation_id,
            object_id=uuid.UUID(d.object_id) if d.object_id else new_ids.get(d.observation_id or ""),
            visual_distance=d.visual_distance,
            travel_distance=d.travel_distance,
            cost=d.cost,
            reason=d.reason,
            size_difference=d.size_difference,
            unmatched_cost=d.unmatched_cost,
            nearest_travel_distance=d.nearest_travel_distance,
            novelty=d.novelty,
        )
        for d in change_set.decisions
    ]
    return _project(
        session_id,
        sequence=None if applied is None else applied.sequence,
        visual_threshold=change_set.visual_threshold,
        visual_scale=change_set.visual_scale,
        total_travel_distance=change_set.total_travel_distance,
        decisions=decisions,
    )

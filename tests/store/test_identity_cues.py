"""react-sg's cues in the store: object extents kept from boxes, and every decision's audit numbers stored."""

from __future__ import annotations

import uuid
from dataclasses import replace

import numpy as np
import pytest
from sqlalchemy.orm import Session

from graph_store import changes, maps, queries, sessions
from graph_store.models import DecisionKindDb
from graph_store.records import ObservationRecord
from matcher import BoundingBox, MatchParameters, Observation, match_session

CHAIR = (0.45, 0.45, 0.9)


def _record(symbol: str, x: float, y: float = 0.0) -> ObservationRecord:
    half = np.asarray(CHAIR) / 2
    centre = np.array([x, y, 0.45])
    low, high = centre - half, centre + half
    return ObservationRecord(
        symbol=symbol,
        semantic_label="chair",
        position=(x, y, 0.45),
        bbox_min=(float(low[0]), float(low[1]), float(low[2])),
        bbox_max=(float(high[0]), float(high[1]), float(high[2])),
        embedding=np.array([1.0, 0, 0, 0], dtype=np.float32),
        view_count=2,
    )


def _observations(records: list[ObservationRecord]) -> list[Observation]:
    """The matcher's view of the records (what service.convert does, without importing the service)."""
    return [
        Observation(
            id=r.symbol,
            semantic_label=r.semantic_label,
            position=np.asarray(r.position, dtype=np.float64),
            embedding=np.asarray(r.embedding, dtype=np.float64),
            view_count=r.view_count,
            bbox=BoundingBox(
                np.asarray(r.bbox_min, dtype=np.float64),
                np.asarray(r.bbox_max, dtype=np.float64),
                None if r.bbox_oriented_size is None else np.asarray(r.bbox_oriented_size, dtype=np.float64),
            ),
        )
        for r in records
    ]


def _apply(db: Session, map_id: uuid.UUID, name: str, records: list[ObservationRecord]) -> uuid.UUID:
    session_id = sessions.ensure_session(db, map_id=map_id, robot="spot", external_id=name).id
    sessions.replace_observations(db, session_id=session_id, observations=records)
    params = MatchParameters(unmatched_cost=1.5, size_tolerance=0.2)  # the record is tested, not the defaults
    change_set = match_session(_observations(records), changes.get_map_state(db, map_id=map_id), params)
    changes.apply_change_set(db, session_id=session_id, change_set=change_set)
    return session_id


def test_apply_change_set_react_sg_cues_stored_and_read_back(db: Session) -> None:
    """Objects keep their box's extent; a twin added 5 m away is New with its cost and distance on record."""
    model = maps.ensure_embedding_model(db, name="test-model", version="cues", dim=4)
    lab = maps.add_map(db, name="cues", visual_threshold=0.5, embedding_model_id=model.id)
    _apply(db, lab.id, "s1", [_record("O(1)", 0.0), _record("O(2)", 1.0), _record("O(3)", 2.0)])
    state = changes.get_map_state(db, map_id=lab.id)
    assert all(o.extent is not None and np.allclose(o.extent, CHAIR) for o in state.objects)

    s2 = _apply(db, lab.id, "s2", [_record("O(1)", 0.1), _record("O(2)", 1.1), _record("O(7)", 2.0, 5.0)])
    decisions = {d.kind: d for d in queries.list_decisions(db, session_id=s2)}
    new, absent = decisions[DecisionKindDb.NEW], decisions[DecisionKindDb.ABSENT]
    matched = decisions[DecisionKindDb.MATCHED]
    assert new.observation_symbol == "O(7)" and new.nearest_travel_distance == pytest.approx(5.0)
    assert new.unmatched_cost == absent.unmatched_cost == matched.unmatched_cost == 1.5
    assert matched.size_difference == pytest.approx(0.0) and "Absent" in new.reason


def test_apply_change_set_whitened_keeps_visual_scale_raw_keeps_none(db: Session) -> None:
    """A change set matched with viewpoint whitening keeps its σ (γ and every V are in its units); one matched
    on raw distances reads back None."""
    model = maps.ensure_embedding_model(db, name="test-model", version="sigma", dim=4)
    lab = maps.add_map(db, name="sigma", visual_threshold=0.5, embedding_model_id=model.id)
    records = [_record("O(1)", 0.0), _record("O(2)", 1.0), _record("O(3)", 2.0)]
    rng = np.random.default_rng(7)
    base = [np.array([1.0, 0, 0, 0]), np.array([0, 1.0, 0, 0]), np.array([0, 0, 1.0, 0])]
    whitened = [
        replace(o, view_embeddings=centre + 0.05 * rng.standard_normal((8, 4)))
        for o, centre in zip(_observations(records), base, strict=True)
    ]
    params = MatchParameters(whitening=3.0, calibrated_threshold=1.25)
    first = sessions.ensure_session(db, map_id=lab.id, robot="spot", external_id="s1").id
    sessions.replace_observations(db, session_id=first, observations=records)
    change_set = match_session(whitened, changes.get_map_state(db, map_id=lab.id), params)
    assert change_set.visual_scale is not None and change_set.visual_scale > 0
    changes.apply_change_set(db, session_id=first, change_set=change_set)
    assert queries.get_change_set(db, session_id=first).visual_scale == pytest.approx(change_set.visual_scale)

    raw = _apply(db, lab.id, "s2", [_record("O(1)", 0.1), _record("O(2)", 1.1), _record("O(3)", 2.1)])
    assert queries.get_change_set(db, session_id=raw).visual_scale is None


def _mug(symbol: str, x: float, own: tuple[float, float, float]) -> ObservationRecord:
    """A mug-sized record on a table at ``x`` whose oriented box has sides ``own`` (axis-aligned: a 0.15 m cube)."""
    return replace(
        _record(symbol, x),
        semantic_label="mug",
        position=(x, 0.0, 0.8),
        bbox_min=(x - 0.075, -0.075, 0.74),
        bbox_max=(x + 0.075, 0.075, 0.86),
        bbox_oriented_size=own,
    )


def test_apply_change_set_oriented_sides_kept_cup_where_mug_stood_is_new(db: Session) -> None:
    """Observations keep their boxes' oriented sides and objects take them; a cup where a mug stood, of the same
    axis-aligned box but a shorter footprint, is New next to the mug that moved, on record with its size
    difference."""
    model = maps.ensure_embedding_model(db, name="test-model", version="oriented", dim=4)
    lab = maps.add_map(db, name="oriented", visual_threshold=0.5, embedding_model_id=model.id)
    mug, cup = (0.165, 0.12, 0.12), (0.12, 0.12, 0.12)
    first = _apply(db, lab.id, "s1", [_mug("O(1)", 0.0, mug), _mug("O(2)", 2.0, mug)])
    stored = sessions.list_observations(db, session_id=first, with_views=False)
    assert [r.bbox_oriented_size for r in stored] == [mug, mug]
    state = changes.get_map_state(db, map_id=lab.id)
    assert all(o.oriented_size is not None and np.allclose(o.oriented_size, mug) for o in state.objects)

    s2 = _apply(db, lab.id, "s2", [_mug("O(1)", 0.02, cup), _mug("O(2)", 2.0, mug), _mug("O(3)", 1.0, mug)])
    decisions = {d.observation_symbol: d for d in queries.list_decisions(db, session_id=s2) if d.observation_symbol}
    assert decisions["O(1)"].kind == DecisionKindDb.NEW
    assert decisions["O(1)"].size_difference == pytest.approx(0.045 / 0.165)
    assert decisions["O(3)"].kind == decisions["O(2)"].kind == DecisionKindDb.MATCHED

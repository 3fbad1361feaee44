"""Repository functions against a real Postgres: sessions, atomic change sets, history, as_of, vector search."""

from __future__ import annotations

import dataclasses
import uuid
from datetime import UTC, datetime, timedelta

import numpy as np
import pytest
from sqlalchemy import func, select, text
from sqlalchemy.orm import Session

from graph_store import changes, maps, queries, sessions
from graph_store.errors import ConflictError, InvalidDataError, NotFoundError
from graph_store.models import (
    ChangeSetRow,
    Frame,
    MapObjectRow,
    ObjectStateDb,
    PositionHistory,
    Provenance,
    SessionStatus,
    View,
)
from graph_store.models import Decision as DecisionRow
from graph_store.records import (
    AttributeWrite,
    EdgeRecord,
    FrameRecord,
    MapInfo,
    ObservationRecord,
    SceneNodeRecord,
    ViewRecord,
)
from matcher import ChangeSet, ClusterUpdate, Decision, DecisionKind, Match, NewObject

DIM = 4


def _vector(*values: float) -> np.ndarray:
    return np.array(values, dtype=np.float32)


def _map(db: Session, name: str = "lab", dim: int = DIM) -> MapInfo:
    model = maps.ensure_embedding_model(db, name="test-model", version=f"v{dim}", dim=dim)
    return maps.add_map(db, name=name, visual_threshold=0.5, embedding_model_id=model.id)


def _observation(
    symbol: str, x: float, label: str = "chair", embedding: tuple[float, ...] = (1, 0, 0, 0)
) -> ObservationRecord:
    return ObservationRecord(
        symbol=symbol, semantic_label=label, position=(x, 0.0, 0.0), embedding=_vector(*embedding), view_count=2
    )


def _open_session(db: Session, map_id: uuid.UUID, name: str, observations: list[ObservationRecord]) -> uuid.UUID:
    info = sessions.ensure_session(db, map_id=map_id, robot="spot", external_id=name)
    sessions.replace_observations(db, session_id=info.id, observations=observations)
    return info.id


def _first_session(db: Session, map_id: uuid.UUID) -> tuple[uuid.UUID, dict[str, uuid.UUID]]:
    """Session 1 of a map with two identical chairs and a table, all new."""
    session_id = _open_session(
        db,
        map_id,
        "s1",
        [_observation("O(1)", 0.0), _observation("O(2)", 2.0), _observation("O(3)", 5.0, "table", (0, 1, 0, 0))],
    )
    change_set = ChangeSet(
        matched=(),
        absent=(),
        new=(NewObject("O(1)", "new:0"), NewObject("O(2)", "new:0"), NewObject("O(3)", "new:1")),
        unobserved=(),
        clusters=(
            ClusterUpdate("new:0", None, "chair", ("O(1)", "O(2)"), np.array([1.0, 0, 0, 0]), 4, None),
            ClusterUpdate("new:1", None, "table", ("O(3)",), np.array([0, 1.0, 0, 0]), 2, None),
        ),
        visual_threshold=0.5,
        decisions=(Decision(DecisionKind.NEW, "O(1)", None, reason="no cluster of its class"),),
    )
    applied = changes.apply_change_set(db, session_id=session_id, change_set=change_set)
    return session_id, dict(applied.object_ids)


def test_add_map_duplicate_name_raises_conflict(db: Session) -> None:
    """A second map with the same name is a conflict, not a second row."""
    _map(db)
    with pytest.raises(ConflictError, match="lab"):
        _map(db)


def test_get_map_unknown_id_raises_not_found(db: Session) -> None:
    """Asking for a map that does not exist names its id."""
    missing = uuid.uuid4()
    with pytest.raises(NotFoundError, match=str(missing)):
        maps.get_map(db, map_id=missing)


def test_ensure_session_twice_same_robot_and_name_one_session(db: Session) -> None:
    """A robot opening the same session twice on a map gets the one session back, with its first values."""
    lab = _map(db)
    first = sessions.ensure_session(db, map_id=lab.id, robot="spot", external_id="s1", parameters={"planar": True})
    again = sessions.ensure_session(db, map_id=lab.id, robot="spot", external_id="s1")
    assert again == first and again.parameters == {"planar": True}
    assert [s.id for s in sessions.list_sessions(db, map_id=lab.id)] == [first.id]


def test_replace_observations_wrong_dimension_raises_naming_observation(db: Session) -> None:
    """An embedding whose size differs from the map's model is refused, naming the observation."""
    lab = _map(db)
    info = sessions.ensure_session(db, map_id=lab.id, robot="spot", external_id="s1")
    bad = _observation("O(7)", 0.0, embedding=(1, 0, 0))
    with pytest.raises(InvalidDataError, match=r"O\(7\).*dimension 3.*4"):
        sessions.replace_observations(db, session_id=info.id, observations=[bad])


def test_replace_observations_nan_position_raises(db: Session) -> None:
    """A NaN position never reaches the table."""
    lab = _map(db)
    info = sessions.ensure_session(db, map_id=lab.id, robot="spot", external_id="s1")
    bad = ObservationRecord(symbol="O(1)", semantic_label="chair", position=(float("nan"), 0.0, 0.0))
    with pytest.raises(InvalidDataError, match="position"):
        sessions.replace_observations(db, session_id=info.id, observations=[bad])


def test_session_graph_with_frames_views_and_layers_round_trips(db: Session) -> None:
    """Frames, observations with views, places, rooms and edges come back exactly as stored."""
    lab = _map(db)
    info = sessions.ensure_session(db, map_id=lab.id, robot="spot", external_id="s1")
    frame = FrameRecord(
        external_id="f0", width=4, height=2, media_type="image/png", image=b"\x89PNG...", camera_pose=tuple(range(16))
    )
    assert sessions.add_frames(db, session_id=info.id, frames=[frame, frame]) == 1  # the resend is skipped
    view = ViewRecord(frame_external_id="f0", mask_box=(0, 0, 2, 2), mask=b"\xf0", embedding=_vector(1, 0, 0, 0))
    observation = ObservationRecord(
        symbol="O(1)",
        semantic_label="chair",
        position=(1.0, 2.0, 0.5),
        bbox_min=(0.5, 1.5, 0.0),
        bbox_max=(1.5, 2.5, 1.0),
        embedding=_vector(1, 0, 0, 0),
        view_count=1,
        attributes={"color": "red"},
        views=(view,),
    )
    sessions.replace_observations(db, session_id=info.id, observations=[observation])
    nodes = [
        SceneNodeRecord(layer=3, symbol="P(1)", position=(1.0, 2.0, 0.0)),
        SceneNodeRecord(layer=4, symbol="R(0)", position=(0.0, 0.0, 0.0), semantic_label="kitchen"),
        SceneNodeRecord(layer=5, symbol="B(0)", position=(0.0, 0.0, 0.0)),
    ]
    edges = [EdgeRecord("O(1)", "P(1)"), EdgeRecord("P(1)", "R(0)", weight=0.5), EdgeRecord("R(0)", "P(1)")]
    sessions.replace_graph(db, session_id=info.id, nodes=nodes, edges=edges)

    graph = sessions.get_session_graph(db, session_id=info.id)
    (stored,) = graph.observations
    assert stored.symbol == "O(1)" and stored.position == (1.0, 2.0, 0.5) and stored.bbox_max == (1.5, 2.5, 1.0)
    assert stored.attributes == {"color": "red"}
    assert stored.views[0].mask == b"\xf0" and stored.views[0].mask_box == (0, 0, 2, 2)
    np.testing.assert_array_equal(stored.views[0].embedding, view.embedding)
    assert [n.symbol for n in graph.nodes] == ["P(1)", "R(0)", "B(0)"]
    assert [(e.source, e.target, e.weight) for e in graph.edges] == [("O(1)", "P(1)", None), ("P(1)", "R(0)", 0.5)]
    assert sessions.get_frame(db, session_id=info.id, external_id="f0") == frame


def test_view_on_unknown_frame_raises_naming_frame(db: Session) -> None:
    """A view may only point at a frame the session sent."""
    lab = _map(db)
    info = sessions.ensure_session(db, map_id=lab.id, robot="spot", external_id="s1")
    view = ViewRecord(frame_external_id="nope", mask_box=(0, 0, 1, 1), mask=b"\x80")
    observation = ObservationRecord(symbol="O(1)", semantic_label="chair", position=(0.0, 0.0, 0.0), views=(view,))
    with pytest.raises(InvalidDataError, match="nope"):
        sessions.replace_observations(db, session_id=info.id, observations=[observation])


def test_apply_change_set_new_objects_creates_objects_clusters_history(db: Session) -> None:
    """Applying session 1 creates one object per observation, their clusters, history rows, sequence 1."""
    lab = _map(db)
    session_id, object_ids = _first_session(db, lab.id)
    state = changes.get_map_state(db, map_id=lab.id)
    assert len(state.objects) == 3 and len(state.clusters) == 2
    chair_clusters = {o.cluster_id for o in state.objects if o.semantic_label == "chair"}
    assert len(chair_clusters) == 1
    info = sessions.get_session(db, session_id=session_id)
    assert info.status is SessionStatus.APPLIED and info.sequence == 1
    history = queries.get_object_history(db, object_id=object_ids["O(1)"])
    assert [(h.sequence, h.state, h.observation_symbol) for h in history] == [(1, ObjectStateDb.PRESENT, "O(1)")]
    assert queries.get_change_set(db, session_id=session_id).new_count == 3


def test_get_object_history_unknown_object_raises_not_found(db: Session) -> None:
    """The history of an object that does not exist is refused naming its id, not answered empty."""
    _first_session(db, _map(db).id)
    missing = uuid.uuid4()
    with pytest.raises(NotFoundError, match=str(missing)):
        queries.get_object_history(db, object_id=missing)


def test_apply_change_set_second_session_moves_matches_and_marks_absent(db: Session) -> None:
    """Session 2: a moved chair keeps its identity, the other chair is absent, a new table joins a cluster."""
    lab = _map(db)
    _, ids = _first_session(db, lab.id)
    state = changes.get_map_state(db, map_id=lab.id)
    chair_cluster = next(o.cluster_id for o in state.objects if o.semantic_label == "chair")
    table_cluster = next(o.cluster_id for o in state.objects if o.semantic_label == "table")
    s2 = _open_session(
        db,
        lab.id,
        "s2",
        [
            _observation("O(1)", 0.5),
            _observation("O(9)", 9.0, "table", (0, 1, 0, 0)),
            _observation("O(3)", 5.0, "table", (0, 1, 0, 0)),
        ],
    )
    change_set = ChangeSet(
        matched=(Match("O(1)", str(ids["O(2)"]), 1.5, 0.0), Match("O(3)", str(ids["O(3)"]), 0.0, 0.0)),
        absent=(str(ids["O(1)"]),),
        new=(NewObject("O(9)", table_cluster),),
        unobserved=(),
        clusters=(
            ClusterUpdate(chair_cluster, chair_cluster, "chair", ("O(1)",), np.array([1.0, 0, 0, 0]), 6, 0.0),
            ClusterUpdate(table_cluster, table_cluster, "table", ("O(3)", "O(9)"), np.array([0, 1.0, 0, 0]), 6, 0.0),
        ),
        visual_threshold=0.5,
        decisions=(Decision(DecisionKind.MATCHED, "O(1)", str(ids["O(2)"]), 0.0, 1.5, 1.5),),
    )
    attribute = AttributeWrite(key="clip", vector=_vector(0.1, 0.2, 0.3), observation_symbol="O(1)")
    applied = changes.apply_change_set(db, session_id=s2, change_set=change_set, attributes=[attribute])

    moved = queries.get_object(db, object_id=ids["O(2)"])
    assert moved.position == (0.5, 0.0, 0.0) and moved.state is ObjectStateDb.PRESENT
    assert moved.last_seen_session_id == s2
    assert queries.get_object(db, object_id=ids["O(1)"]).state is ObjectStateDb.ABSENT
    new_table = queries.get_object(db, object_id=applied.object_ids["O(9)"])
    assert str(new_table.cluster_id) == table_cluster
    (clip,) = queries.list_attributes(db, object_id=ids["O(2)"])
    assert clip.key == "clip" and clip.provenance is Provenance.MEASURED and clip.source_session_id == s2
    assert [h.state for h in queries.get_object_history(db, object_id=ids["O(1)"])] == [
        ObjectStateDb.PRESENT,
        ObjectStateDb.ABSENT,
    ]
    summary = queries.get_change_set(db, session_id=s2)
    assert (summary.sequence, summary.matched_count, summary.absent_count, summary.new_count) == (2, 2, 1, 1)
    assert summary.total_travel_distance == pytest.approx(1.5)
    decisions = select(func.count()).select_from(DecisionRow).where(DecisionRow.change_set_id == summary.id)
    assert db.scalar(decisions) == 1


def test_apply_change_set_failure_half_way_leaves_nothing_behind(db: Session) -> None:
    """An error after some writes (unknown object in `absent`) rolls the whole change set back."""
    lab = _map(db)
    _, ids = _first_session(db, lab.id)
    state = changes.get_map_state(db, map_id=lab.id)
    chair_cluster = next(o.cluster_id for o in state.objects if o.semantic_label == "chair")
    s2 = _open_session(db, lab.id, "s2", [_observation("O(1)", 7.0), _observation("O(5)", 8.0)])
    before = {
        "history": db.scalar(select(func.count()).select_from(PositionHistory)),
        "objects": db.scalar(select(func.count()).select_from(MapObjectRow)),
        "change_sets": db.scalar(select(func.count()).select_from(ChangeSetRow)),
    }
    change_set = ChangeSet(
        matched=(Match("O(1)", str(ids["O(1)"]), 7.0, 0.0),),
        absent=(str(uuid.uuid4()),),  # not an object of this map: fails after the match was written
        new=(NewObject("O(5)", "new:0"),),
        unobserved=(),
        clusters=(ClusterUpdate(chair_cluster, chair_cluster, "chair", ("O(1)",), np.array([0.0, 0, 0, 1]), 99, 0.0),),
        visual_threshold=0.5,
    )
    with pytest.raises(InvalidDataError, match="lacks"), db.begin_nested():
        changes.apply_change_set(db, session_id=s2, change_set=change_set)
    db.expire_all()
    assert queries.get_object(db, object_id=ids["O(1)"]).position == (0.0, 0.0, 0.0)
    assert sessions.get_session(db, session_id=s2).status is SessionStatus.OPEN
    after = {
        "history": db.scalar(select(func.count()).select_from(PositionHistory)),
        "objects": db.scalar(select(func.count()).select_from(MapObjectRow)),
        "change_sets": db.scalar(select(func.count()).select_from(ChangeSetRow)),
    }
    assert after == before
    cluster = next(c for c in changes.get_map_state(db, map_id=lab.id).clusters if c.id == chair_cluster)
    assert cluster.view_count == 4


def test_apply_change_set_twice_raises_conflict(db: Session) -> None:
    """A session's change set is applied once; a second apply is a conflict."""
    lab = _map(db)
    session_id, _ = _first_session(db, lab.id)
    empty = ChangeSet(matched=(), absent=(), new=(), unobserved=(), clusters=(), visual_threshold=0.5)
    with pytest.raises(ConflictError, match="applied"):
        changes.apply_change_set(db, session_id=session_id, change_set=empty)


def _applied_at(db: Session, session_id: uuid.UUID, when: datetime) -> None:
    db.execute(text("UPDATE session SET applied_at = :t WHERE id = :id"), {"t": when, "id": session_id})


def test_list_objects_as_of_time_and_session_gives_past_state(db: Session) -> None:
    """as_of a time or a session returns positions and states as they were then; later objects do not exist."""
    lab = _map(db)
    s1, ids = _first_session(db, lab.id)
    s2 = _open_session(db, lab.id, "s2", [_observation("O(1)", 3.0), _observation("O(4)", 4.0, "lamp")])
    state = changes.get_map_state(db, map_id=lab.id)
    chair_cluster = next(o.cluster_id for o in state.objects if o.semantic_label == "chair")
    change_set = ChangeSet(
        matched=(Match("O(1)", str(ids["O(1)"]), 3.0, 0.0),),
        absent=(str(ids["O(2)"]),),
        new=(NewObject("O(4)", "new:0"),),
        unobserved=(str(ids["O(3)"]),),
        clusters=(
            ClusterUpdate(chair_cluster, chair_cluster, "chair", ("O(1)",), np.array([1.0, 0, 0, 0]), 6, 0.0),
            ClusterUpdate("new:0", None, "lamp", ("O(4)",), np.array([0, 0, 1.0, 0]), 2, None),
        ),
        visual_threshold=0.5,
    )
    changes.apply_change_set(db, session_id=s2, change_set=change_set)
    t1 = datetime(2026, 1, 1, tzinfo=UTC)
    _applied_at(db, s1, t1)
    _applied_at(db, s2, t1 + timedelta(days=7))

    then = {o.id: o for o in queries.list_objects(db, map_id=lab.id, as_of=t1 + timedelta(days=1))}
    assert set(then) == set(ids.values())
    assert then[ids["O(1)"]].position == (0.0, 0.0, 0.0) and then[ids["O(2)"]].state is ObjectStateDb.PRESENT
    by_session = {o.id: o for o in queries.list_objects(db, map_id=lab.id, as_of_session=s1)}
    assert by_session == then
    now = {o.id: o for o in queries.list_objects(db, map_id=lab.id)}
    assert len(now) == 4 and now[ids["O(1)"]].position == (3.0, 0.0, 0.0)
    assert now[ids["O(3)"]].state is ObjectStateDb.UNOBSERVED
    assert queries.list_objects(db, map_id=lab.id, as_of=t1 - timedelta(days=1)) == []
    present_chairs = queries.list_objects(db, map_id=lab.id, semantic_label="chair", states=(ObjectStateDb.PRESENT,))
    assert [o.id for o in present_chairs] == [ids["O(1)"]]
    in_box = queries.list_objects(db, map_id=lab.id, region=((2.5, -1.0, -1.0), (4.5, 1.0, 1.0)))
    assert {o.semantic_label for o in in_box} == {"chair", "lamp"}


def test_list_objects_as_of_every_session_equals_history_oracle(db: Session) -> None:
    """As of each of many sessions, every object stands where its latest history entry up to then put it."""
    lab = _map(db)
    first, ids = _first_session(db, lab.id)
    rng = np.random.default_rng(7)
    applied = [first]
    for k in range(2, 12):
        # Each object, by chance, moves (matched), goes absent or is not covered: histories of uneven shapes.
        fate = {symbol: str(rng.choice(["matched", "absent", "unobserved"])) for symbol in ids}
        seen = [s for s in ids if fate[s] == "matched"]
        moved = {s: float(rng.uniform(-5, 5)) for s in seen}
        session_id = _open_session(db, lab.id, f"s{k}", [_observation(s, moved[s]) for s in seen])
        change_set = ChangeSet(
            matched=tuple(Match(s, str(ids[s]), abs(moved[s]), 0.0) for s in seen),
            absent=tuple(str(ids[s]) for s in ids if fate[s] == "absent"),
            new=(),
            unobserved=tuple(str(ids[s]) for s in ids if fate[s] == "unobserved"),
            clusters=(),
            visual_threshold=0.5,
        )
        changes.apply_change_set(db, session_id=session_id, change_set=change_set)
        applied.append(session_id)
    histories = {i: queries.get_object_history(db, object_id=i) for i in ids.values()}
    for sequence, session_id in enumerate(applied, start=1):
        expected = {}
        for object_id, history in histories.items():
            upto = [h for h in history if h.sequence <= sequence]
            present = [h for h in upto if h.state is ObjectStateDb.PRESENT]
            expected[object_id] = (upto[-1].state, upto[-1].position, present[-1].session_id if present else first)
        found = queries.list_objects(db, map_id=lab.id, as_of_session=session_id)
        assert [o.id for o in found] == sorted(expected), sequence
        assert {o.id: (o.state, o.position, o.last_seen_session_id) for o in found} == expected, sequence


def test_find_room_object_through_place_returns_room(db: Session) -> None:
    """An object linked to a place that belongs to a room is in that room."""
    lab = _map(db)
    info = sessions.ensure_session(db, map_id=lab.id, robot="spot", external_id="s1")
    sessions.replace_observations(db, session_id=info.id, observations=[_observation("O(1)", 0.0)])
    sessions.replace_graph(
        db,
        session_id=info.id,
        nodes=[
            SceneNodeRecord(layer=3, symbol="P(1)", position=(0.0, 0.0, 0.0)),
            SceneNodeRecord(layer=4, symbol="R(2)", position=(0.0, 0.0, 0.0), semantic_label="kitchen"),
        ],
        edges=[EdgeRecord("P(1)", "O(1)"), EdgeRecord("R(2)", "P(1)")],
    )
    change_set = ChangeSet(
        matched=(),
        absent=(),
        new=(NewObject("O(1)", "new:0"),),
        unobserved=(),
        clusters=(ClusterUpdate("new:0", None, "chair", ("O(1)",), None, 1, None),),
        visual_threshold=0.5,
    )
    applied = changes.apply_change_set(db, session_id=info.id, change_set=change_set)
    room = queries.find_room(db, object_id=applied.object_ids["O(1)"])
    assert room is not None and room.symbol == "R(2)" and room.semantic_label == "kitchen"


def _objects_at(db: Session, lab: MapInfo, points: list[tuple[float, ...]], name: str) -> dict[str, uuid.UUID]:
    session_id = _open_session(
        db, lab.id, name, [_observation(f"O({i})", float(i), embedding=p) for i, p in enumerate(points)]
    )
    change_set = ChangeSet(
        matched=(),
        absent=(),
        new=tuple(NewObject(f"O({i})", "new:0") for i in range(len(points))),
        unobserved=(),
        clusters=(ClusterUpdate("new:0", None, "chair", (), np.zeros(len(points[0])), 1, None),),
        visual_threshold=0.5,
    )
    return dict(changes.apply_change_set(db, session_id=session_id, change_set=change_set).object_ids)


def test_nearest_objects_tiny_geometric_fixture_returns_known_order(db: Session) -> None:
    """Points at distance 0.1, 1, 2 and 5 from the query come back in that order with those distances."""
    lab = _map(db)
    ids = _objects_at(db, lab, [(5, 0, 0, 0), (0, 1, 0, 0), (0.1, 0, 0, 0), (0, 0, 2, 0)], "s1")
    hits = queries.nearest_objects(db, map_id=lab.id, vector=_vector(0, 0, 0, 0), k=3)
    assert [h.id for h in hits] == [ids["O(2)"], ids["O(1)"], ids["O(3)"]]
    assert [h.distance for h in hits] == pytest.approx([0.1, 1.0, 2.0])


def test_nearest_objects_query_uses_hnsw_index(db: Session) -> None:
    """EXPLAIN shows the per-dimension HNSW index answering the nearest-object query."""
    lab = _map(db)
    _objects_at(db, lab, [(1, 0, 0, 0), (0, 1, 0, 0)], "s1")
    # On a two-row table the planner would rather scan, or read the map_id index and sort: leave it only
    # the ordered index scan, which it can take only if the HNSW index fits the query's expression.
    db.execute(text("SET LOCAL enable_seqscan = off"))
    db.execute(text("SET LOCAL enable_sort = off"))
    distance, same_dim = queries.l2_distance_to(MapObjectRow.embedding, MapObjectRow.embedding_dim, _vector(0, 0, 0, 1))
    query = select(MapObjectRow.id).where(same_dim, MapObjectRow.map_id == lab.id).order_by(distance).limit(2)
    compiled = query.compile(db.get_bind(), compile_kwargs={"literal_binds": True})
    plan = "\n".join(db.execute(text(f"EXPLAIN {compiled}")).scalars())
    assert f"ix_hnsw_object_embedding_{DIM}" in plan


def _views_at(db: Session, lab: MapInfo, points: list[tuple[float, ...]], name: str) -> dict[str, int]:
    """One observation of a new session of ``lab`` with a view on frame ``f{i}`` embedded at each point; view ids
    by frame."""
    info = sessions.ensure_session(db, map_id=lab.id, robot="spot", external_id=name)
    frames = [
        FrameRecord(external_id=f"f{i}", width=4, height=2, media_type="image/png", image=b"\x89PNG")
        for i in range(len(points))
    ]
    sessions.add_frames(db, session_id=info.id, frames=frames)
    views = tuple(
        ViewRecord(frame_external_id=f"f{i}", mask_box=(0, 0, 2, 2), mask=b"\xf0", embedding=_vector(*p))
        for i, p in enumerate(points)
    )
    observation = _observation("O(1)", 0.0, embedding=points[0])
    sessions.replace_observations(db, session_id=info.id, observations=[dataclasses.replace(observation, views=views)])
    rows = db.execute(
        select(View.id, Frame.external_id).join(Frame, Frame.id == View.frame_id).where(Frame.session_id == info.id)
    )
    return {frame: view_id for view_id, frame in rows}


def test_nearest_views_tiny_fixture_returns_known_order_stored_distances(db: Session) -> None:
    """Views at 0.3337, 1, 2 and 5 from the query come back nearest first, at their stored (half) distances."""
    lab = _map(db)
    other = _map(db, "other")
    ids = _views_at(db, lab, [(5, 0, 0, 0), (0, 1, 0, 0), (0.3337, 0, 0, 0), (0, 0, 2, 0)], "s1")
    _views_at(db, other, [(0, 0, 0, 0)], "s1")
    hits = queries.nearest_views(db, map_id=lab.id, vector=_vector(0, 0, 0, 0), k=3)
    assert [h.id for h in hits] == [ids["f2"], ids["f1"], ids["f3"]]
    # View vectors are stored at half precision: 0.3337 is kept as 0.33374, and that is the distance found.
    assert [h.distance for h in hits] == pytest.approx([float(np.float16(0.3337)), 1.0, 2.0], abs=1e-6)
    # It turns sorts off and custom plans on for its own statement only.
    assert db.execute(text("SELECT current_setting('enable_sort')")).scalar_one() == "on"
    assert db.execute(text("SELECT current_setting('plan_cache_mode')")).scalar_one() == "auto"


def test_two_maps_different_dims_coexist_and_search_separately(db: Session) -> None:
    """A 4-d map and a 3-d map store and search their own vectors, each through its own index."""
    small = _map(db, "small", dim=3)
    large = _map(db, "large", dim=DIM)
    small_ids = _objects_at(db, small, [(1, 0, 0), (0, 1, 0)], "a")
    large_ids = _objects_at(db, large, [(0, 0, 0, 1), (1, 1, 1, 1)], "b")
    assert [h.id for h in queries.nearest_objects(db, map_id=small.id, vector=_vector(0, 1, 0), k=5)] == [
        small_ids["O(1)"],
        small_ids["O(0)"],
    ]
    assert [h.id for h in queries.nearest_objects(db, map_id=large.id, vector=_vector(0, 0, 0, 1), k=5)] == [
        large_ids["O(0)"],
        large_ids["O(1)"],
    ]
    indexes = set(db.execute(text("SELECT indexname FROM pg_indexes WHERE indexname LIKE 'ix_hnsw_%'")).scalars())
    assert {"ix_hnsw_object_embedding_3", "ix_hnsw_object_embedding_4"} <= indexes

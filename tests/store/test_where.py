"""The "where is" queries: the room walk around an object's latest sighting, and the one-call where-is record."""

from __future__ import annotations

import uuid
from datetime import UTC, datetime

import pytest
from sqlalchemy.orm import Session

from graph_store import changes, maps, queries, sessions
from graph_store.errors import NotFoundError
from graph_store.models import ObjectStateDb
from graph_store.records import EdgeRecord, ObservationRecord, SceneNodeRecord
from matcher import ChangeSet, ClusterUpdate, NewObject


def _applied_object(
    db: Session, nodes: list[SceneNodeRecord], edges: list[EdgeRecord], map_name: str | None = None
) -> uuid.UUID:
    """One object O(1) in a session with the given upper layers and edges, applied; returns its id."""
    lab = maps.ensure_map(db, name=map_name or f"where-{uuid.uuid4().hex[:6]}", visual_threshold=0.5)
    info = sessions.ensure_session(db, map_id=lab.id, robot="spot", external_id="s1")
    observation = ObservationRecord(symbol="O(1)", semantic_label="chair", position=(1.0, 2.0, 0.0))
    sessions.replace_observations(db, session_id=info.id, observations=[observation])
    sessions.replace_graph(db, session_id=info.id, nodes=nodes, edges=edges)
    change_set = ChangeSet(
        matched=(),
        absent=(),
        new=(NewObject("O(1)", "new:0"),),
        unobserved=(),
        clusters=(ClusterUpdate("new:0", None, "chair", ("O(1)",), None, 1, None),),
        visual_threshold=0.5,
    )
    return changes.apply_change_set(db, session_id=info.id, change_set=change_set).object_ids["O(1)"]


def _place(symbol: str) -> SceneNodeRecord:
    return SceneNodeRecord(layer=3, symbol=symbol, position=(0.0, 0.0, 0.0))


def _room(symbol: str, label: str) -> SceneNodeRecord:
    return SceneNodeRecord(layer=4, symbol=symbol, position=(0.0, 0.0, 0.0), semantic_label=label)


def _room_both_ways(db: Session, nodes: list[SceneNodeRecord], edges: list[EdgeRecord]) -> SceneNodeRecord | None:
    """find_room's answer, checked to be the room get_where (one joined statement) and list_where (now and as of
    now) give too, and the one room
    whose symbol or label the object list's room filter (every object at once), now and as of now, keeps it for."""
    name = f"where-{uuid.uuid4().hex[:6]}"
    object_id = _applied_object(db, nodes, edges, map_name=name)
    room = queries.find_room(db, object_id=object_id)
    assert queries.get_where(db, map_name=name, object_id=object_id).room == room
    for as_of in (None, datetime.now(UTC)):
        assert [w.room for w in queries.list_where(db, map_name=name, as_of=as_of)] == [room], as_of
    found = maps.find_map_by_name(db, name=name)
    assert found is not None
    map_id = found.id
    for node in nodes:
        if node.layer != 4:
            continue
        expected = [object_id] if room is not None and node.symbol == room.symbol else []
        for wanted in (node.symbol, node.semantic_label):
            for as_of in (None, datetime.now(UTC)):
                found = queries.list_objects(db, map_id=map_id, room=wanted, as_of=as_of)
                assert [o.id for o in found] == expected, (wanted, as_of)
    return room


def test_find_room_direct_link_wins_over_a_place_link(db: Session) -> None:
    """A room joined to the object itself is preferred to one reached through a place, whichever way edges run."""
    room = _room_both_ways(
        db,
        [_place("P(1)"), _room("R(1)", "hall"), _room("R(2)", "kitchen")],
        [EdgeRecord("O(1)", "P(1)"), EdgeRecord("P(1)", "R(1)"), EdgeRecord("R(2)", "O(1)")],
    )
    assert room is not None and (room.symbol, room.semantic_label) == ("R(2)", "kitchen")


def test_find_room_two_rooms_through_places_smallest_symbol(db: Session) -> None:
    """With several rooms two hops away, the smallest symbol (in code-point order: "R" before "r") is the answer;
    a third hop is never taken."""
    room = _room_both_ways(
        db,
        [
            _place("P(1)"),
            _place("P(2)"),
            _place("P(3)"),
            _place("P(4)"),
            _room("R(7)", "b"),
            _room("R(3)", "a"),
            _room("R(1)", "c"),
            _room("r(2)", "d"),
        ],
        [
            EdgeRecord("O(1)", "P(1)"),
            EdgeRecord("P(2)", "O(1)"),
            EdgeRecord("P(1)", "R(7)"),
            EdgeRecord("R(3)", "P(2)"),
            EdgeRecord("P(2)", "P(3)"),
            EdgeRecord("P(3)", "R(1)"),
            EdgeRecord("O(1)", "P(4)"),
            EdgeRecord("P(4)", "r(2)"),
        ],
    )
    assert room is not None and room.symbol == "R(3)"


def test_find_room_no_rooms_none_and_unknown_object_404(db: Session) -> None:
    """An object whose session has no rooms is in no room; an unknown object is NotFound."""
    object_id = _applied_object(db, [_place("P(1)")], [EdgeRecord("O(1)", "P(1)")])
    assert queries.find_room(db, object_id=object_id) is None
    with pytest.raises(NotFoundError):
        queries.find_room(db, object_id=uuid.uuid4())


def test_get_where_applied_object_position_room_and_last_sighting(db: Session) -> None:
    """get_where answers object, room, the last sighting's sequence and time and the map's count in one record."""
    name = f"where-{uuid.uuid4().hex[:6]}"
    object_id = _applied_object(db, [_room("R(1)", "lab")], [EdgeRecord("O(1)", "R(1)")], map_name=name)
    where = queries.get_where(db, map_name=name, object_id=object_id)
    assert where.object.id == object_id and where.object.position == (1.0, 2.0, 0.0)
    assert where.room is not None and where.room.semantic_label == "lab"
    assert where.last_seen_sequence == 1 and where.last_seen_at is not None and where.map_applied_sessions == 1
    assert where.object == queries.get_object(db, object_id=object_id)


def test_get_where_unknown_map_unknown_or_foreign_object_not_found(db: Session) -> None:
    """A missing map, a missing object and another map's object are three distinct NotFound answers."""
    name, other = f"where-{uuid.uuid4().hex[:6]}", f"other-{uuid.uuid4().hex[:6]}"
    object_id = _applied_object(db, [], [], map_name=name)
    maps.ensure_map(db, name=other, visual_threshold=0.5)
    with pytest.raises(NotFoundError, match=r"map .* does not exist"):
        queries.get_where(db, map_name="no-such-map", object_id=object_id)
    with pytest.raises(NotFoundError, match=r"object .* does not exist"):
        queries.get_where(db, map_name=name, object_id=uuid.uuid4())
    with pytest.raises(NotFoundError, match="is not an object of map"):
        queries.get_where(db, map_name=other, object_id=object_id)


def test_list_where_filters_equal_list_objects_and_get_where(db: Session) -> None:
    """list_where keeps the objects list_objects keeps for every filter, each answered as get_where answers it."""
    name = f"where-{uuid.uuid4().hex[:6]}"
    first = _applied_object(db, [_room("R(1)", "lab")], [EdgeRecord("O(1)", "R(1)")], map_name=name)
    found = maps.find_map_by_name(db, name=name)
    assert found is not None
    map_id = found.id
    info = sessions.ensure_session(db, map_id=map_id, robot="spot", external_id="s2")
    sessions.replace_observations(
        db,
        session_id=info.id,
        observations=[ObservationRecord(symbol="O(2)", semantic_label="table", position=(5.0, 5.0, 0.0))],
    )
    change_set = ChangeSet(
        matched=(),
        absent=(str(first),),
        new=(NewObject("O(2)", "new:0"),),
        unobserved=(),
        clusters=(ClusterUpdate("new:0", None, "table", ("O(2)",), None, 1, None),),
        visual_threshold=0.5,
    )
    second = changes.apply_change_set(db, session_id=info.id, change_set=change_set).object_ids["O(2)"]
    filters: list[dict[str, object]] = [
        {},
        {"semantic_label": "chair"},
        {"states": (ObjectStateDb.ABSENT,)},
        {"states": (ObjectStateDb.ABSENT, ObjectStateDb.PRESENT)},
        {"region": ((4.0, 4.0, -1.0), (6.0, 6.0, 1.0))},
        {"room": "lab"},
        {"limit": 1, "offset": 1},
    ]
    for given in filters:
        for moment in ({}, {"as_of_session": info.id}, {"as_of": datetime.now(UTC)}):
            where = queries.list_where(db, map_name=name, **given, **moment)  # type: ignore[arg-type]
            objects = queries.list_objects(db, map_id=map_id, **given, **moment)  # type: ignore[arg-type]
            assert [w.object for w in where] == objects, (given, moment)
        now = queries.list_where(db, map_name=name, **given)  # type: ignore[arg-type]
        assert now == [queries.get_where(db, map_name=name, object_id=w.object.id) for w in now], given
    then = {w.object.id: w for w in queries.list_where(db, map_name=name, as_of_session=first_session(db, map_id))}
    assert set(then) == {first} and then[first].object.state is ObjectStateDb.PRESENT
    assert then[first].map_applied_sessions == 1 and then[first].room is not None
    now_all = {w.object.id: w for w in queries.list_where(db, map_name=name)}
    assert now_all[second].last_seen_sequence == 2 and now_all[first].last_seen_sequence == 1
    with pytest.raises(NotFoundError, match=r"map .* does not exist"):
        queries.list_where(db, map_name="no-such-map")


def first_session(db: Session, map_id: uuid.UUID) -> uuid.UUID:
    """The map's first applied session."""
    return next(s.id for s in sessions.list_sessions(db, map_id=map_id) if s.sequence == 1)

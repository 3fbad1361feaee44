"""Sessions chained on one map: identities survive, absent objects come back, clusters persist."""

from __future__ import annotations

import numpy as np
from matcher_scenes import obs

from matcher import (
    ChangeSet,
    MapState,
    MatchParameters,
    ObjectState,
    Observation,
    apply_to_map_state,
    match_session,
)

CHAIR = [1.0, 0.0, 0.0]
TABLE = [0.0, 1.0, 0.0]
PARAMS = MatchParameters(visual_threshold=0.5)


def _session(items: list[tuple[str, str, list[float], list[float]]]) -> list[Observation]:
    return [obs(i, label, pos, look, view_count=2) for i, label, pos, look in items]


def _run(map_state: MapState, session: list[Observation]) -> tuple[MapState, ChangeSet]:
    cs = match_session(session, map_state, PARAMS)
    return apply_to_map_state(map_state, session, cs), cs


def test_chain_absent_in_second_session_returns_with_old_identity() -> None:
    """An object absent in session 2 is matched to its old identity in session 3; four sessions chain."""
    s1 = _session(
        [("O(1)", "chair", [0, 0, 0], CHAIR), ("O(2)", "chair", [4, 0, 0], CHAIR), ("O(3)", "table", [2, 2, 0], TABLE)]
    )
    map1, cs1 = _run(MapState(), s1)
    ids = {o.semantic_label + str(int(o.position[0])): o.id for o in map1.objects}
    chair0, chair4, table = ids["chair0"], ids["chair4"], ids["table2"]

    # Session 2: the chair at x=4 is gone, the table moved a little.
    s2 = _session([("O(1)", "chair", [0.1, 0, 0], CHAIR), ("O(7)", "table", [2.3, 2, 0], TABLE)])
    map2, cs2 = _run(map1, s2)
    assert cs2.absent == (chair4,)
    assert {o.id: o.state for o in map2.objects}[chair4] == ObjectState.ABSENT

    # Session 3: it is back, slightly moved; node ids are per session and mean nothing across them.
    s3 = _session(
        [
            ("O(5)", "chair", [3.8, 0, 0], CHAIR),
            ("O(6)", "chair", [0, 0.1, 0], CHAIR),
            ("O(9)", "table", [2.3, 2.1, 0], TABLE),
        ]
    )
    map3, cs3 = _run(map2, s3)
    assert {m.observation_id: m.object_id for m in cs3.matched} == {"O(5)": chair4, "O(6)": chair0, "O(9)": table}
    assert cs3.absent == () and cs3.new == ()
    back = {o.id: o for o in map3.objects}[chair4]
    assert back.state == ObjectState.PRESENT and np.allclose(back.position, [3.8, 0, 0])

    # Session 4: one more identical chair appears; it joins the chairs' cluster and the map grows by one.
    s4 = _session(
        [
            ("O(1)", "chair", [0, 0, 0], CHAIR),
            ("O(2)", "chair", [4, 0, 0], CHAIR),
            ("O(3)", "chair", [8, 0, 0], CHAIR),
            ("O(4)", "table", [2, 2, 0], TABLE),
        ]
    )
    map4, cs4 = _run(map3, s4)
    chair_cluster = {o.id: o.cluster_id for o in map1.objects}[chair0]
    assert [n.cluster_key for n in cs4.new] == [chair_cluster]
    assert len(map4.objects) == 4 and len(map4.clusters) == 2
    assert {o.cluster_id for o in map4.objects if o.semantic_label == "chair"} == {chair_cluster}
    # The chairs' cluster has seen every chair view of all four sessions.
    cluster = {c.id: c for c in map4.clusters}[chair_cluster]
    assert cluster.view_count == 2 * (2 + 1 + 2 + 3)
    assert cs1.new and all(cs.visual_threshold == 0.5 for cs in (cs1, cs2, cs3, cs4))


def test_chain_moved_object_keeps_identity_and_position_history_point() -> None:
    """A moved object keeps its id and takes the new position."""
    map1, _ = _run(MapState(), _session([("a", "chair", [0, 0, 0], CHAIR)]))
    map2, cs = _run(map1, _session([("b", "chair", [1.5, 0, 0], CHAIR)]))
    (match,) = cs.matched
    assert match.object_id == map1.objects[0].id and abs(match.travel_distance - 1.5) < 1e-12
    assert np.allclose(map2.objects[0].position, [1.5, 0, 0])

"""Applying a change set in memory: what the graph store must end up with."""

from __future__ import annotations

import numpy as np
import pytest
from matcher_scenes import obs

from matcher import (
    ChangeSet,
    InvalidInputError,
    MatchParameters,
    ObjectState,
    apply_to_map_state,
    build_map_state,
    match_session,
)


def test_apply_to_map_state_matched_absent_new_applied() -> None:
    """Matched objects move and take the new embedding; absent ones keep theirs; new ones appear."""
    first = [obs("a", "chair", [0, 0, 0], [1.0, 0.0]), obs("b", "lamp", [5, 0, 0], [0.0, 1.0])]
    map_state = build_map_state(first)
    session = [obs("x", "chair", [0.5, 0, 0], [1.1, 0.0], 3), obs("y", "bed", [2, 2, 0], [4.0, 4.0])]
    after = apply_to_map_state(map_state, session, match_session(session, map_state))
    objects = {o.id: o for o in after.objects}
    assert np.allclose(objects["a"].position, [0.5, 0, 0]) and objects["a"].view_count == 3
    assert np.allclose(objects["a"].embedding, [1.1, 0.0])  # type: ignore[arg-type]
    assert objects["b"].state == ObjectState.ABSENT and np.allclose(objects["b"].position, [5, 0, 0])
    (new_id,) = set(objects) - {"a", "b"}
    assert objects[new_id].semantic_label == "bed" and new_id == "object-2"
    assert len(after.clusters) == 3


def test_apply_to_map_state_merge_moves_objects_and_drops_cluster() -> None:
    """An absorbed cluster disappears and its objects join the absorbing one."""
    map_state = build_map_state(
        [obs("a", "chair", [0, 0, 0], [0.0, 0]), obs("b", "chair", [5, 0, 0], [0.6, 0])],
        MatchParameters(visual_threshold=0.1),
    )
    session = [obs("x", "chair", [5.1, 0, 0], [0.3, 0]), obs("y", "chair", [0.1, 0, 0], [0.3, 0])]
    cs = match_session(session, map_state, MatchParameters(visual_threshold=1.0))
    after = apply_to_map_state(map_state, session, cs)
    assert len(after.clusters) == 1 and {o.cluster_id for o in after.objects} == {after.clusters[0].id}


def test_apply_to_map_state_unknown_object_raises() -> None:
    """A change set about another map is refused."""
    cs = ChangeSet(matched=(), absent=("ghost",), new=(), unobserved=(), clusters=(), visual_threshold=1.0)
    with pytest.raises(InvalidInputError, match=r"change_set\.absent object 'ghost' is unknown"):
        apply_to_map_state(build_map_state([]), [], cs)

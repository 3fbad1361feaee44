"""The greedy baseline: nearest free object within γ, in id order; where it loses to REACT."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from matcher_scenes import obs, random_map, random_session

from matcher import MatchParameters, build_map_state, greedy_match_session, match_session


def test_greedy_identical_chairs_takes_far_one_react_does_not() -> None:
    """Greedy's first chair grabs the nearest identical chair, sending the second across the room."""
    chair = [1.0, 0.0]
    map_state = build_map_state([obs("A", "chair", [0, 0, 0], chair), obs("B", "chair", [5, 0, 0], chair)])
    # O(1) moved 2.6 m from A and is now 2.4 m from B; O(2) is B, barely moved.
    session = [obs("O(1)", "chair", [2.6, 0, 0], chair), obs("O(2)", "chair", [4.9, 0, 0], chair)]
    greedy = greedy_match_session(session, map_state)
    react = match_session(session, map_state)
    assert {m.observation_id: m.object_id for m in greedy.matched} == {"O(1)": "B", "O(2)": "A"}
    assert {m.observation_id: m.object_id for m in react.matched} == {"O(1)": "A", "O(2)": "B"}
    assert react.total_travel_distance < greedy.total_travel_distance
    assert abs(react.total_travel_distance - 2.7) < 1e-9


def test_greedy_node_embedding_beyond_gamma_not_matched() -> None:
    """Greedy compares node embeddings: a look beyond γ is a new object."""
    map_state = build_map_state([obs("A", "chair", [0, 0, 0], [0.0, 0.0])])
    cs = greedy_match_session([obs("x", "chair", [0, 0, 0], [2.0, 0.0])], map_state, MatchParameters(1.0))
    assert cs.matched == () and cs.absent == ("A",) and cs.new[0].cluster_key == "new:0"


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(0, 9), m=st.integers(0, 9), gamma=st.floats(0.0, 6.0))
def test_greedy_shuffled_inputs_same_result(seed: int, n: int, m: int, gamma: float) -> None:
    """The baseline processes observations in id order, so input order does not matter either."""
    rng = np.random.default_rng(seed)
    params = MatchParameters(visual_threshold=gamma, max_travel_distance=6.0)
    map_state = random_map(rng, m, params)
    session = random_session(rng, n)
    a = greedy_match_session(session, map_state, params)
    b = greedy_match_session([session[k] for k in rng.permutation(n)], map_state, params)
    assert a.matched == b.matched and a.absent == b.absent and a.new == b.new
    assert all(x.travel_distance <= 6.0 for x in a.matched)
    assert len({x.object_id for x in a.matched}) == len(a.matched)

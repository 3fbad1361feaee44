"""REACT matching of a session against the map: properties, degenerate inputs, gates, regions, bad input."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from matcher_scenes import brute_force_assignment, obs, random_map, random_session

from matcher import (
    BoundingBox,
    ChangeSet,
    CoveredRegion,
    DecisionKind,
    InvalidInputError,
    MapState,
    MatchMethod,
    MatchParameters,
    ObjectState,
    PlacesGraph,
    build_map_state,
    match_session,
)


def _canonical(cs: ChangeSet) -> object:
    """A change set as plain, comparable values (arrays become lists)."""

    def plain(value: object) -> object:
        if isinstance(value, np.ndarray):
            return value.tolist()
        if dataclasses.is_dataclass(value) and not isinstance(value, type):
            return {f.name: plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
        if isinstance(value, tuple | list):
            return [plain(v) for v in value]
        return value

    return plain(cs)


def _shuffled_map(rng: np.random.Generator, state: MapState) -> MapState:
    objects = [state.objects[k] for k in rng.permutation(len(state.objects))]
    clusters = [state.clusters[k] for k in rng.permutation(len(state.clusters))]
    return MapState(objects=tuple(objects), clusters=tuple(clusters))


def _check_consistent(cs: ChangeSet, session_ids: set[str], map_state: MapState) -> None:
    """Every observation decided once; objects used at most once; sets disjoint; clusters cover all."""
    matched_obs = [m.observation_id for m in cs.matched]
    new_obs = [n.observation_id for n in cs.new]
    assert sorted(matched_obs + new_obs) == sorted(session_ids)
    matched_objects = [m.object_id for m in cs.matched]
    assert len(set(matched_objects)) == len(matched_objects)
    object_ids = {o.id for o in map_state.objects}
    assert set(matched_objects) | set(cs.absent) | set(cs.unobserved) <= object_ids
    assert not set(matched_objects) & (set(cs.absent) | set(cs.unobserved))
    assert not set(cs.absent) & set(cs.unobserved)
    in_updates = [oid for u in cs.clusters for oid in u.observation_ids]
    assert sorted(in_updates) == sorted(session_ids)
    keys = {u.key for u in cs.clusters}
    assert {n.cluster_key for n in cs.new} <= keys
    kinds = [d.kind for d in cs.decisions]
    assert kinds.count(DecisionKind.MATCHED) == len(cs.matched)
    assert kinds.count(DecisionKind.NEW) == len(cs.new)
    assert kinds.count(DecisionKind.ABSENT) == len(cs.absent)


scene = st.tuples(
    st.integers(0, 2**32 - 1),  # seed
    st.integers(0, 10),  # session size
    st.integers(0, 10),  # map size
    st.floats(0.0, 6.0),  # γ
    st.one_of(st.none(), st.floats(0.5, 8.0)),  # max travel distance
)


@settings(max_examples=50, deadline=None)
@given(scene)
def test_match_session_shuffled_inputs_same_change_set(args: tuple[int, int, int, float, float | None]) -> None:
    """Shuffling observations, map objects and clusters never changes the change set."""
    seed, n, m, gamma, gate = args
    rng = np.random.default_rng(seed)
    params = MatchParameters(visual_threshold=gamma, max_travel_distance=gate)
    map_state = random_map(rng, m, params)
    session = random_session(rng, n)
    expected = match_session(session, map_state, params)
    again = match_session([session[k] for k in rng.permutation(n)], _shuffled_map(rng, map_state), params)
    assert _canonical(again) == _canonical(expected)


@settings(max_examples=50, deadline=None)
@given(scene)
def test_match_session_random_scenes_one_to_one_and_complete(
    args: tuple[int, int, int, float, float | None],
) -> None:
    """Each observation is matched or new exactly once, each object used at most once, gate respected."""
    seed, n, m, gamma, gate = args
    rng = np.random.default_rng(seed)
    params = MatchParameters(visual_threshold=gamma, max_travel_distance=gate)
    map_state = random_map(rng, m, params)
    session = random_session(rng, n, with_embeddings=bool(seed % 3))
    cs = match_session(session, map_state, params)
    _check_consistent(cs, {o.id for o in session}, map_state)
    if gate is not None:
        assert all(match.travel_distance <= gate for match in cs.matched)
    if gamma is not None:
        assert all(m.visual_distance is None or m.visual_distance <= gamma for m in cs.matched)


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(0, 5),
    m=st.integers(0, 5),
    gate=st.one_of(st.none(), st.floats(1.0, 8.0)),
)
def test_match_session_identical_objects_minimum_total_travel(seed: int, n: int, m: int, gate: float | None) -> None:
    """Paper mode: within one cluster of identical objects, ΣD is the brute-force optimum (most pairs first)."""
    rng = np.random.default_rng(seed)
    look = [1.0, 0.0]
    old = [obs(f"m{k}", "chair", [*rng.uniform(0, 10, 2), 0], look) for k in range(m)]
    new = [obs(f"o{k}", "chair", [*rng.uniform(0, 10, 2), 0], look) for k in range(n)]
    params = MatchParameters(visual_threshold=0.5, max_travel_distance=gate, method=MatchMethod.PAPER)
    cs = match_session(new, build_map_state(old, params), params)
    cost = np.array([[np.linalg.norm(a.position - b.position) for b in old] for a in new]).reshape(n, m)
    allowed = cost <= gate if gate is not None else np.ones_like(cost, dtype=bool)
    size, total = brute_force_assignment(cost, allowed)
    assert len(cs.matched) == size
    assert cs.total_travel_distance == pytest.approx(total)


def test_match_session_empty_map_everything_new() -> None:
    """Against an empty map every observation is new, clustered into new clusters."""
    session = [obs("a", "chair", [0, 0, 0], [1, 0]), obs("b", "chair", [3, 0, 0], [1, 0])]
    cs = match_session(session, MapState())
    assert [n.observation_id for n in cs.new] == ["a", "b"]
    assert {n.cluster_key for n in cs.new} == {"new:0"}
    assert cs.matched == () and cs.absent == ()


def test_match_session_empty_session_everything_absent() -> None:
    """An empty session marks every present object absent."""
    map_state = build_map_state([obs("a", "chair", [0, 0, 0], [1, 0])])
    cs = match_session([], map_state)
    assert cs.absent == ("a",) and cs.matched == () and cs.new == () and cs.clusters == ()


def test_match_session_both_empty_empty_change_set() -> None:
    """Nothing in, nothing out."""
    cs = match_session([], MapState())
    assert (cs.matched, cs.absent, cs.new, cs.unobserved, cs.clusters) == ((), (), (), (), ())


def test_match_session_far_look_becomes_new_cluster() -> None:
    """A chair that looks unlike every map chair starts a new cluster; the old one is absent."""
    map_state = build_map_state([obs("a", "chair", [0, 0, 0], [0, 0])])
    cs = match_session([obs("x", "chair", [0, 0, 0], [5, 0])], map_state, MatchParameters(visual_threshold=1.0))
    assert cs.new[0].cluster_key.startswith("new:") and cs.absent == ("a",)
    (update,) = cs.clusters
    assert update.map_cluster_id is None and update.embedding is not None


def test_match_session_surplus_observation_joins_matched_cluster() -> None:
    """A third identical chair is new but joins the map's chair cluster (attribute inheritance)."""
    map_state = build_map_state([obs("a", "chair", [0, 0, 0], [1, 0]), obs("b", "chair", [5, 0, 0], [1, 0])])
    session = [obs(f"o{k}", "chair", [k * 2.5, 0, 0], [1, 0]) for k in range(3)]
    cs = match_session(session, map_state)
    (cluster_id,) = {o.cluster_id for o in map_state.objects}
    assert len(cs.matched) == 2 and cs.new[0].cluster_key == cluster_id
    (update,) = cs.clusters
    assert update.key == cluster_id and update.view_count == 2 + 3


def test_match_session_gate_turns_far_move_into_absent_and_new() -> None:
    """Beyond the maximum travel distance an identical object is another object."""
    map_state = build_map_state([obs("a", "chair", [0, 0, 0], [1, 0])])
    params = MatchParameters(max_travel_distance=2.0)
    cs = match_session([obs("x", "chair", [3, 0, 0], [1, 0])], map_state, params)
    assert cs.matched == () and cs.absent == ("a",) and [n.observation_id for n in cs.new] == ["x"]
    assert cs.max_travel_distance == 2.0


def test_match_session_without_embeddings_matches_by_class_and_distance() -> None:
    """A plain Spark-DSG session (no images) still matches, nearest object of the same class."""
    map_state = build_map_state([obs("a", "chair", [0, 0, 0], [1, 0]), obs("b", "chair", [9, 0, 0], [0, 1])])
    session = [obs("x", "chair", [8.5, 0, 0]), obs("y", "table", [0, 0, 0])]
    cs = match_session(session, map_state)
    assert [(m.observation_id, m.object_id, m.visual_distance) for m in cs.matched] == [("x", "b", None)]
    assert cs.absent == ("a",) and [n.observation_id for n in cs.new] == ["y"]


def test_match_session_map_without_embeddings_matches_looked_session() -> None:
    """A map built from a plain session accepts a session with images by class and distance."""
    map_state = build_map_state([obs("a", "chair", [0, 0, 0]), obs("b", "chair", [9, 0, 0])])
    cs = match_session([obs("x", "chair", [1, 0, 0], [1, 0])], map_state)
    assert [(m.observation_id, m.object_id) for m in cs.matched] == [("x", "a")]


def test_match_session_plain_new_objects_join_plain_cluster() -> None:
    """Image-less new objects of a class join the map's image-less cluster of that class."""
    map_state = build_map_state([obs("a", "chair", [0, 0, 0])])
    cs = match_session([obs("x", "chair", [0, 0, 0]), obs("y", "chair", [5, 0, 0])], map_state)
    (cluster,) = map_state.clusters
    assert [n.cluster_key for n in cs.new] == [cluster.id]


def test_match_session_outside_covered_region_unobserved() -> None:
    """Objects outside the covered region are unobserved, inside it absent."""
    map_state = build_map_state([obs("in", "chair", [1, 1, 0], [1, 0]), obs("out", "chair", [50, 50, 0], [1, 0])])
    region = CoveredRegion(boxes=(BoundingBox(np.array([0.0, 0, -1]), np.array([10.0, 10, 3])),))
    cs = match_session([], map_state, covered_region=region)
    assert cs.absent == ("in",) and cs.unobserved == ("out",)


def test_match_session_trajectory_region_covers_radius() -> None:
    """A trajectory with a sensing radius covers what the robot passed near (planar)."""
    map_state = build_map_state([obs("near", "chair", [1, 2, 5], [1, 0]), obs("far", "chair", [1, 9, 0], [1, 0])])
    region = CoveredRegion(trajectory=np.array([[0.0, 0, 0], [2, 0, 0]]), radius=3.0, planar=True)
    cs = match_session([], map_state, covered_region=region)
    assert cs.absent == ("near",) and cs.unobserved == ("far",)


def test_match_session_already_absent_not_reported_again() -> None:
    """An absent object still unseen is not listed again (change sets list state changes)."""
    map_state = build_map_state([obs("a", "chair", [0, 0, 0], [1, 0])])
    gone = MapState(
        objects=(dataclasses.replace(map_state.objects[0], state=ObjectState.ABSENT),), clusters=map_state.clusters
    )
    assert match_session([], gone).absent == ()


def test_match_session_places_graph_prefers_same_room() -> None:
    """Through a wall the nearer-looking chair is farther: the places graph picks the one in the same room."""
    map_state = build_map_state([obs("A", "chair", [2, 0, 0], [1, 0]), obs("B", "chair", [8.8, 0, 0], [1, 0])])
    session = [obs("x", "chair", [5.2, 0, 0], [1, 0])]
    # An unmatched cost above the 18 m walk: this test is about the metric, not about react-sg's cost.
    params = MatchParameters(unmatched_cost=20.0)
    straight = match_session(session, map_state, params)
    places = PlacesGraph.from_arrays([[2, 0, 0], [2, 10, 0], [8, 10, 0], [8, 0, 0]], [(0, 1), (1, 2), (2, 3)])
    walked = match_session(session, map_state, params, travel=places)
    assert straight.matched[0].object_id == "A" and walked.matched[0].object_id == "B"


def test_match_session_split_map_clusters_merged_by_session() -> None:
    """Two map clusters within γ of each other and of one session cluster are merged into one."""
    params_tight = MatchParameters(visual_threshold=0.1)
    map_state = build_map_state(
        [obs("a", "chair", [0, 0, 0], [0.0, 0]), obs("b", "chair", [5, 0, 0], [0.6, 0])], params_tight
    )
    session = [obs("x", "chair", [5.1, 0, 0], [0.3, 0]), obs("y", "chair", [0.1, 0, 0], [0.3, 0])]
    cs = match_session(session, map_state, MatchParameters(visual_threshold=1.0))
    assert len(cs.cluster_merges) == 1
    assert sorted((m.observation_id, m.object_id) for m in cs.matched) == [("x", "b"), ("y", "a")]
    (update,) = cs.clusters
    assert update.key == cs.cluster_merges[0][1]


def test_match_session_nan_embedding_raises_naming_field() -> None:
    """A NaN embedding is refused with the observation's index and id."""
    session = [obs("a", "chair", [0, 0, 0], [1, 0]), obs("b", "chair", [0, 0, 0], [np.nan, 0])]
    with pytest.raises(InvalidInputError, match=r"observations\[1\]\.embedding \(id 'b'\) contains NaN"):
        match_session(session, MapState())


def test_match_session_inf_position_raises_naming_field() -> None:
    """An infinite position is refused with the observation's index and id."""
    with pytest.raises(InvalidInputError, match=r"observations\[0\]\.position \(id 'a'\) contains NaN or inf"):
        match_session([obs("a", "chair", [np.inf, 0, 0], [1, 0])], MapState())


def test_match_session_dimension_mismatch_in_session_raises() -> None:
    """All embeddings of a session share one dimension."""
    session = [obs("a", "chair", [0, 0, 0], [1, 0]), obs("b", "chair", [0, 0, 0], [1, 0, 0])]
    with pytest.raises(InvalidInputError, match=r"observations\[1\]\.embedding \(id 'b'\) has dimension 3, expected 2"):
        match_session(session, MapState())


def test_match_session_dimension_mismatch_with_map_raises() -> None:
    """Session and map embeddings must come from models of the same dimension."""
    map_state = build_map_state([obs("a", "chair", [0, 0, 0], [1, 0, 0])])
    with pytest.raises(InvalidInputError, match=r"map_state\.clusters\[0\]\.embedding .* expected 2"):
        match_session([obs("x", "chair", [0, 0, 0], [1, 0])], map_state)


def test_match_session_map_object_position_nan_raises() -> None:
    """A map object with a NaN position is refused naming it."""
    map_state = build_map_state([obs("a", "chair", [0, 0, 0], [1, 0])])
    bad = MapState(
        objects=(dataclasses.replace(map_state.objects[0], position=np.array([np.nan, 0, 0])),),
        clusters=map_state.clusters,
    )
    with pytest.raises(InvalidInputError, match=r"map_state\.objects\[0\]\.position \(id 'a'\)"):
        match_session([], bad)


def test_match_session_duplicate_observation_ids_raise() -> None:
    """Node ids are unique within a session."""
    with pytest.raises(InvalidInputError, match=r"observations\[1\]\.id 'a' repeats observations\[0\]"):
        match_session([obs("a", "chair", [0, 0, 0]), obs("a", "chair", [1, 0, 0])], MapState())


def test_match_session_zero_view_count_raises() -> None:
    """A node has at least one view."""
    with pytest.raises(InvalidInputError, match=r"observations\[0\]\.view_count \(id 'a'\)"):
        match_session([obs("a", "chair", [0, 0, 0], view_count=0)], MapState())


def test_match_session_wrong_position_shape_raises() -> None:
    """Positions are (3,)."""
    with pytest.raises(InvalidInputError, match=r"observations\[0\]\.position \(id 'a'\) must have shape \(3,\)"):
        match_session([obs("a", "chair", [0, 0])], MapState())


def test_match_session_unknown_cluster_reference_raises() -> None:
    """Every map object names an existing cluster."""
    map_state = build_map_state([obs("a", "chair", [0, 0, 0])])
    with pytest.raises(InvalidInputError, match=r"map_state\.objects\[0\]\.cluster_id .* names no cluster"):
        match_session([], MapState(objects=map_state.objects))


@pytest.mark.parametrize(
    "kwargs,field",
    [
        ({"visual_threshold": float("nan")}, "visual_threshold"),
        ({"visual_threshold": -1.0}, "visual_threshold"),
        ({"visual_threshold": float("inf")}, "visual_threshold"),
        ({"max_travel_distance": 0.0}, "max_travel_distance"),
        ({"max_travel_distance": float("nan")}, "max_travel_distance"),
        ({"method": "greedy"}, "method"),
        ({"unmatched_cost": 0.0}, "unmatched_cost"),
        ({"unmatched_cost": float("inf")}, "unmatched_cost"),
        ({"size_tolerance": -0.1}, "size_tolerance"),
        ({"unmatched_cost_by_class": (("chair", -1.0),)}, "unmatched_cost_by_class"),
        ({"unmatched_cost_by_class": ("chair",)}, "unmatched_cost_by_class"),
    ],
)
def test_match_parameters_bad_values_raise_naming_field(kwargs: dict[str, object], field: str) -> None:
    """NaN, inf and out-of-range parameters are refused naming the parameter."""
    with pytest.raises(InvalidInputError, match=field):
        MatchParameters(**kwargs)  # type: ignore[arg-type]

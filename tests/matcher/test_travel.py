"""Travel distance: Euclidean 3D and planar, and shortest paths through a places graph."""

from __future__ import annotations

import networkx as nx
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.distance import cdist

from matcher import EuclideanTravel, InvalidInputError, PlacesGraph


def test_euclidean_travel_planar_ignores_height() -> None:
    """xy distance drops z; 3D keeps it."""
    a, b = np.array([[0.0, 0.0, 0.0]]), np.array([[3.0, 4.0, 12.0]])
    assert EuclideanTravel().pairwise(a, b)[0, 0] == pytest.approx(13.0)
    assert EuclideanTravel(planar=True).pairwise(a, b)[0, 0] == pytest.approx(5.0)


@pytest.mark.parametrize("n,m", [(0, 0), (2, 0), (0, 3)])
def test_euclidean_travel_empty_sets_give_empty_matrix(n: int, m: int) -> None:
    """Empty point sets give a (n, m) matrix of zeros size."""
    assert EuclideanTravel().pairwise(np.zeros((n, 3)), np.zeros((m, 3))).shape == (n, m)


def _corridor() -> PlacesGraph:
    """Two rooms side by side, a wall between them at x=5, joined by a door far up at y=10."""
    positions = [[2, 0, 0], [2, 10, 0], [8, 10, 0], [8, 0, 0]]
    return PlacesGraph.from_arrays(positions, [(0, 1), (1, 2), (2, 3)])


def test_places_graph_wall_makes_path_longer_than_straight_line() -> None:
    """Through the door the walk is 10 + 6 + 10, not the 6 m straight through the wall."""
    d = _corridor().pairwise(np.array([[2.0, 0, 0]]), np.array([[8.0, 0, 0]]))
    assert d[0, 0] == pytest.approx(26.0)


def test_places_graph_same_place_measured_straight() -> None:
    """Two points nearest the same place are measured directly."""
    d = _corridor().pairwise(np.array([[2.0, 0.5, 0]]), np.array([[2.5, 0.0, 0]]))
    assert d[0, 0] == pytest.approx(np.hypot(0.5, 0.5))


def test_places_graph_disconnected_parts_infinitely_far() -> None:
    """No path, no match: the distance is inf."""
    graph = PlacesGraph.from_arrays([[0, 0, 0], [10, 0, 0]], np.zeros((0, 2)))
    d = graph.pairwise(np.array([[0.0, 0, 0]]), np.array([[10.0, 0, 0]]))
    assert np.isinf(d[0, 0])


def test_places_graph_from_networkx_uses_length_attribute() -> None:
    """A networkx places layer with explicit edge lengths is honoured (shortest of parallel routes)."""
    g = nx.Graph()
    g.add_node("p0", position=(0.0, 0.0, 0.0))
    g.add_node("p1", position=(1.0, 0.0, 0.0))
    g.add_node("p2", position=(2.0, 0.0, 0.0))
    g.add_edge("p0", "p1", cost=5.0)
    g.add_edge("p1", "p2", cost=5.0)
    g.add_edge("p0", "p2", cost=7.0)
    places = PlacesGraph.from_networkx(g, length="cost")
    d = places.pairwise(np.array([[0.0, 0, 0]]), np.array([[2.0, 0, 0]]))
    assert d[0, 0] == pytest.approx(7.0)


def test_places_graph_bad_edge_index_raises() -> None:
    """An edge to a place that does not exist is refused."""
    with pytest.raises(InvalidInputError, match=r"places\.edges must index 0\.\.1"):
        PlacesGraph.from_arrays([[0, 0, 0], [1, 0, 0]], [(0, 2)])


# --- D over places: the closest point on the edges, never shorter than the straight line -------------------


def _ring_around_table() -> PlacesGraph:
    """A 2.6 m room whose places ring a table in its middle (corners and mid-sides, 1.3 m apart)."""
    ring = [(0, 0), (1.3, 0), (2.6, 0), (2.6, 1.3), (2.6, 2.6), (1.3, 2.6), (0, 2.6), (0, 1.3)]
    return PlacesGraph.from_arrays([(x, y, 0.0) for x, y in ring], [(i, (i + 1) % 8) for i in range(8)])


def _nearest_place_walk(graph: PlacesGraph, p: np.ndarray, q: np.ndarray) -> float:
    """The old definition: straight to the nearest place, the shortest path, straight from the nearest place."""
    g = nx.Graph()
    for (u, v), length in zip(graph.edges.tolist(), graph.lengths.tolist(), strict=True):
        g.add_edge(u, v, weight=length)
    a = int(np.argmin(np.linalg.norm(graph.positions - p, axis=1)))
    b = int(np.argmin(np.linalg.norm(graph.positions - q, axis=1)))
    path = nx.shortest_path_length(g, a, b, weight="weight")
    return float(np.linalg.norm(p - graph.positions[a]) + path + np.linalg.norm(q - graph.positions[b]))


@pytest.mark.parametrize(
    "p,q",
    [
        ((1.25, 1.27, 0.0), (1.34, 1.18, 0.0)),  # 0.13 m apart, nearest places (0, 1.3) and (1.3, 0)
        ((1.05, 1.45, 0.0), (1.45, 1.05, 0.0)),  # 0.57 m apart, likewise
    ],
)
def test_places_graph_nearby_objects_snapping_to_different_places_about_straight(
    p: tuple[float, float, float], q: tuple[float, float, float]
) -> None:
    """The issue's cases: objects 0.13 / 0.57 m apart, ~1.3 m from different places, stay about that close.

    The places ring a table the objects stand on, so the graph turns a corner between the two projections:
    D is a little over the straight line there (0.80 m for 0.57 m), where the nearest-place walk added both
    ~1.3 m legs (over 3 m).
    """
    graph = _ring_around_table()
    a, b = np.array([p]), np.array([q])
    straight = float(np.linalg.norm(a - b))
    d = graph.pairwise(a, b)[0, 0]
    assert straight <= d <= 1.5 * straight
    # What the nearest-place walk made of them (both ~1.3 m legs added): several metres.
    assert _nearest_place_walk(graph, a[0], b[0]) > straight + 2.5


def test_places_graph_straight_corridor_nearby_objects_exactly_straight() -> None:
    """Beside a straight run of places, two objects off the graph are exactly as far apart as they look."""
    graph = PlacesGraph.from_arrays([[0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0]], [(0, 1), (1, 2), (2, 3)])
    a, b = np.array([[0.9, 1.2, 0.0]]), np.array([[2.1, 0.7, 0.3]])
    assert graph.pairwise(a, b)[0, 0] == pytest.approx(np.linalg.norm(a - b), abs=1e-12)


def test_places_graph_wall_off_graph_points_follow_door_less_legs() -> None:
    """Behind the wall, points 0.5 m off their room's places go round by the door, less the two 0.5 m legs."""
    d = _corridor().pairwise(np.array([[2.5, 0.0, 0]]), np.array([[7.5, 0.0, 0]]))
    assert d[0, 0] == pytest.approx(26.0 - 1.0)


def _polyline(draw: st.DrawFn) -> PlacesGraph:
    n = draw(st.integers(2, 6))
    steps = draw(st.lists(st.floats(0.1, 3.0), min_size=n - 1, max_size=n - 1))
    x = np.concatenate([[0.0], np.cumsum(steps)])
    yz = draw(st.lists(st.tuples(st.floats(-3, 3), st.floats(-1, 1)), min_size=n, max_size=n))
    positions = np.column_stack([x, np.asarray(yz)])
    return PlacesGraph.from_arrays(positions, [(i, i + 1) for i in range(n - 1)])


polylines = st.composite(_polyline)


@st.composite
def _graphs(draw: st.DrawFn) -> PlacesGraph:
    k = draw(st.integers(1, 7))
    positions = draw(st.lists(st.tuples(*[st.floats(-5, 5)] * 3), min_size=k, max_size=k))
    edges = draw(st.lists(st.tuples(st.integers(0, k - 1), st.integers(0, k - 1)), max_size=12))
    return PlacesGraph.from_arrays(positions, np.asarray(edges, dtype=np.intp).reshape(-1, 2))


_points: st.SearchStrategy[np.ndarray] = st.lists(st.tuples(*[st.floats(-8, 8)] * 3), min_size=1, max_size=6).map(
    np.asarray
)


@settings(max_examples=80, deadline=None)
@given(graph=_graphs(), a=_points, b=_points)
def test_places_graph_never_shorter_than_straight_line_and_symmetric(
    graph: PlacesGraph, a: np.ndarray, b: np.ndarray
) -> None:
    """On any graph, D >= |p - q| for every pair, and D(a, b) is D(b, a) transposed."""
    d = graph.pairwise(a, b)
    assert d.shape == (len(a), len(b))
    assert np.all(d >= cdist(a, b) - 1e-9)
    np.testing.assert_allclose(graph.pairwise(b, a).T, d, rtol=1e-9, atol=1e-9)


@settings(max_examples=60, deadline=None)
@given(graph=polylines(), data=st.data())
def test_places_graph_points_on_one_edge_exactly_straight(graph: PlacesGraph, data: st.DataObject) -> None:
    """Two points on one edge of a polyline are the straight line apart."""
    e = data.draw(st.integers(0, graph.edges.shape[0] - 1))
    s, t = data.draw(st.floats(0, 1)), data.draw(st.floats(0, 1))
    u, v = graph.positions[graph.edges[e]]
    p, q = u + s * (v - u), u + t * (v - u)
    assert graph.pairwise(p[None], q[None])[0, 0] == pytest.approx(np.linalg.norm(p - q), abs=1e-9)


@settings(max_examples=60, deadline=None)
@given(
    y_a=st.floats(0, 9.5),
    y_b=st.floats(0, 9.5),
    off_a=st.floats(-0.5, 0.5),
    off_b=st.floats(-0.5, 0.5),
)
def test_places_graph_behind_wall_follows_graph(y_a: float, y_b: float, off_a: float, off_b: float) -> None:
    """Two rooms joined by a door at y=10: D is the walk through the door less each end's distance off the graph."""
    a, b = np.array([[2 + off_a, y_a, 0.0]]), np.array([[8 + off_b, y_b, 0.0]])
    walk = (10 - y_a) + 6 + (10 - y_b)
    assert _corridor().pairwise(a, b)[0, 0] == pytest.approx(walk - abs(off_a) - abs(off_b), abs=1e-9)


def _oracle(graph: PlacesGraph, p: np.ndarray, q: np.ndarray) -> float:
    """D by its definition, one pair at a time: project by looping over edges, split them, networkx path."""
    g = nx.Graph()
    g.add_nodes_from(range(graph.positions.shape[0]))
    best: dict[str, tuple[float, tuple[int, int], float, float]] = {}
    for name, point in (("p", p), ("q", q)):
        for (u, v), length in zip(graph.edges.tolist(), graph.lengths.tolist(), strict=True):
            pu, pv = graph.positions[u], graph.positions[v]
            span = float(np.dot(pv - pu, pv - pu))
            t = 0.0 if span == 0 else float(np.clip(np.dot(point - pu, pv - pu) / span, 0, 1))
            gap = float(np.linalg.norm(point - (pu + t * (pv - pu))))
            if name not in best or gap < best[name][0] - 1e-12:
                best[name] = (gap, (u, v), t, length)
        for k in range(graph.positions.shape[0]):  # an isolated place is an edge of length zero
            gap = float(np.linalg.norm(point - graph.positions[k]))
            if (name not in best or gap < best[name][0] - 1e-12) and not np.any(graph.edges == k):
                best[name] = (gap, (k, k), 0.0, 0.0)
    for (u, v), length in zip(graph.edges.tolist(), graph.lengths.tolist(), strict=True):
        if u != v and (not g.has_edge(u, v) or g.edges[u, v]["weight"] > length):
            g.add_edge(u, v, weight=length)
    ends = {}
    for name, (_, (u, v), t, length) in best.items():
        g.add_node(name)
        g.add_edge(name, u, weight=t * length)
        if v != u:
            g.add_edge(name, v, weight=(1 - t) * length)
        ends[name] = best[name][0]
    if best["p"][1] == best["q"][1]:  # both on one edge: straight along it too
        g.add_edge("p", "q", weight=abs(best["p"][2] - best["q"][2]) * best["p"][3])
    try:
        path = float(nx.shortest_path_length(g, "p", "q", weight="weight"))
    except nx.NetworkXNoPath:
        return float("inf")
    return max(float(np.linalg.norm(p - q)), path - ends["p"] - ends["q"])


@settings(max_examples=60, deadline=None)
@given(graph=polylines(), a=_points, b=_points)
def test_places_graph_matches_one_pair_at_a_time_oracle(graph: PlacesGraph, a: np.ndarray, b: np.ndarray) -> None:
    """The vectorised D equals the definition computed pair by pair with networkx."""
    d = graph.pairwise(a, b)
    expected = np.array([[_oracle(graph, p, q) for q in b] for p in a])
    np.testing.assert_allclose(d, expected, rtol=1e-9, atol=1e-9)

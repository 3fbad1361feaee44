"""Travel distance: Euclidean 3D and planar, and shortest paths through a places graph."""

from __future__ import annotations

import networkx as nx
import numpy as np
import pytest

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

"""Spark-DSG files through the real spark-dsg library: graphs it wrote import, ours survive its load and save."""

from __future__ import annotations

import json
import logging
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import pytest
import spark_dsg

from react_sg_client.errors import InvalidSessionError
from react_sg_client.session import BoundingBox, Edge, ObjectNode, SceneNode, SessionData, session_differences
from react_sg_client.spark_dsg import read_spark_dsg, session_from_spark_dsg, write_spark_dsg

SHARED = next(p / "shared" for p in Path(__file__).resolve().parents if (p / "shared" / "data").is_dir())
APARTMENT = SHARED / "data" / "spark_dsg" / "apartment_dsg.json"
WHEN = datetime(2026, 1, 1, tzinfo=UTC)


def _symbol(category: str, index: int) -> int:
    return int(spark_dsg.NodeSymbol(category, index).value)


def _hydra_like_graph() -> spark_dsg.DynamicSceneGraph:
    """A graph built with spark-dsg's own API the way Hydra fills one, with what real runs hold.

    Two objects: O(0) complete, O(1) with no bounding box and no semantic label. Three places whose edges weigh
    -1.77, -0.2 and 0, a room, two agent poses in the agent partition of layer 2 joined to a place, labelspaces and
    a mesh.
    """
    graph = spark_dsg.DynamicSceneGraph()
    chair = spark_dsg.ObjectNodeAttributes()
    chair.position = np.array([1.0, 2.0, 0.5])
    chair.semantic_label = 5
    chair.bounding_box = spark_dsg.BoundingBox(np.array([0.5, 0.5, 1.0]), np.array([1.0, 2.0, 0.5]))
    graph.add_node(2, _symbol("O", 0), chair)
    bare = spark_dsg.ObjectNodeAttributes()  # no box, no label: optional attributes Hydra may leave out
    bare.position = np.array([3.0, 1.0, 0.4])
    graph.add_node(2, _symbol("O", 1), bare)
    for index in range(3):
        place = spark_dsg.PlaceNodeAttributes()
        place.position = np.array([float(index), 1.0, 0.0])
        graph.add_node(3, _symbol("p", index), place)
    room = spark_dsg.RoomNodeAttributes()
    room.position = np.array([1.0, 1.0, 0.0])
    room.semantic_label = 1
    graph.add_node(4, _symbol("R", 0), room)
    for index in range(2):
        agent = spark_dsg.AgentNodeAttributes()
        agent.position = np.array([0.0, float(index), 0.0])
        graph.add_node(2, _symbol("a", index), agent, ord("a"))
        graph.insert_edge(_symbol("a", index), _symbol("p", 0))
    for (a, b), weight in (((0, 1), -1.77), ((1, 2), -0.2), ((0, 2), 0.0)):
        info = spark_dsg.EdgeAttributes()
        info.weight = weight
        graph.insert_edge(_symbol("p", a), _symbol("p", b), info)
    graph.insert_edge(_symbol("O", 0), _symbol("p", 1))
    graph.insert_edge(_symbol("O", 1), _symbol("p", 2))
    for index in range(3):
        graph.insert_edge(_symbol("R", 0), _symbol("p", index))
    graph.set_labelspace(spark_dsg.Labelspace({5: "chair"}), 2, 0)
    graph.set_labelspace(spark_dsg.Labelspace({1: "kitchen"}), 4, 0)
    mesh = spark_dsg.Mesh(False, False, False, False)
    mesh.set_vertices(np.random.default_rng(0).random((6, 4)))  # rows x, y, z, r, g, b
    mesh.set_faces(np.array([[0, 1, 2]], dtype=np.uint32).T)
    graph.mesh = mesh
    return graph


@pytest.fixture(params=[".json", ".sparkdsg"])
def hydra_file(request: pytest.FixtureRequest, tmp_path: Path) -> Path:
    """The Hydra-like graph saved by spark-dsg, as JSON and as binary."""
    path = tmp_path / f"dsg{request.param}"
    _hydra_like_graph().save(str(path), include_mesh=True)
    return path


def test_read_spark_dsg_library_written_graph_imports_tolerating_hydra_output(
    hydra_file: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """Negative and zero weights, agents, a mesh and an object without box or label import, one warning per kind."""
    with caplog.at_level(logging.WARNING, logger="react_sg_client.spark_dsg"):
        session = read_spark_dsg(hydra_file, started_at=WHEN)
    assert [o.symbol for o in session.objects] == ["O(0)", "O(1)"]
    chair, bare = session.objects
    assert chair.semantic_label == "chair" and chair.bbox is not None
    np.testing.assert_allclose(chair.bbox.min, [0.75, 1.75, 0.0])
    assert bare.semantic_label == "unknown" and bare.bbox is None
    assert [r.semantic_label for r in session.rooms] == ["kitchen"] and len(session.places) == 3
    weights = {frozenset((e.source, e.target)): e.weight for e in session.edges}
    assert weights[frozenset(("p(0)", "p(1)"))] == 0.0 and weights[frozenset(("p(1)", "p(2)"))] == 0.0
    assert len(session.edges) == 3 + 2 + 3  # agent edges dropped, every other edge kept
    messages = [r.getMessage() for r in caplog.records]
    for kind, count in (
        ("agent nodes dropped", 2),
        ("edges with a negative weight", 2),
        ("edges with weight 0", 1),
        ("objects without a bounding box", 1),
        ("objects without a semantic label", 1),
        ("mesh ignored", 1),
    ):
        found = [m for m in messages if kind in m]
        assert len(found) == 1, (kind, messages)
        assert f": {count} {kind}" in found[0]


def test_read_spark_dsg_binary_and_json_of_one_graph_equal(tmp_path: Path) -> None:
    """The binary and the JSON encodings of one graph import as the same session."""
    graph = _hydra_like_graph()
    graph.save(str(tmp_path / "g.json"))
    graph.save(str(tmp_path / "g.sparkdsg"))
    as_json = read_spark_dsg(tmp_path / "g.json", session_id="s", started_at=WHEN)
    as_binary = read_spark_dsg(tmp_path / "g.sparkdsg", session_id="s", started_at=WHEN)
    assert session_differences(as_json, as_binary) == []


def test_read_spark_dsg_apartment_every_encoding_same_session(tmp_path: Path) -> None:
    """The real Hydra apartment imports from its old encoding and from spark-dsg's current JSON and binary."""
    old = read_spark_dsg(APARTMENT, map_name="apt", session_id="apt", started_at=WHEN)
    assert len(old.objects) == 7 and len(old.places) == 185
    graph = spark_dsg.DynamicSceneGraph.load(str(APARTMENT))
    for suffix in (".json", ".sparkdsg"):
        graph.save(str(tmp_path / f"apt{suffix}"))
        again = read_spark_dsg(tmp_path / f"apt{suffix}", map_name="apt", session_id="apt", started_at=WHEN)
        assert session_differences(old, again) == [], suffix
    assert "SPARK_DSG_header" in json.loads((tmp_path / "apt.json").read_text())


def test_read_spark_dsg_old_react_export_keeps_attributes_and_labels(tmp_path: Path) -> None:
    """Files this project wrote before spark-dsg (old encoding, react_attributes, metadata.labelspace) still read."""
    document = json.loads(APARTMENT.read_text())
    document["metadata"] = {"labelspace": {"5": "chair", "11": "picture", "16": "table"}}
    first = next(n for n in document["nodes"] if n["attributes"]["type"] == "ObjectNodeAttributes")
    first["attributes"]["react_attributes"] = {"object_id": "4b0e0b52-0000-0000-0000-000000000001", "seen": 3}
    (tmp_path / "old.json").write_text(json.dumps(document))
    session = read_spark_dsg(tmp_path / "old.json")
    assert {o.semantic_label for o in session.objects} == {"chair", "picture", "table"}
    symbol = f"O({first['id'] & ((1 << 56) - 1)})"
    assert session.object(symbol).attributes == first["attributes"]["react_attributes"]


def _our_session() -> SessionData:
    objects = tuple(
        ObjectNode(
            symbol=f"O({i})",
            semantic_label=("chair", "table")[i % 2],
            position=np.array([0.1 * i + 1 / 3, 2.0 / 7, 0.3]),
            bbox=BoundingBox(
                np.array([0.1 * i, 0.1, 0.0]),
                np.array([0.1 * i + 0.123456789, 0.5, 0.9]),
                oriented_size=np.array([0.1 + 1 / 7, 0.3, 0.9]) if i % 2 else None,
            ),
            attributes={"caption": f"object {i}", "object_id": f"00000000-0000-0000-0000-00000000000{i}"},
        )
        for i in range(4)
    )
    places = (SceneNode(3, "p(0)", "", np.array([0.0, 0.0, 0.0])), SceneNode(3, "p(1)", "", np.array([1.0, 0, 0])))
    rooms = (SceneNode(4, "R(0)", "kitchen", np.array([0.5, 0.5, 0.0]), {"area": 12.5}),)
    edges = (
        Edge("p(0)", "p(1)", 1.0),
        Edge("R(0)", "p(0)", 1.0),
        Edge("R(0)", "p(1)", 1.0),
        *(Edge(f"O({i})", "p(0)", 0.25 * i) for i in range(4)),
    )
    return SessionData("m", "hydra", "s", WHEN, objects=objects, places=places, rooms=rooms, edges=edges)


@pytest.mark.parametrize(("ours", "theirs"), [(".json", ".json"), (".json", ".sparkdsg"), (".sparkdsg", ".json")])
def test_write_spark_dsg_then_library_load_save_keeps_everything(tmp_path: Path, ours: str, theirs: str) -> None:
    """Written by us, loaded and saved again by spark-dsg, our reader gets every identity and attribute back."""
    session = _our_session()
    written = write_spark_dsg(session, tmp_path / f"ours{ours}")
    spark_dsg.DynamicSceneGraph.load(str(written)).save(str(tmp_path / f"theirs{theirs}"))
    again = read_spark_dsg(tmp_path / f"theirs{theirs}", map_name="m", session_id="s", started_at=WHEN)
    assert session_differences(session, again) == []
    assert {o.attributes["object_id"] for o in again.objects} == {o.attributes["object_id"] for o in session.objects}


def test_read_spark_dsg_oriented_boxes_give_corners_and_own_sides(tmp_path: Path) -> None:
    """An OBB turned about z and a RAABB read as the axis-aligned box of their corners with their own sides; a
    tilted OBB gives its corners' box only; an AABB has no oriented sides."""
    yaw = np.pi / 6
    c, s = np.cos(yaw), np.sin(yaw)
    upright = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    tilted = np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])
    dims, centre = np.array([0.165, 0.12, 0.12]), np.array([1.0, 2.0, 0.8])
    boxes = [
        spark_dsg.BoundingBox(spark_dsg.BoundingBoxType.OBB, dims, centre, upright),
        spark_dsg.BoundingBox(dims, centre, yaw),
        spark_dsg.BoundingBox(spark_dsg.BoundingBoxType.OBB, dims, centre, tilted),
        spark_dsg.BoundingBox(dims, centre),
    ]
    graph = spark_dsg.DynamicSceneGraph()
    for index, box in enumerate(boxes):
        attributes = spark_dsg.ObjectNodeAttributes()
        attributes.position = centre
        attributes.bounding_box = box
        graph.add_node(2, _symbol("O", index), attributes)
    graph.save(str(tmp_path / "obb.json"))
    session = read_spark_dsg(tmp_path / "obb.json", started_at=WHEN)
    obb, raabb, tilt, aabb = (session.object(f"O({k})").bbox for k in range(4))
    for box, rotation in ((obb, upright), (raabb, upright), (tilt, tilted)):
        assert box is not None
        corners = (np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]) * dims / 2) @ rotation.T
        np.testing.assert_allclose(box.min, centre + corners.min(axis=0), atol=1e-6)
        np.testing.assert_allclose(box.max, centre + corners.max(axis=0), atol=1e-6)
    assert obb is not None and obb.oriented_size is not None and raabb is not None and raabb.oriented_size is not None
    np.testing.assert_allclose(obb.oriented_size, dims, atol=1e-6)
    np.testing.assert_allclose(raabb.oriented_size, dims, atol=1e-6)
    assert tilt is not None and tilt.oriented_size is None and aabb is not None and aabb.oriented_size is None


def test_bounding_box_oriented_sides_must_be_positive() -> None:
    """A box's oriented sides are three positive numbers."""
    with pytest.raises(InvalidSessionError, match=r"oriented_size: sides must be > 0"):
        BoundingBox(np.zeros(3), np.ones(3), oriented_size=np.array([0.2, 0.0, 0.1]))
    with pytest.raises(InvalidSessionError, match=r"oriented_size: expected shape"):
        BoundingBox(np.zeros(3), np.ones(3), oriented_size=np.array([0.2, 0.1]))


def test_write_spark_dsg_unknown_extension_refused(tmp_path: Path) -> None:
    """Only .json and .sparkdsg name a Spark-DSG encoding."""
    with pytest.raises(InvalidSessionError, match=r"\.json or \.sparkdsg"):
        write_spark_dsg(_our_session(), tmp_path / "graph.txt")


def _document(tmp_path: Path) -> dict:
    write_spark_dsg(_our_session(), tmp_path / "g.json")
    return dict(json.loads((tmp_path / "g.json").read_text()))


def _import(document: dict) -> SessionData:
    return session_from_spark_dsg(document, source="g.json", map_name="m", robot="r", session_id="s", started_at=WHEN)


def test_spark_dsg_nan_position_refused_naming_node(tmp_path: Path) -> None:
    """A NaN position is refused with the node's index and symbol."""
    document = _document(tmp_path)
    document["nodes"][1]["attributes"]["position"][0] = float("nan")
    with pytest.raises(InvalidSessionError, match=r"g\.json: nodes\[1\]\.attributes\.position: node O\(1\)"):
        _import(document)


def test_spark_dsg_binary_nan_position_refused_naming_node(tmp_path: Path) -> None:
    """A binary file (which can hold NaN) with a NaN position is refused naming the node."""
    graph = _hydra_like_graph()
    graph.get_node(_symbol("O", 1)).attributes.position = np.array([np.nan, 0.0, 0.0])
    graph.save(str(tmp_path / "nan.sparkdsg"))
    with pytest.raises(InvalidSessionError, match=r"nan\.sparkdsg: node O\(1\): position must be 3 finite"):
        read_spark_dsg(tmp_path / "nan.sparkdsg")


def test_spark_dsg_duplicate_node_id_refused_naming_both(tmp_path: Path) -> None:
    """A node id given twice is refused naming the symbol and both places."""
    document = _document(tmp_path)
    document["nodes"].append(json.loads(json.dumps(document["nodes"][2])))
    last = len(document["nodes"]) - 1
    with pytest.raises(
        InvalidSessionError, match=rf"nodes\[{last}\]\.id: duplicate node O\(2\) \(first at nodes\[2\]\)"
    ):
        _import(document)


def test_spark_dsg_edge_to_missing_node_refused_naming_edge(tmp_path: Path) -> None:
    """An edge whose end is not in the graph is refused naming the edge and the missing node."""
    document = _document(tmp_path)
    document["edges"][0]["target"] = _symbol("p", 99)
    with pytest.raises(InvalidSessionError, match=r"edges\[0\]\.target: node p\(99\) is not in the graph"):
        _import(document)


def test_read_spark_dsg_garbage_binary_refused_naming_file(tmp_path: Path) -> None:
    """A file that is neither JSON nor a spark-dsg binary is refused with its path."""
    bad = tmp_path / "broken.sparkdsg"
    bad.write_bytes(b"\xdd\x00 not a scene graph")
    with pytest.raises(InvalidSessionError, match=r"broken\.sparkdsg: spark-dsg cannot load it"):
        read_spark_dsg(bad)

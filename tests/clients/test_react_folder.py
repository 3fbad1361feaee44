"""The REACT folder reader and the one way in (react_sg_client.readers), on folders the simulator writes."""

from __future__ import annotations

import json
import os
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from lab.sim.react_layout import write_react_folder
from lab.sim.robot import CameraSettings, RobotSettings, render_session
from lab.sim.scenes import scene_from_name
from react_sg_client.dump import write_dump
from react_sg_client.errors import InvalidSessionError, UnsafePathError
from react_sg_client.react_folder import read_react_folder
from react_sg_client.readers import SessionFormat, detect_session, expand_session_paths, find_session_root, read_session
from react_sg_client.session import SessionData, decode_symbol

MAP_VIEWS = "map_views/map_views.json"
INSTANCE_VIEWS = "instance_views/instance_views.json"


@pytest.fixture(scope="module")
def session() -> SessionData:
    """Session 1 of a small generated room at 160×120, at most three views per object."""
    spec = scene_from_name("generated:objects=6,size=6x5,seed=5", sessions=1)
    settings = RobotSettings(stop_spacing=1.5, camera=CameraSettings(width=160, height=120), max_views_per_object=3)
    return render_session(spec, 0, settings).session


@pytest.fixture
def folder(session: SessionData, tmp_path: Path) -> Path:
    """The session written as a REACT folder ``lab/run_7``."""
    return write_react_folder(session, tmp_path / "lab" / "run_7")


def _edit(folder: Path, rel: str, change: object) -> None:
    path = folder / rel
    data = json.loads(path.read_text())
    change(data)  # type: ignore[operator]
    path.write_text(json.dumps(data))


def test_react_folder_read_names_views_and_defaults(folder: Path, session: SessionData) -> None:
    """Labels are class names, masks and frames come back exactly, and names default to folder, parent and mtime."""
    assert not (folder / "session.json").exists()
    stamp = datetime(2026, 5, 4, 3, 2, 1, tzinfo=UTC).timestamp()
    os.utime(folder / "backend" / "dsg.json", (stamp, stamp))
    data = read_react_folder(folder)
    assert (data.map_name, data.session_id, data.robot) == ("lab", "run_7", "hydra")
    assert data.started_at == datetime(2026, 5, 4, 3, 2, 1, tzinfo=UTC)
    assert [o.semantic_label for o in data.objects] == [o.semantic_label for o in session.objects]
    assert all(frame.intrinsics is None and frame.world_T_camera is None for frame in data.frames)
    for ours, theirs in zip(data.objects, session.objects, strict=True):
        assert ours.symbol == theirs.symbol
        np.testing.assert_allclose(ours.position, theirs.position)
        assert [v.frame_id for v in ours.views] == [v.frame_id for v in theirs.views]
        assert all(np.array_equal(a.mask, b.mask) for a, b in zip(ours.views, theirs.views, strict=True))
    assert all(np.array_equal(a.rgb, b.rgb) for a, b in zip(data.frames, session.frames, strict=True))
    assert len(data.places) == len(session.places) and len(data.edges) == len(session.edges)


def test_react_folder_read_arguments_win_and_camera_used_when_present(folder: Path, session: SessionData) -> None:
    """Given names override the defaults; intrinsics, a pose and a stamp in map_views.json are kept."""
    k = session.frames[0].intrinsics
    assert k is not None and session.frames[0].world_T_camera is not None
    pose = session.frames[0].world_T_camera.tolist()
    intrinsics = {"width": k.width, "height": k.height, "fx": k.fx, "fy": k.fy, "cx": k.cx, "cy": k.cy}
    _edit(folder, MAP_VIEWS, lambda d: d[0].update(intrinsics=intrinsics, world_T_camera=pose, stamp=1.5))
    when = datetime(2025, 1, 1, tzinfo=UTC)
    data = read_react_folder(folder, map_name="flat", robot="spot", session_id="s1", started_at=when)
    assert (data.map_name, data.robot, data.session_id, data.started_at) == ("flat", "spot", "s1", when)
    assert data.frames[0].intrinsics == k and data.frames[0].stamp == 1.5
    np.testing.assert_array_equal(data.frames[0].world_T_camera, session.frames[0].world_T_camera)
    assert data.frames[1].intrinsics is None


def test_react_folder_read_object_without_views_named_by_class_id(folder: Path, session: SessionData) -> None:
    """An object missing from instance_views.json takes the name another entry gives its class id."""
    entries = json.loads((folder / INSTANCE_VIEWS).read_text())
    ids = [e["class_id"] for e in entries]
    index = next(i for i, class_id in enumerate(ids) if ids.count(class_id) > 1)  # a kind the scene has twice
    dropped = entries[index]
    _edit(folder, INSTANCE_VIEWS, lambda d: d.pop(index))
    data = read_react_folder(folder)
    obj = data.object(decode_symbol(dropped["node_id"]))
    assert obj.views == () and obj.semantic_label == dropped["name"]


def test_react_folder_read_graph_with_mesh_name(folder: Path) -> None:
    """backend/dsg_with_mesh.json is read when backend/dsg.json is not there."""
    (folder / "backend" / "dsg.json").rename(folder / "backend" / "dsg_with_mesh.json")
    assert len(read_react_folder(folder).objects) == len(json.loads((folder / INSTANCE_VIEWS).read_text()))
    assert detect_session(folder).description == "REACT folder (backend/dsg_with_mesh.json)"


def test_react_folder_read_view_of_unknown_node_refused(folder: Path) -> None:
    """Views of a node that is not in the graph are refused, naming instance_views.json."""
    _edit(folder, INSTANCE_VIEWS, lambda d: d[0].update(node_id=d[0]["node_id"] + 1000))
    with pytest.raises(InvalidSessionError, match=r"instance_views\.json: views of nodes not in the graph"):
        read_react_folder(folder)


def test_react_folder_read_mask_of_wrong_size_refused(folder: Path) -> None:
    """A mask that does not have its frame's size is refused, naming the entry and field."""
    entries = json.loads((folder / INSTANCE_VIEWS).read_text())
    Image.new("L", (5, 5)).save(folder / entries[0]["masks"][0]["file"])
    with pytest.raises(InvalidSessionError, match=r"instance_views\.json: \[0\]\.masks\[0\]\.file: .* is 5×5"):
        read_react_folder(folder)


def test_react_folder_read_absolute_frame_path_refused(folder: Path) -> None:
    """A frame path outside the folder is refused before anything is opened."""
    _edit(folder, MAP_VIEWS, lambda d: d[0].update(file="/etc/passwd"))
    with pytest.raises(UnsafePathError, match=r"map_views\.json: \[0\]\.file"):
        read_react_folder(folder)


def test_readers_detect_each_format_and_expand_folder_in_name_order(session: SessionData, tmp_path: Path) -> None:
    """Dump, REACT folder, Spark-DSG JSON and binary are told apart; a folder of sessions expands by name."""
    scans = tmp_path / "scans"
    write_react_folder(session, scans / "b_react")
    write_dump(session, scans / "a_dump")
    (scans / "notes").mkdir()  # neither: skipped inside a folder of sessions
    graph = scans / "b_react" / "backend" / "dsg.json"
    binary = tmp_path / "run.sparkdsg"
    binary.write_bytes(b"\x00")
    assert detect_session(scans / "a_dump").format is SessionFormat.DUMP
    assert detect_session(scans / "b_react").format is SessionFormat.REACT_FOLDER
    assert detect_session(graph).format is SessionFormat.SPARK_DSG_JSON
    assert detect_session(binary).format is SessionFormat.SPARK_DSG_BINARY
    expanded = expand_session_paths([scans, graph])
    assert [(s.path.name, s.format) for s in expanded] == [
        ("a_dump", SessionFormat.DUMP),
        ("b_react", SessionFormat.REACT_FOLDER),
        ("dsg.json", SessionFormat.SPARK_DSG_JSON),
    ]
    with pytest.raises(InvalidSessionError, match="not a session folder"):
        expand_session_paths([scans / "notes"])
    assert find_session_root(tmp_path / "scans" / "b_react") == scans / "b_react"
    with pytest.raises(InvalidSessionError, match="exactly one session folder"):
        find_session_root(scans)


def test_readers_read_session_same_objects_from_dump_folder_and_graph(session: SessionData, tmp_path: Path) -> None:
    """A dump, a REACT folder and its bare graph give the same objects; names given win over each default."""
    dump = read_session(write_dump(session, tmp_path / "dump"), map_name="m")
    react = read_session(write_react_folder(session, tmp_path / "react"), map_name="m")
    graph = read_session(tmp_path / "react" / "backend" / "dsg.json", map_name="m", robot="spot")
    assert (dump.map_name, dump.robot, dump.session_id) == ("m", session.robot, session.session_id)
    assert (graph.map_name, graph.robot, graph.session_id) == ("m", "spot", "dsg")
    assert [o.symbol for o in dump.objects] == [o.symbol for o in react.objects] == [o.symbol for o in graph.objects]
    assert [o.semantic_label for o in dump.objects] == [o.semantic_label for o in react.objects]
    assert graph.frames == () and all(o.views == () for o in graph.objects)

"""Session dumps: the paper's layout with relative paths, exact round trip, refusal of unsafe or bad files."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from lab.sim.robot import RenderedSession
from react_sg_client.dump import GRAPH_FILE, INSTANCE_VIEWS_FILE, MAP_VIEWS_FILE, read_dump, write_dump
from react_sg_client.errors import InvalidSessionError, UnsafePathError
from react_sg_client.session import session_differences


@pytest.fixture(scope="module")
def dump_dir(tmp_path_factory: pytest.TempPathFactory, tiny_rendered: RenderedSession) -> Path:
    """The tiny rendered session written once."""
    return write_dump(tiny_rendered.session, tmp_path_factory.mktemp("dump") / "session_1")


def _edit(source: Path, tmp_path: Path, rel: str, change: object) -> Path:
    """A copy of the dump whose JSON file ``rel`` went through ``change`` (a function of the parsed JSON)."""
    import shutil

    target = tmp_path / "edited"
    shutil.copytree(source, target)
    data = json.loads((target / rel).read_text())
    change(data)  # type: ignore[operator]
    (target / rel).write_text(json.dumps(data))
    return target


def test_dump_round_trip_equal(dump_dir: Path, tiny_rendered: RenderedSession) -> None:
    """Reading a written dump gives back the same session, pixels and masks exactly."""
    assert session_differences(tiny_rendered.session, read_dump(dump_dir)) == []


def test_dump_layout_relative_paths(dump_dir: Path) -> None:
    """The dump has the reference layout and every file reference is relative and exists."""
    for rel in (GRAPH_FILE, MAP_VIEWS_FILE, INSTANCE_VIEWS_FILE, "session.json"):
        assert (dump_dir / rel).is_file()
    files = [e["file"] for e in json.loads((dump_dir / MAP_VIEWS_FILE).read_text())]
    for entry in json.loads((dump_dir / INSTANCE_VIEWS_FILE).read_text()):
        files += [m["file"] for m in entry["masks"]]
    assert all(not f.startswith("/") and (dump_dir / f).is_file() for f in files)
    graph = json.loads((dump_dir / GRAPH_FILE).read_text())
    assert {"SPARK_DSG_header", "nodes", "edges", "layer_keys", "directed"} <= graph.keys()  # written by spark-dsg


@pytest.mark.parametrize("bad", ["../outside.png", "/etc/passwd", "map_views/../../x.png"])
def test_dump_read_escaping_path_raises(dump_dir: Path, tmp_path: Path, bad: str) -> None:
    """A frame path that is absolute or climbs out of the dump is refused, naming the field."""
    edited = _edit(dump_dir, tmp_path, MAP_VIEWS_FILE, lambda d: d[0].update(file=bad))
    with pytest.raises(UnsafePathError, match=r"\[0\]\.file"):
        read_dump(edited)


def test_dump_read_symlink_out_raises(dump_dir: Path, tmp_path: Path) -> None:
    """A mask file that is a symlink pointing outside the dump is refused."""
    edited = _edit(dump_dir, tmp_path, MAP_VIEWS_FILE, lambda d: None)
    outside = tmp_path / "secret.png"
    outside.write_bytes(b"")
    entries = json.loads((edited / INSTANCE_VIEWS_FILE).read_text())
    mask = edited / entries[0]["masks"][0]["file"]
    mask.unlink()
    mask.symlink_to(outside)
    with pytest.raises(UnsafePathError, match="outside the dump"):
        read_dump(edited)


def test_dump_read_missing_field_names_file_and_field(dump_dir: Path, tmp_path: Path) -> None:
    """A map view without its stamp is reported with the file and the field."""
    edited = _edit(dump_dir, tmp_path, MAP_VIEWS_FILE, lambda d: d[1].pop("stamp"))
    with pytest.raises(InvalidSessionError, match=r"map_views\.json: \[1\]\.stamp"):
        read_dump(edited)


def test_dump_read_bad_position_names_node(dump_dir: Path, tmp_path: Path) -> None:
    """A graph node with a two-element position is reported with its index and field."""
    edited = _edit(dump_dir, tmp_path, GRAPH_FILE, lambda d: d["nodes"][0]["attributes"].update(position=[1, 2]))
    with pytest.raises(InvalidSessionError, match=r"dsg\.json: nodes\[0\]\.attributes\.position"):
        read_dump(edited)


def test_dump_read_view_on_unknown_frame_raises(dump_dir: Path, tmp_path: Path) -> None:
    """A mask that refers to a map view not in the dump is refused."""
    edited = _edit(dump_dir, tmp_path, INSTANCE_VIEWS_FILE, lambda d: d[0]["masks"][0].update(map_view_id=10**6))
    with pytest.raises(InvalidSessionError, match="no map view 1000000"):
        read_dump(edited)


def test_dump_read_not_a_dump_raises(tmp_path: Path) -> None:
    """An empty directory is reported as not a session dump."""
    with pytest.raises(InvalidSessionError, match="not a session dump"):
        read_dump(tmp_path)

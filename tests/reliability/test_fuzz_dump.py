"""Property-based fuzzing of the session-dump reader and the Spark-DSG importer: every bad input is refused
with :class:`InvalidSessionError` naming where, never a bare KeyError / TypeError / ValueError / OverflowError."""

from __future__ import annotations

import copy
import json
import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from lab.fleet.sessions import tiny_session
from react_sg_client.dump import GRAPH_FILE, INSTANCE_VIEWS_FILE, MAP_VIEWS_FILE, SESSION_FILE, read_dump, write_dump
from react_sg_client.errors import InvalidSessionError, UnsafePathError
from react_sg_client.session import SessionData
from react_sg_client.spark_dsg import session_from_spark_dsg

APARTMENT = Path(__file__).resolve().parents[3] / "shared" / "data" / "spark_dsg" / "apartment_dsg.json"
JSON_FILES = (SESSION_FILE, GRAPH_FILE, MAP_VIEWS_FILE, INSTANCE_VIEWS_FILE)
FUZZ = settings(
    max_examples=60, deadline=None, database=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)

#: Values that have broken readers before: wrong types, NaN, unbounded ints, NUL text, escaping paths.
NASTY: st.SearchStrategy[Any] = st.one_of(
    st.none(),
    st.booleans(),
    st.sampled_from([0, -1, 2**64, 10**400, -(10**400), 1e308, float("nan"), float("inf"), -0.0]),
    st.sampled_from(["", "\x00", "x" * 1000, "../../etc/passwd", "/etc/passwd", "a\\b", "O(1)", "\ud800"]),
    st.integers(),
    st.floats(),
    st.text(max_size=20),
    st.lists(st.integers(), max_size=5),
    st.just([[10**400] * 4] * 4),
    st.dictionaries(st.text(max_size=5), st.integers(), max_size=3),
)


def _paths(value: Any, prefix: tuple[Any, ...] = ()) -> Iterator[tuple[Any, ...]]:
    """Every location inside a JSON document (the root included)."""
    yield prefix
    if isinstance(value, dict):
        for key, item in value.items():
            yield from _paths(item, (*prefix, key))
    elif isinstance(value, list):
        for index, item in enumerate(value[:3]):  # the first few items are representative
            yield from _paths(item, (*prefix, index))


def _mutate(document: Any, path: tuple[Any, ...], action: str, replacement: Any) -> Any:
    """``document`` with the value at ``path`` replaced or deleted."""
    if not path:
        return replacement
    parent = document
    for step in path[:-1]:
        parent = parent[step]
    if action == "delete":
        del parent[path[-1]]
    else:
        parent[path[-1]] = replacement
    return document


def _dumps(value: Any) -> str:
    # Non-standard JSON on purpose (NaN, Infinity, lone surrogates): Python's reader accepts it.
    return json.dumps(value, allow_nan=True)


def _read(root: Path) -> SessionData | None:
    """read_dump, where refusing with the package's error is a pass; any other exception fails the test."""
    try:
        return read_dump(root)
    except InvalidSessionError as exc:
        assert str(exc), "an error must say what is wrong"
        return None


@pytest.fixture(scope="module")
def pristine(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A valid dump of a small session with one frame and one mask per object."""
    return write_dump(tiny_session("m", "r", "s", with_images=True), tmp_path_factory.mktemp("dump") / "d")


@pytest.fixture
def scratch(tmp_path: Path) -> Path:
    """Where each example copies the dump it breaks."""
    return tmp_path


def _copy(pristine: Path, scratch: Path) -> Path:
    target = scratch / "case"
    shutil.rmtree(target, ignore_errors=True)
    shutil.copytree(pristine, target)
    return target


@FUZZ
@given(data=st.data(), which=st.sampled_from(JSON_FILES), action=st.sampled_from(["replace", "delete"]), value=NASTY)
def test_read_dump_mutated_json_refused_with_invalid_session_error(
    pristine: Path, scratch: Path, data: st.DataObject, which: str, action: str, value: Any
) -> None:
    """Any one JSON value of a dump replaced by a nasty one (or deleted) reads fine or raises InvalidSessionError."""
    root = _copy(pristine, scratch)
    document = json.loads((root / which).read_text())
    path = data.draw(st.sampled_from(list(_paths(document))), label="path")
    if action == "delete" and not path:
        action = "replace"
    (root / which).write_text(_dumps(_mutate(document, path, action, value)), encoding="utf-8", errors="surrogatepass")
    _read(root)


@FUZZ
@given(
    which=st.sampled_from((*JSON_FILES, "map_views/000000.png", "instance_views/masks")),
    damage=st.sampled_from(["truncate", "flip", "empty", "remove", "deep", "binary"]),
    cut=st.floats(min_value=0.0, max_value=1.0),
)
def test_read_dump_damaged_files_refused_with_invalid_session_error(
    pristine: Path, scratch: Path, which: str, damage: str, cut: float
) -> None:
    """Truncated, bit-flipped, empty, missing, absurdly nested or binary files are refused with InvalidSessionError."""
    root = _copy(pristine, scratch)
    target = root / which
    if target.is_dir():
        target = sorted(target.iterdir())[0]
    raw = target.read_bytes()
    if damage == "truncate":
        target.write_bytes(raw[: int(len(raw) * cut)])
    elif damage == "flip":
        index = min(int(len(raw) * cut), len(raw) - 1)
        target.write_bytes(raw[:index] + bytes([raw[index] ^ 0xFF]) + raw[index + 1 :])
    elif damage == "empty":
        target.write_bytes(b"")
    elif damage == "remove":
        target.unlink()
    elif damage == "deep":
        target.write_text("[" * 100_000 + "]" * 100_000)
    else:
        target.write_bytes(bytes(range(256)) * 4)
    _read(root)


@pytest.mark.parametrize("rel", ["../outside.png", "/etc/passwd", "map_views/../../outside.png", "a\\..\\b.png"])
def test_read_dump_escaping_file_path_refused_unsafe(pristine: Path, scratch: Path, rel: str) -> None:
    """A frame file path that is absolute or leaves the dump is refused as unsafe, and nothing is read from there."""
    root = _copy(pristine, scratch)
    (scratch / "outside.png").write_bytes((root / "map_views" / "000000.png").read_bytes())
    views = json.loads((root / MAP_VIEWS_FILE).read_text())
    views[0]["file"] = rel
    (root / MAP_VIEWS_FILE).write_text(json.dumps(views))
    with pytest.raises(UnsafePathError, match=r"\[0\]\.file"):
        read_dump(root)


def test_read_dump_symlink_out_of_dump_refused_unsafe(pristine: Path, scratch: Path) -> None:
    """A mask that is a symlink to a file outside the dump is refused as unsafe."""
    root = _copy(pristine, scratch)
    outside = scratch / "secret.png"
    mask = sorted((root / "instance_views" / "masks").iterdir())[0]
    outside.write_bytes(mask.read_bytes())
    mask.unlink()
    mask.symlink_to(outside)
    with pytest.raises(UnsafePathError, match="outside the dump"):
        read_dump(root)


def test_read_dump_image_with_oversized_header_refused_before_decoding(pristine: Path, scratch: Path) -> None:
    """A mask PNG much larger than its frame is refused by its header size, not decoded."""
    from PIL import Image

    root = _copy(pristine, scratch)
    mask = sorted((root / "instance_views" / "masks").iterdir())[0]
    Image.new("L", (20_000, 20_000)).save(mask, format="PNG")
    with pytest.raises(InvalidSessionError, match=r"masks\[0\]\.file"):
        read_dump(root)


@pytest.fixture(scope="module")
def apartment() -> dict[str, Any]:
    """The real Hydra apartment graph (Spark-DSG JSON)."""
    data: dict[str, Any] = json.loads(APARTMENT.read_text())
    # A few nodes of each kind keep every example's deep copy cheap; the structure is what is fuzzed.
    data["nodes"] = data["nodes"][:4] + [n for n in data["nodes"] if n.get("layer") in (3, 4, 5)][:6]
    data["edges"] = data["edges"][:10]
    return data


@FUZZ
@given(data=st.data(), action=st.sampled_from(["replace", "delete"]), value=NASTY)
def test_spark_dsg_mutated_graph_refused_with_invalid_session_error(
    apartment: dict[str, Any], data: st.DataObject, action: str, value: Any
) -> None:
    """Any one value of a real Spark-DSG graph replaced or deleted imports fine or raises InvalidSessionError."""
    from datetime import UTC, datetime

    document = copy.deepcopy(apartment)
    path = data.draw(st.sampled_from(list(_paths(document))), label="path")
    if action == "delete" and not path:
        action = "replace"
    mutated = _mutate(document, path, action, value)
    try:
        session_from_spark_dsg(
            mutated, source="apartment.json", map_name="m", robot="r", session_id="s", started_at=datetime.now(UTC)
        )
    except InvalidSessionError as exc:
        assert str(exc).startswith("apartment.json") or "node" in str(exc), str(exc)


@pytest.mark.parametrize("rel", ["map_views/\x00.png", "map_views/\ud800.png"])
def test_read_dump_unencodable_file_path_refused_invalid_session(pristine: Path, scratch: Path, rel: str) -> None:
    """A mask file path with a NUL or a lone surrogate is refused naming the field, not failed inside the OS call."""
    root = _copy(pristine, scratch)
    views = json.loads((root / INSTANCE_VIEWS_FILE).read_text())
    views[0]["masks"][0]["file"] = rel
    (root / INSTANCE_VIEWS_FILE).write_text(json.dumps(views))
    with pytest.raises(InvalidSessionError, match=r"masks\[0\]\.file.*not a valid file path"):
        read_dump(root)


def test_spark_dsg_non_string_node_type_refused_naming_field(apartment: dict[str, Any]) -> None:
    """An attribute type that is not a string (here a list) is refused naming the node, not a TypeError."""
    from datetime import UTC, datetime

    document = copy.deepcopy(apartment)
    document["nodes"][1]["attributes"]["type"] = ["ObjectNodeAttributes"]
    with pytest.raises(InvalidSessionError, match=r"nodes\[1\]\.attributes\.type"):
        session_from_spark_dsg(
            document, source="apartment.json", map_name="m", robot="r", session_id="s", started_at=datetime.now(UTC)
        )

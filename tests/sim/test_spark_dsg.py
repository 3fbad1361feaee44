"""Spark-DSG import: the real Hydra apartment graph, counted independently from its raw JSON; errors."""

from __future__ import annotations

import json
from collections import Counter
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from react_sg_client.errors import InvalidSessionError
from react_sg_client.session import decode_symbol, encode_symbol, session_differences
from react_sg_client.spark_dsg import read_spark_dsg, session_from_spark_dsg, session_to_spark_dsg

# ../shared beside the checkout (a worktree may sit one level deeper than the main checkout).
SHARED = next(p / "shared" for p in Path(__file__).resolve().parents if (p / "shared" / "data").is_dir())
APARTMENT = SHARED / "data" / "spark_dsg" / "apartment_dsg.json"
WHEN = datetime(2025, 1, 1, tzinfo=UTC)


@pytest.fixture(scope="module")
def raw() -> dict[str, Any]:
    """The apartment graph as plain JSON."""
    return json.loads(APARTMENT.read_text())  # type: ignore[no-any-return]


def _of_type(raw: dict[str, Any], kind: str) -> list[dict[str, Any]]:
    return [n for n in raw["nodes"] if n["attributes"].get("type") == kind]


def test_spark_dsg_apartment_counts_match_raw(raw: dict[str, Any]) -> None:
    """Objects, classes, places, rooms and buildings match the raw file; agent poses are dropped."""
    session = read_spark_dsg(APARTMENT)
    objects = _of_type(raw, "ObjectNodeAttributes")
    assert len(session.objects) == len(objects) == 7
    assert Counter(o.semantic_label for o in session.objects) == Counter(
        str(n["attributes"]["semantic_label"]) for n in objects
    )
    assert len({o.semantic_label for o in session.objects}) == 3
    assert len(session.places) == len(_of_type(raw, "PlaceNodeAttributes")) == 185
    assert len(session.rooms) == len(_of_type(raw, "RoomNodeAttributes")) == 1
    assert len(session.buildings) == len([n for n in raw["nodes"] if n["layer"] == 5]) == 1
    agents = {n["id"] for n in _of_type(raw, "AgentNodeAttributes")}
    kept_edges = [e for e in raw["edges"] if e["source"] not in agents and e["target"] not in agents]
    assert len(session.edges) == len(kept_edges)
    assert not session.frames and session.view_count == 0


def test_spark_dsg_apartment_object_fields_match_raw(raw: dict[str, Any]) -> None:
    """Each object keeps its symbol, position and bounding box from the file."""
    session = read_spark_dsg(APARTMENT)
    for node in _of_type(raw, "ObjectNodeAttributes"):
        obj = session.object(decode_symbol(node["id"]))
        assert obj.symbol == node["attributes"]["name"]
        assert obj.position.tolist() == node["attributes"]["position"]
        # spark-dsg keeps a box as centre and size in single precision: min comes back to within float32 rounding.
        assert obj.bbox is not None
        np.testing.assert_allclose(obj.bbox.min, node["attributes"]["bounding_box"]["min"], rtol=1e-6)


def test_spark_dsg_label_names_applied() -> None:
    """An explicit label map turns integer labels into names."""
    session = read_spark_dsg(APARTMENT, label_names={5: "chair", 11: "picture", 16: "table"})
    assert Counter(o.semantic_label for o in session.objects) == {"chair": 3, "picture": 2, "table": 2}


def test_spark_dsg_write_read_round_trip_equal() -> None:
    """Writing the imported graph as Spark-DSG JSON and reading it back changes nothing."""
    session = read_spark_dsg(APARTMENT, started_at=WHEN, label_names={5: "chair", 11: "picture", 16: "table"})
    data = json.loads(json.dumps(session_to_spark_dsg(session)))
    again = session_from_spark_dsg(
        data,
        source="x.json",
        map_name=session.map_name,
        robot=session.robot,
        session_id=session.session_id,
        started_at=WHEN,
    )
    assert session_differences(session, again) == []


def test_spark_dsg_bad_position_raises_naming_field(raw: dict[str, Any]) -> None:
    """A non-numeric position is reported with the source, node index and field."""
    data = json.loads(json.dumps(raw))
    data["nodes"][3]["attributes"]["position"] = ["a", 0, 0]
    with pytest.raises(InvalidSessionError, match=r"apt\.json: nodes\[3\]\.attributes\.position"):
        session_from_spark_dsg(data, source="apt.json", map_name="m", robot="r", session_id="s", started_at=WHEN)


def test_spark_dsg_unreadable_file_raises(tmp_path: Path) -> None:
    """A file that is not JSON is reported with its path."""
    bad = tmp_path / "broken.json"
    bad.write_text("{nodes: ")
    with pytest.raises(InvalidSessionError, match=r"broken\.json"):
        read_spark_dsg(bad)


def test_symbol_encode_decode_inverse() -> None:
    """Symbols and 64-bit ids convert both ways, as in the reference ground-truth files."""
    assert decode_symbol(5692549928996306956) == "O(12)"
    assert encode_symbol("O(12)") == 5692549928996306956
    with pytest.raises(InvalidSessionError, match="node symbol"):
        encode_symbol("O12")

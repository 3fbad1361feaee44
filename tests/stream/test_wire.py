"""The wire schema: round trips, refusals that name the field, keys, and messages made from a session."""

from __future__ import annotations

import json
import uuid
from datetime import UTC, datetime

import pytest

from lab.sim.robot import RenderedSession
from react_sg_client import wire
from service.convert import graph_records, observation_records
from service.stream import snapshot_records


def _session(tiny_rendered: list[RenderedSession]) -> wire.SessionData:
    return tiny_rendered[0].session


def test_frame_message_round_trip_header_in_attachment(tiny_rendered: list[RenderedSession]) -> None:
    """A frame travels as raw PNG bytes plus a JSON header attachment and decodes to an equal message."""
    message = wire.frame_message(_session(tiny_rendered).frames[3])
    payload, attachment = wire.encode_frame(message)
    assert payload.startswith(wire.PNG_MAGIC) and "image" not in json.loads(attachment)
    assert wire.decode_frame(payload, attachment) == message


def test_frame_message_size_mismatch_names_image(tiny_rendered: list[RenderedSession]) -> None:
    """A header whose size differs from the image's is refused, naming the image field and both sizes."""
    payload, attachment = wire.encode_frame(wire.frame_message(_session(tiny_rendered).frames[0]))
    header = json.loads(attachment) | {"width": 161}
    with pytest.raises(wire.WireError, match=r"image: is 160×120, header says 161×120"):
        wire.decode_frame(payload, json.dumps(header).encode())


def test_frame_message_truncated_image_refused(tiny_rendered: list[RenderedSession]) -> None:
    """A truncated PNG is refused at the boundary, not later inside embedding."""
    payload, attachment = wire.encode_frame(wire.frame_message(_session(tiny_rendered).frames[0]))
    with pytest.raises(wire.WireError, match="not a readable image/png"):
        wire.decode_frame(payload[: len(payload) // 2], attachment)


def test_frame_message_without_attachment_refused() -> None:
    """A frame sample without its JSON header attachment is refused with a message saying so."""
    with pytest.raises(wire.WireError, match="attachment"):
        wire.decode_frame(wire.PNG_MAGIC + b"\0" * 32, None)


def test_snapshot_round_trip_equals(tiny_rendered: list[RenderedSession]) -> None:
    """An object-layer snapshot survives JSON (masks as base64) unchanged."""
    snapshot = wire.object_layer_snapshot(_session(tiny_rendered), sequence=4)
    assert wire.decode_snapshot(wire.encode(snapshot)) == snapshot


def test_snapshot_partial_keeps_views_up_to_frame(tiny_rendered: list[RenderedSession]) -> None:
    """A snapshot up to a frame holds only objects seen by then, each with its views up to that frame."""
    data = _session(tiny_rendered)
    snapshot = wire.object_layer_snapshot(data, sequence=1, up_to_frame=2)
    assert 0 < len(snapshot.objects) < len(data.objects)
    assert all(int(v.frame) <= 2 for o in snapshot.objects for v in o.views)
    symbols = {o.symbol for o in snapshot.objects} | {
        n.symbol for n in (*snapshot.places, *snapshot.rooms, *snapshot.buildings)
    }
    assert all(e.source in symbols and e.target in symbols for e in snapshot.edges)


def test_snapshot_records_whole_session_equal_offline_records(tiny_rendered: list[RenderedSession]) -> None:
    """The store records of a whole-session snapshot equal those of the offline converter (online = offline)."""
    data = _session(tiny_rendered)
    observations, nodes, edges = snapshot_records(
        wire.decode_snapshot(wire.encode(wire.object_layer_snapshot(data, sequence=1)))
    )
    offline_nodes, offline_edges = graph_records(data)
    assert observations == observation_records(data)
    assert observations and all(o.bbox_oriented_size is not None for o in observations)  # the sim's oriented sides
    assert (nodes, edges) == (offline_nodes, offline_edges)


def test_snapshot_oriented_sides_not_positive_refused() -> None:
    """A box's oriented sides must all be > 0; the error names the box."""
    box = {"min": [0, 0, 0], "max": [1, 1, 1], "oriented_size": [0.5, 0.0, 1.0]}
    bad = {"sequence": 1, "objects": [{"symbol": "O(1)", "semantic_label": "cup", "position": [0, 0, 0], "bbox": box}]}
    with pytest.raises(wire.WireError, match=r"objects\.0\.bbox.*oriented_size \[0\.5, 0\.0, 1\.0\] must be > 0"):
        wire.decode_snapshot(json.dumps(bad).encode())


def test_snapshot_malformed_errors_name_fields_and_values() -> None:
    """Each bad field is named with its dotted path and the value found."""
    bad = {"sequence": 0, "objects": [{"symbol": "X", "semantic_label": "chair", "position": [1, 2, "a"]}]}
    with pytest.raises(wire.WireError) as caught:
        wire.decode_snapshot(json.dumps(bad).encode())
    text = str(caught.value)
    assert caught.value.code is wire.ErrorCode.INVALID_MESSAGE
    assert "ObjectLayerSnapshot.sequence" in text and "(got 0)" in text
    assert "objects.0.symbol" in text and "'X'" in text and "objects.0.position.2" in text


def test_snapshot_mask_length_mismatch_refused() -> None:
    """Packed mask bits that do not fill the view's box are refused, naming the expected byte count."""
    view = {"frame": "0", "box": [0, 0, 4, 4], "mask": wire.encode_base64(b"\xff")}
    bad = {
        "sequence": 1,
        "objects": [{"symbol": "O(1)", "semantic_label": "cup", "position": [0, 0, 0], "views": [view]}],
    }
    with pytest.raises(wire.WireError, match=r"needs 2 bytes of packed bits, got 1"):
        wire.decode_snapshot(json.dumps(bad).encode())


def test_snapshot_dangling_edge_refused() -> None:
    """An edge to a node the snapshot lacks is refused, naming the edge and the node."""
    bad = {"sequence": 1, "edges": [{"source": "O(1)", "target": "p(2)"}]}
    with pytest.raises(wire.WireError, match=r"edges.0: unknown node O\(1\)"):
        wire.decode_snapshot(json.dumps(bad).encode())


def test_decode_other_schema_version_unsupported_version_code() -> None:
    """A message of another schema version is refused with code unsupported_version."""
    with pytest.raises(wire.WireError, match="speaks schema version 1") as caught:
        wire.decode(wire.SessionEnd, b'{"schema_version": 2}')
    assert caught.value.code is wire.ErrorCode.UNSUPPORTED_VERSION


def test_decode_unknown_field_and_bad_json_refused() -> None:
    """Unknown fields and non-JSON payloads are refused, not ignored."""
    with pytest.raises(wire.WireError, match=r"SessionEnd\.frames: Extra inputs are not permitted"):
        wire.decode(wire.SessionEnd, b'{"frames": 3}')
    with pytest.raises(wire.WireError, match="Invalid JSON"):
        wire.decode(wire.SessionEnd, b"\x89PNG")


def test_decode_oversized_payload_refused() -> None:
    """A payload over the message's size limit is refused before parsing."""
    with pytest.raises(wire.WireError, match="exceeds the limit"):
        wire.decode(wire.SessionEnd, b" " * (wire.MAX_MESSAGE_BYTES + 1))


def test_session_open_from_session_round_trip(tiny_rendered: list[RenderedSession]) -> None:
    """The opening message carries the session's names, start and covered polygon, and round-trips."""
    data = _session(tiny_rendered)
    message = wire.session_open(data, parameters=wire.SessionParameters(visual_threshold=0.5), token="k")
    assert message.started_at == data.started_at and message.covered_region is not None
    assert len(message.covered_region[0]) == len(data.covered_region.polygon)  # type: ignore[union-attr]
    assert wire.decode(wire.SessionOpen, wire.encode(message)) == message


def test_session_reply_discriminated_by_kind() -> None:
    """A change-set key carries change sets or refusals, told apart by their kind."""
    error = wire.ErrorReply(code=wire.ErrorCode.NOT_FOUND, detail="gone")
    assert wire.decode_session_reply(wire.encode(error)) == error


def test_keys_session_and_parse_round_trip() -> None:
    """An inbound key parses back into its map, robot, session and part, under a multi-chunk prefix."""
    keys = wire.Keys("site-a/react")
    key = keys.session("flat", "robot-1", "run_7", "frames")
    assert key == "site-a/react/flat/sessions/robot-1/run_7/frames"
    assert keys.parse_session(key) == wire.SessionKey("flat", "robot-1", "run_7", "frames")
    assert keys.parse_where(keys.where("flat")) == ("flat", None)


@pytest.mark.parametrize(
    "key", ["react/flat/sessions/r/s/extra", "react/flat/sessions/r/s", "other/flat/sessions/r/s/open"]
)
def test_keys_parse_malformed_invalid_key_code(key: str) -> None:
    """Keys outside the layout are refused with code invalid_key and the layout they should follow."""
    with pytest.raises(wire.WireError) as caught:
        wire.Keys().parse_session(key)
    assert caught.value.code is wire.ErrorCode.INVALID_KEY


def test_keys_name_with_wildcard_refused() -> None:
    """A map name that is not one key chunk (here a wildcard) cannot become a key."""
    with pytest.raises(wire.WireError, match="not a valid key chunk"):
        wire.Keys().session("fl*t", "r", "s", "open")


def test_where_query_from_parameters_validated() -> None:
    """Where parameters are validated like any message; a bad object id names the field."""
    assert wire.where_query(None, {"label": "chair", "limit": "3"}).limit == 3
    with pytest.raises(wire.WireError, match=r"WhereQuery\.object_id"):
        wire.where_query("not-a-uuid", {})
    with pytest.raises(wire.WireError, match=r"WhereQuery\.colour"):
        wire.where_query(None, {"colour": "red"})
    with pytest.raises(wire.WireError, match=r"WhereQuery\.region: .*6 finite numbers"):
        wire.where_query(None, {"region": "0,0,1"})
    with pytest.raises(wire.WireError, match=r"WhereQuery\.label: given 2 times"):
        wire.where_query(None, {"label": ["chair", "table"]})


def test_find_parameters_round_trip_every_filter() -> None:
    """A find's selector parameters (HTTP's object filters) decode to the query they were made from."""
    moment = datetime(2026, 12, 17, 10, 30, tzinfo=UTC)
    session = uuid.uuid4()
    text = wire.find_parameters(
        label="chair; =|%",
        state=["present", "absent"],
        room="R(1)",
        region=(0, 0, -1, 2.5, 3, 1),
        as_of=moment,
        as_of_session=session,
        limit=7,
        offset=2,
    )
    asked = wire.where_query(None, wire.parse_parameters(text + ";_anyke=1"))
    assert (asked.label, asked.state, asked.room) == ("chair; =|%", ["present", "absent"], "R(1)")
    assert asked.region == ((0.0, 0.0, -1.0), (2.5, 3.0, 1.0))
    assert (asked.as_of, asked.as_of_session, asked.limit, asked.offset) == (moment, session, 7, 2)
    assert wire.where_query(None, wire.parse_parameters(wire.find_parameters())) == wire.WhereQuery()

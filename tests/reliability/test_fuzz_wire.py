"""Property-based fuzzing of every wire decoder: bad bytes, mutated messages and keys raise WireError (with a
code), never a bare exception, and whatever decodes holds only values the store can keep."""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from lab.fleet.sessions import tiny_session
from react_sg_client import wire

FUZZ = settings(max_examples=80, deadline=None, database=None)
SESSION = tiny_session("m", "r", "s", with_images=True)
FRAME = wire.frame_message(SESSION.frames[0])
VALID: dict[str, tuple[type[wire.WireMessage], bytes]] = {
    "open": (wire.SessionOpen, wire.encode(wire.session_open(SESSION))),
    "snapshot": (wire.ObjectLayerSnapshot, wire.encode(wire.object_layer_snapshot(SESSION, sequence=1))),
    "end": (wire.SessionEnd, wire.encode(wire.SessionEnd(frame_count=1, snapshot_sequence=1))),
    "header": (wire.FrameHeader, wire.encode_frame(FRAME)[1]),
}
NASTY: st.SearchStrategy[Any] = st.one_of(
    st.none(),
    st.booleans(),
    st.sampled_from([0, -1, 2**31, 2**64, 10**40, 1e308, -0.0]),
    st.sampled_from(["", "\x00", "a\x00b", "x" * 300, "O(1)", "../x", "NaN", "image/gif"]),
    st.integers(),
    st.floats(allow_nan=False, allow_infinity=False),
    st.text(max_size=10),
    st.lists(st.integers(min_value=-5, max_value=50), max_size=5),
    st.dictionaries(st.text(max_size=4), st.integers(), max_size=2),
)


def _paths(value: Any, prefix: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    out = [prefix]
    if isinstance(value, dict):
        for key, item in value.items():
            out += _paths(item, (*prefix, key))
    elif isinstance(value, list):
        for index, item in enumerate(value[:2]):
            out += _paths(item, (*prefix, index))
    return out


def _assert_storable(value: Any, where: str = "message") -> None:
    """A decoded message holds no NUL text and no non-finite number anywhere."""
    if isinstance(value, dict):
        for key, item in value.items():
            _assert_storable(item, f"{where}.{key}")
    elif isinstance(value, list | tuple):
        for index, item in enumerate(value):
            _assert_storable(item, f"{where}[{index}]")
    elif isinstance(value, str):
        assert "\x00" not in value, where
    elif isinstance(value, float):
        assert math.isfinite(value), where


def _decoded(decode: Any, *args: Any) -> Any:
    """Call a decoder; WireError (with a code and a message) is a pass; a result must be storable."""
    try:
        message = decode(*args)
    except wire.WireError as exc:
        assert isinstance(exc.code, wire.ErrorCode) and str(exc)
        return None
    _assert_storable(
        message.model_dump(mode="python", exclude={"image"}) if hasattr(message, "model_dump") else message
    )
    return message


@FUZZ
@given(payload=st.binary(max_size=300))
def test_decoders_random_bytes_raise_wire_error(payload: bytes) -> None:
    """Arbitrary bytes given to each decoder raise WireError or decode to a valid message."""
    for model, _ in VALID.values():
        _decoded(wire.decode, model, payload)
    _decoded(wire.decode_snapshot, payload)
    _decoded(wire.decode_session_reply, payload)
    _decoded(wire.decode_frame, payload, payload)
    _decoded(wire.decode_frame, wire.encode_frame(FRAME)[0][: len(payload)], VALID["header"][1])


@FUZZ
@given(data=st.data(), which=st.sampled_from(sorted(VALID)), action=st.sampled_from(["replace", "delete", "add"]))
def test_decoders_mutated_message_refused_or_valid(data: st.DataObject, which: str, action: str) -> None:
    """A valid message with one value replaced, deleted or a field added decodes validly or raises WireError."""
    model, payload = VALID[which]
    document = json.loads(payload)
    path = data.draw(st.sampled_from(_paths(document)[1:]), label="path")
    parent = document
    for step in path[:-1]:
        parent = parent[step]
    value = data.draw(NASTY, label="value")
    if action == "delete":
        del parent[path[-1]]
    elif action == "add" and isinstance(parent, dict):
        parent["unexpected_field"] = value
    else:
        parent[path[-1]] = value
    mutated = json.dumps(document).encode()
    if which == "header":
        _decoded(wire.decode_frame, FRAME.image, mutated)
    else:
        _decoded(wire.decode, model, mutated)


@FUZZ
@given(text=st.text(max_size=40), more=st.text(max_size=10))
def test_keys_random_text_parse_or_invalid_key(text: str, more: str) -> None:
    """Any key under the prefix parses into valid name chunks or is refused with code invalid_key."""
    keys = wire.Keys()
    for key in (f"react/{text}", f"react/{text}/sessions/r/s/open", f"react/m/sessions/{text}/{more}/end"):
        for parse in (keys.parse_session, keys.parse_where):
            try:
                parse(key)
            except wire.WireError as exc:
                assert exc.code is wire.ErrorCode.INVALID_KEY


@FUZZ
@given(
    object_id=st.one_of(st.none(), st.text(max_size=40), st.uuids().map(str)),
    parameters=st.dictionaries(st.sampled_from(["label", "state", "limit", "other"]), st.text(max_size=10), max_size=3),
)
def test_where_query_random_selector_refused_or_valid(object_id: str | None, parameters: dict[str, str]) -> None:
    """Any where selector validates into a query or raises WireError."""
    _decoded(wire.where_query, object_id, parameters)


def test_snapshot_nan_attribute_and_nul_label_refused_naming_field() -> None:
    """Non-finite attribute numbers and NUL text are refused at the wire, naming the field."""
    snapshot = json.loads(VALID["snapshot"][1])
    snapshot["objects"][0]["attributes"] = {"score": float("nan")}
    try:
        wire.decode_snapshot(json.dumps(snapshot).encode())
    except wire.WireError as exc:
        assert "objects.0.attributes" in str(exc) and "finite" in str(exc)
    else:
        raise AssertionError("NaN attribute accepted")
    snapshot["objects"][0]["attributes"] = {}
    snapshot["objects"][0]["semantic_label"] = "chair\x00"
    try:
        wire.decode_snapshot(json.dumps(snapshot).encode())
    except wire.WireError as exc:
        assert "objects.0.semantic_label" in str(exc) and "NUL" in str(exc)
    else:
        raise AssertionError("NUL label accepted")


def test_frame_image_declaring_huge_size_refused_not_decoded() -> None:
    """A tiny PNG whose header claims 16384×16384 pixels is refused as unreadable rather than decoded."""
    import io

    from PIL import Image

    buffer = io.BytesIO()
    Image.fromarray(np.zeros((1, 1, 3), dtype=np.uint8)).save(buffer, format="PNG")
    raw = bytearray(buffer.getvalue())
    raw[16:24] = (16384).to_bytes(4, "big") * 2  # IHDR width and height; the CRC no longer matches
    header = json.loads(VALID["header"][1]) | {"width": 16384, "height": 16384}
    result = _decoded(wire.decode_frame, bytes(raw), json.dumps(header).encode())
    assert result is None

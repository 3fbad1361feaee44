"""Uploaded frames are stored as the robot wrote them (issue 17): a plain RGB PNG is kept byte for byte instead of
decoded and encoded again, anything else is encoded from its pixels, and a broken or oversized PNG is still
refused with its own message (issue 14's caps)."""

from __future__ import annotations

import io
import struct
import tempfile
import uuid
import zlib
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient
from PIL import Image, PngImagePlugin
from sqlalchemy import Engine

from graph_store import database, sessions
from lab.fleet.sessions import tiny_session
from react_sg_client.dump import read_dump, write_dump
from react_sg_client.errors import InvalidSessionError
from react_sg_client.png import is_plain_rgb_png
from react_sg_client.session import Frame, SessionData
from service.app import create_app
from service.convert import decode_image, frame_record
from service.settings import AuthSettings, Settings
from tests.helpers import tar_folder

PROBLEM = "application/problem+json"


def _png(pixels: np.ndarray[Any, Any], mode: str = "RGB", **options: Any) -> bytes:
    buffer = io.BytesIO()
    Image.fromarray(pixels).convert(mode).save(buffer, format="PNG", **options)
    return buffer.getvalue()


def _with_text(pixels: np.ndarray[Any, Any]) -> bytes:
    """A plain RGB PNG no service encoder writes: level 9, with a text chunk."""
    info = PngImagePlugin.PngInfo()
    info.add_text("Software", "robot camera driver")
    return _png(pixels, compress_level=9, pnginfo=info)


def _chunk(kind: bytes, body: bytes) -> bytes:
    return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))


def _session(seed: int = 0) -> SessionData:
    return tiny_session(f"png-{uuid.uuid4().hex[:8]}", "spot", f"s-{seed}", objects=3, with_images=True, frames=3)


def _dump(scratch: Path, session: SessionData, write: Callable[[np.ndarray[Any, Any]], bytes]) -> Path:
    """The session's dump with every frame's file rewritten by ``write`` (same pixels, other bytes)."""
    root = write_dump(session, scratch / "dump")
    for frame in session.frames:
        (root / f"map_views/{frame.id:06d}.png").write_bytes(write(frame.rgb))
    return root


@pytest.fixture
def client(app_settings: Callable[..., Settings]) -> Iterator[TestClient]:
    """The app with auth off; small pixel cap (10,000: the tiny session's 3 frames and 3 masks are 4,608)."""
    settings = app_settings(auth=AuthSettings(enabled=False), max_upload_pixels=10_000)
    with TestClient(create_app(settings), raise_server_exceptions=False) as test_client:
        yield test_client


def _upload(client: TestClient, session: SessionData, root: Path) -> Any:
    return client.post(
        f"/maps/{session.map_name}/sessions", content=tar_folder(root), headers={"content-type": "application/gzip"}
    )


def _stored_frames(engine: Engine, session_id: str, ids: list[int]) -> list[bytes]:
    with database.make_sessionmaker(engine).begin() as db:
        return [sessions.get_frame(db, session_id=uuid.UUID(session_id), external_id=str(i)).image for i in ids]


# ------------------------------------------------------------------------------------------------ the check


def test_is_plain_rgb_png_plain_rgb_accepted() -> None:
    """An 8-bit RGB PNG of the frame's size, interlaced or not, with metadata, is kept."""
    pixels = np.random.default_rng(0).integers(0, 255, (24, 32, 3), dtype=np.uint8)
    assert is_plain_rgb_png(_png(pixels), 32, 24)
    assert is_plain_rgb_png(_with_text(pixels), 32, 24)


@pytest.mark.parametrize("mode", ["RGBA", "L", "P", "I;16"])
def test_is_plain_rgb_png_other_colour_types_refused(mode: str) -> None:
    """Alpha, grey, palette and 16-bit PNGs are not kept: a decode to RGB changes what they hold."""
    pixels = np.random.default_rng(1).integers(0, 255, (24, 32, 3), dtype=np.uint8)
    assert not is_plain_rgb_png(_png(pixels, mode), 32, 24)


def test_is_plain_rgb_png_damaged_or_padded_refused() -> None:
    """A wrong size, a bad CRC, a missing IEND, bytes after IEND, an animation chunk or a bloated file: not kept."""
    pixels = np.random.default_rng(2).integers(0, 255, (24, 32, 3), dtype=np.uint8)
    good = _png(pixels)
    assert not is_plain_rgb_png(good, 32, 25)
    idat = good.index(b"IDAT")
    length = int.from_bytes(good[idat - 4 : idat], "big")
    flipped = bytearray(good)
    flipped[idat + 4 + length] ^= 0xFF  # the IDAT chunk's CRC
    assert not is_plain_rgb_png(bytes(flipped), 32, 24)
    assert not is_plain_rgb_png(good[:-12], 32, 24)
    assert not is_plain_rgb_png(good + b"\0", 32, 24)
    animated = good[:33] + _chunk(b"acTL", struct.pack(">II", 1, 0)) + good[33:]
    assert not is_plain_rgb_png(animated, 32, 24)
    bloated = good[:33] + _chunk(b"tEXt", b"pad\0" + b"x" * (3 * 32 * 24 + 64 * 1024)) + good[33:]
    assert not is_plain_rgb_png(bloated, 32, 24)


def test_frame_png_not_of_its_pixels_size_refused() -> None:
    """A frame refuses PNG bytes of another size than its pixels, naming the field."""
    pixels = np.zeros((24, 32, 3), dtype=np.uint8)
    expected = r"frame 0\.png: expected the bytes of a plain 8-bit RGB PNG of 32x24 pixels"
    with pytest.raises(InvalidSessionError, match=expected):
        Frame(id=0, rgb=pixels, png=_png(np.zeros((24, 30, 3), dtype=np.uint8)))


def test_read_dump_plain_png_kept_other_encoded_again(tmp_path: Path) -> None:
    """A dump's plain RGB frames keep their file's bytes; an RGBA frame is encoded again from the same pixels."""
    session = _session()
    root = _dump(tmp_path, session, _with_text)
    rgba = _png(session.frames[1].rgb, "RGBA")
    (root / "map_views/000001.png").write_bytes(rgba)
    read = read_dump(root)
    kept = read.frames[0]
    assert kept.png == (root / "map_views/000000.png").read_bytes()
    assert frame_record(kept).image == kept.png
    again = frame_record(read.frames[1])
    assert read.frames[1].png is None and again.image != rgba
    assert np.array_equal(decode_image(again.image), session.frames[1].rgb)


# ------------------------------------------------------------------------------------------------ uploads


def test_upload_plain_png_frames_stored_byte_identical(client: TestClient, engine: Engine) -> None:
    """Each frame stored from an upload of plain RGB PNGs is the uploaded file, byte for byte."""
    session = _session()
    with tempfile.TemporaryDirectory(prefix="react-png-") as scratch:
        root = _dump(Path(scratch), session, _with_text)
        uploaded = [(root / f"map_views/{f.id:06d}.png").read_bytes() for f in session.frames]
        response = _upload(client, session, root)
    assert response.status_code == 201, response.text
    stored = _stored_frames(engine, response.json()["session_id"], [f.id for f in session.frames])
    assert stored == uploaded
    assert all(np.array_equal(decode_image(s), f.rgb) for s, f in zip(stored, session.frames, strict=True))


def test_upload_rgba_png_frame_stored_as_its_pixels(client: TestClient, engine: Engine) -> None:
    """A frame uploaded as RGBA is stored encoded again, and decodes to the RGB pixels the embedding saw."""
    session = _session(1)
    with tempfile.TemporaryDirectory(prefix="react-png-") as scratch:
        root = _dump(Path(scratch), session, lambda rgb: _png(rgb, "RGBA"))
        uploaded = [(root / f"map_views/{f.id:06d}.png").read_bytes() for f in session.frames]
        response = _upload(client, session, root)
    assert response.status_code == 201, response.text
    stored = _stored_frames(engine, response.json()["session_id"], [f.id for f in session.frames])
    assert all(s != u for s, u in zip(stored, uploaded, strict=True))
    assert all(np.array_equal(decode_image(s), f.rgb) for s, f in zip(stored, session.frames, strict=True))


def test_upload_corrupt_png_frame_refused_422(client: TestClient) -> None:
    """A frame whose image data is cut short is refused with a 422 naming the file, as before."""
    session = _session(2)
    with tempfile.TemporaryDirectory(prefix="react-png-") as scratch:
        root = _dump(Path(scratch), session, lambda rgb: _png(rgb)[:-40])
        response = _upload(client, session, root)
    assert response.status_code == 422, response.text
    assert response.headers["content-type"].startswith(PROBLEM)
    detail = response.json()["detail"]
    assert "map_views.json: [0].file: cannot read image" in detail and "000000.png" in detail, detail


def test_upload_frames_over_pixel_cap_refused_413(app_settings: Callable[..., Settings]) -> None:
    """Plain PNG frames whose pixels pass REACT_MAX_UPLOAD_PIXELS are refused 413 naming it, nothing kept."""
    session = _session(3)
    settings = app_settings(auth=AuthSettings(enabled=False), max_upload_pixels=4_607)
    with TestClient(create_app(settings), raise_server_exceptions=False) as client:
        with tempfile.TemporaryDirectory(prefix="react-png-") as scratch:
            response = _upload(client, session, _dump(Path(scratch), session, _with_text))
        assert response.status_code == 413, response.text
        assert "4608 pixels, more than the limit of 4607 (REACT_MAX_UPLOAD_PIXELS)" in response.json()["detail"]
        assert client.get(f"/maps/{session.map_name}").status_code == 404

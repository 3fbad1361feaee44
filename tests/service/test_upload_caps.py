"""Upload caps checked before the work they bound (issue 14, items 1-4): tar headers before any member is
written, the matcher's pairs before the graph is parsed, a REACT folder's pixels from its PNG headers before
any image decodes, and a reader process that is killed past its deadline."""

from __future__ import annotations

import dataclasses
import io
import json
import tarfile
import tempfile
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient

from graph_store.errors import InvalidDataError
from lab.fleet.sessions import tiny_session
from lab.sim.react_layout import write_react_folder
from react_sg_client.dump import write_dump
from react_sg_client.errors import InvalidSessionError
from react_sg_client.layout import png_size
from service.app import create_app
from service.problems import TooLarge
from service.settings import AuthSettings, Settings
from service.upload import UploadLimits, UploadReader, _extract, scan_tar
from tests.helpers import tarball

LIMITS = UploadLimits(
    unpacked_bytes=1 << 30, member_bytes=1 << 26, members=60, pixels=10**9, objects=20_000, read_seconds=60.0
)


def _tar(members: int, *, gzip: bool = True) -> bytes:
    buffer = io.BytesIO()
    with tarfile.open(fileobj=buffer, mode="w:gz" if gzip else "w") as tar:
        for index in range(members):
            tar.addfile(tarfile.TarInfo(f"dump/f{index}"), io.BytesIO(b""))
    return buffer.getvalue()


def _tar_dir(root: Path) -> bytes:
    buffer = io.BytesIO()
    with tarfile.open(fileobj=buffer, mode="w:gz") as tar:
        tar.add(root, arcname=root.name)
    return buffer.getvalue()


def _name() -> str:
    return f"caps-{uuid.uuid4().hex[:8]}"


@pytest.fixture
def client(app_settings: Callable[..., Settings]) -> Iterator[Callable[..., TestClient]]:
    """A factory of apps with auth off and the given limits."""
    opened: list[TestClient] = []

    def make(**limits: Any) -> TestClient:
        test_client = TestClient(create_app(app_settings(auth=AuthSettings(enabled=False), **limits)))
        opened.append(test_client.__enter__())
        return test_client

    yield make
    for test_client in opened:
        test_client.__exit__(None, None, None)


def _upload(client: TestClient, map_name: str, body: bytes) -> Any:
    return client.post(f"/maps/{map_name}/sessions", content=body, headers={"content-type": "application/gzip"})


def _problem(response: Any, status: int, needle: str) -> None:
    assert response.status_code == status, response.text
    assert needle in response.json()["detail"], response.json()["detail"]


# ------------------------------------------------------------------------------------------------ tar headers


@pytest.mark.parametrize("gzip", [True, False])
def test_extract_too_many_members_refused_before_writing_any(tmp_path: Path, gzip: bool) -> None:
    """A tar with members past the cap is refused from its headers: not one member is written first."""
    into = tmp_path / "into"
    into.mkdir()
    with pytest.raises(TooLarge, match="REACT_MAX_UPLOAD_MEMBERS"):
        _extract(io.BytesIO(_tar(100, gzip=gzip)), into, LIMITS)
    assert list(into.iterdir()) == []


def test_scan_tar_stops_at_first_member_past_cap() -> None:
    """The header scan of a 5,000-member tar stops at member 61: the rest is never read, let alone listed."""
    body = io.BytesIO(_tar(5_000, gzip=False))
    with pytest.raises(TooLarge, match="more than 60 members"):
        scan_tar(_Counting(body), LIMITS)
    assert body.tell() <= 61 * 512 + (1 << 16)  # the headers so far, and at most one buffer read ahead


class _Counting(io.RawIOBase):
    """A raw stream of ``source``'s bytes (``source.tell()`` says how far it was read)."""

    def __init__(self, source: io.BytesIO) -> None:
        super().__init__()
        self._source = source

    def readable(self) -> bool:
        return True

    def readinto(self, buffer: Any) -> int:
        data = self._source.read(len(buffer))
        buffer[: len(data)] = data
        return len(data)


def test_extract_link_member_refused_before_writing_any(tmp_path: Path) -> None:
    """A link member is refused from its header before the files before it are written."""
    buffer = io.BytesIO()
    with tarfile.open(fileobj=buffer, mode="w") as tar:
        tar.addfile(tarfile.TarInfo("dump/a"), io.BytesIO(b""))
        link = tarfile.TarInfo("dump/link")
        link.type, link.linkname = tarfile.SYMTYPE, "/etc/passwd"
        tar.addfile(link)
    into = tmp_path / "into"
    into.mkdir()
    with pytest.raises(InvalidDataError, match="only files and directories"):
        _extract(io.BytesIO(buffer.getvalue()), into, LIMITS)
    assert list(into.iterdir()) == []


def test_scan_tar_bad_checksum_refused_422() -> None:
    """Bytes that are not a tar header (its checksum does not add up) are refused as not a tar."""
    block = bytearray(_tar(1, gzip=False)[:512])
    block[0] ^= 0x01
    with pytest.raises(InvalidDataError, match="bad header checksum"):
        scan_tar(_Counting(io.BytesIO(bytes(block) + bytes(1024))), LIMITS)


# ----------------------------------------------------------------------------------------- the matcher's pairs


def test_upload_pair_cap_checked_before_graph_parsed_413(client: Callable[..., TestClient]) -> None:
    """The pair cap is checked from instance_views.json's classes before the (large) graph is parsed at all."""
    name = _name()

    def break_graph(root: Path) -> None:
        (root / "backend" / "dsg.json").write_text("{ not parsed")

    with tempfile.TemporaryDirectory(prefix="react-caps-") as scratch:
        root = write_dump(tiny_session(name, "spot", "s1", objects=30), Path(scratch) / "s1")
        break_graph(root)
        body = _tar_dir(root)
    _problem(_upload(client(max_match_pairs=50), name, body), 413, "REACT_MAX_MATCH_PAIRS")


def test_upload_instance_view_name_not_graph_label_refused_422(client: Callable[..., TestClient]) -> None:
    """An instance_views.json entry naming a class other than its graph node's is refused, naming the entry."""
    name = _name()
    with tempfile.TemporaryDirectory(prefix="react-caps-") as scratch:
        root = write_dump(tiny_session(name, "spot", "s1"), Path(scratch) / "s1")
        path = root / "instance_views" / "instance_views.json"
        entries = json.loads(path.read_text())
        entries[0]["name"] = "sofa"
        path.write_text(json.dumps(entries))
        body = _tar_dir(root)
    _problem(_upload(client(), name, body), 422, "[0].name: 'sofa'")


# ------------------------------------------------------------------------------------------ REACT folder pixels


def _react_folder_tar(map_name: str, scratch: Path, frames: int = 3) -> bytes:
    session = tiny_session(map_name, "spot", "s1", with_images=True, frames=frames)
    return _tar_dir(write_react_folder(session, scratch / "run_1"))


def test_png_size_reads_ihdr_only(tmp_path: Path) -> None:
    """png_size gives a PNG's size from its first 24 bytes, and None for what is not a PNG."""
    from PIL import Image

    Image.new("RGB", (8192, 4096)).save(tmp_path / "big.png", compress_level=1)
    head = (tmp_path / "big.png").read_bytes()[:24]
    (tmp_path / "head.png").write_bytes(head)  # the header alone: nothing past it is needed
    assert png_size(tmp_path / "head.png") == (8192, 4096)
    (tmp_path / "not.png").write_bytes(b"GIF89a" + bytes(30))
    assert png_size(tmp_path / "not.png") is None


def test_upload_react_folder_pixels_over_limit_refused_413(client: Callable[..., TestClient], tmp_path: Path) -> None:
    """A REACT folder's frames and masks over REACT_MAX_UPLOAD_PIXELS (from its PNG headers) are refused."""
    name = _name()
    body = _react_folder_tar(name, tmp_path)  # 3 frames and 4 masks of 32 × 24: 5,376 pixels
    _problem(_upload(client(max_upload_pixels=5375), name, body), 413, "5376 pixels")


def test_react_folder_pixels_at_limit_read(tmp_path: Path) -> None:
    """A REACT folder of exactly REACT_MAX_UPLOAD_PIXELS pixels is read, frames and masks decoded."""
    from react_sg_client.react_folder import read_react_folder

    folder = write_react_folder(tiny_session("m", "spot", "s1", with_images=True, frames=3), tmp_path / "run_1")
    data = read_react_folder(folder, max_pixels=5376, max_objects=4)
    assert len(data.frames) == 3 and data.view_count == 4


def test_upload_react_folder_objects_over_limit_refused_413(client: Callable[..., TestClient], tmp_path: Path) -> None:
    """A REACT folder with more objects than REACT_MAX_SESSION_OBJECTS is refused before its images decode."""
    name = _name()
    _problem(_upload(client(max_session_objects=3), name, _react_folder_tar(name, tmp_path)), 413, "REACT_MAX_SESSION")


def test_upload_react_folder_pair_cap_refused_413(client: Callable[..., TestClient], tmp_path: Path) -> None:
    """A REACT folder whose same-class pairs pass REACT_MAX_MATCH_PAIRS is refused, as a dump is."""
    name = _name()
    _problem(_upload(client(max_match_pairs=5), name, _react_folder_tar(name, tmp_path)), 413, "REACT_MAX_MATCH_PAIRS")


def test_react_folder_wrong_png_in_pixel_count_still_refused(tmp_path: Path) -> None:
    """A frame file that is not a PNG counts no pixels up front, and is refused by the reader with its name."""
    from react_sg_client.react_folder import read_react_folder

    folder = write_react_folder(tiny_session("m", "spot", "s1", with_images=True), tmp_path / "run_1")
    entries = json.loads((folder / "map_views" / "map_views.json").read_text())
    (folder / entries[0]["file"]).write_bytes(b"not an image")
    with pytest.raises(InvalidSessionError, match="cannot read image"):
        read_react_folder(folder, max_pixels=10**6, max_objects=100)


# ------------------------------------------------------------------------------------------- reader deadline


def test_upload_reader_past_deadline_killed_and_replaced(tmp_path: Path) -> None:
    """A read past its deadline is a 413 naming REACT_MAX_UPLOAD_READ_S, its process killed; the next one works."""
    slow = tmp_path / "slow.tar"
    with tarfile.open(slow, mode="w") as tar:  # 60 MiB to copy twice: far more than a millisecond's work
        info = tarfile.TarInfo("dump/zeros.bin")
        info.size = 60 * 1024 * 1024
        tar.addfile(info, io.BytesIO(bytes(info.size)))
    good = tmp_path / "good.tar.gz"
    good.write_bytes(tarball(tiny_session("m", "spot", "s1")))
    reader = UploadReader()
    try:
        assert reader.read(str(good), LIMITS, {}, 10**9).session_id == "s1"  # started, imports done
        first = reader._process
        assert first is not None
        hurried = dataclasses.replace(LIMITS, read_seconds=0.001)
        with pytest.raises(TooLarge, match="REACT_MAX_UPLOAD_READ_S"):
            reader.read(str(slow), hurried, {}, 10**9)
        assert not first.is_alive()
        assert reader.read(str(good), LIMITS, {}, 10**9).session_id == "s1"
        assert reader.pid != first.pid
    finally:
        reader.close()

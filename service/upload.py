"""Whole-session uploads: a tar (gzipped or not) of one dump, unpacked and read with every size bounded.

The route receives the body into a temporary file (capped by ``REACT_MAX_UPLOAD_BYTES`` while it arrives,
see ``service.guard``) and hands it to :func:`read_upload`: inflating, unpacking and decoding images are CPU
work that must never run on the event loop. Everything is streamed and checked before the work it would
cost: the members one by one from their tar headers (count, size, type, path), the inflated total as it
inflates, the pixels from the dump's JSON before any image decodes, the objects before the session is stored.
Gzip is told by its magic bytes and anything else read as a plain tar: never ``r:*``, which tries LZMA first.

:class:`UploadReader` runs all of it in a process of its own: parsing a large dump's JSON holds the GIL for
seconds (the event loop answered nothing meanwhile), and the memory a hostile upload makes the reader take is
the reader's, returned to the system when the process ends, never the service's.
"""

from __future__ import annotations

import dataclasses
import gzip
import io
import json
import logging
import multiprocessing
import shutil
import tarfile
import tempfile
import threading
import zlib
from collections import Counter
from collections.abc import Callable, Mapping
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path, PurePosixPath
from typing import IO, Any

from graph_store.errors import InvalidDataError
from react_sg_client.dump import read_dump
from react_sg_client.errors import DumpTooLargeError, InvalidSessionError
from react_sg_client.readers import find_session_root, read_session
from react_sg_client.session import SessionData
from service.problems import TooLarge
from service.settings import Settings

logger = logging.getLogger(__name__)

GZIP_MAGIC = b"\x1f\x8b"
_DUMP_LIMIT_SETTINGS = {"pixels": "REACT_MAX_UPLOAD_PIXELS", "objects": "REACT_MAX_SESSION_OBJECTS"}


@dataclass(frozen=True)
class UploadLimits:
    """What one upload may unpack to (see the ``max_*`` fields of :class:`service.settings.Settings`)."""

    unpacked_bytes: int
    member_bytes: int
    members: int
    pixels: int
    objects: int

    @classmethod
    def of(cls, settings: Settings) -> UploadLimits:
        """The limits the settings give."""
        return cls(
            unpacked_bytes=settings.max_unpacked_bytes,
            member_bytes=settings.max_upload_member_bytes,
            members=settings.max_upload_members,
            pixels=settings.max_upload_pixels,
            objects=settings.max_session_objects,
        )


class _Inflated(io.RawIOBase):
    """A read-only stream of ``source``'s bytes that raises :class:`TooLarge` past ``limit`` bytes read."""

    def __init__(self, source: IO[bytes] | gzip.GzipFile, limit: int) -> None:
        super().__init__()
        self._source = source
        self._limit = limit
        self._count = 0

    def readable(self) -> bool:
        return True

    def read(self, size: int | None = -1) -> bytes:
        wanted = self._limit + 1 - self._count if size is None or size < 0 else size
        data = self._source.read(max(0, wanted))
        self._count += len(data)
        if self._count > self._limit:
            raise TooLarge(f"upload unpacks to more than {self._limit} bytes (REACT_MAX_UNPACKED_BYTES)")
        return data

    def readinto(self, buffer: Any) -> int:
        data = self.read(len(buffer))
        buffer[: len(data)] = data
        return len(data)


#: Most bytes that may follow the end of the tar archive (its zero padding).
MAX_TRAILING_BYTES = 1024 * 1024
#: Largest pax or GNU long-name header: tarfile reads those into memory whole, before any member check runs.
MAX_HEADER_BYTES = 1024 * 1024
_HEADER_TYPES = (
    tarfile.GNUTYPE_LONGNAME,
    tarfile.GNUTYPE_LONGLINK,
    tarfile.XHDTYPE,
    tarfile.XGLTYPE,
    tarfile.SOLARIS_XHDTYPE,
)


class _CheckedTarInfo(tarfile.TarInfo):
    """A tar header that refuses an oversized extended header before tarfile reads it into memory."""

    def _proc_member(self, tarfile_: tarfile.TarFile) -> tarfile.TarInfo:
        if self.type in _HEADER_TYPES and self.size > MAX_HEADER_BYTES:
            raise TooLarge(f"upload has an extended tar header of {self.size} bytes, more than {MAX_HEADER_BYTES}")
        member: tarfile.TarInfo = super()._proc_member(tarfile_)  # type: ignore[misc]  # tarfile's hook, untyped
        return member


@dataclass(frozen=True)
class UploadNames:
    """Names given with an upload (its URL and query), which win over what the data says.

    ``graph_session_id`` names a Spark-DSG body that gives no ``session_id`` (a digest of the body, so a resent
    graph is the same session); folders are named after themselves.
    """

    map_name: str
    robot: str | None = None
    session_id: str | None = None
    graph_session_id: str | None = None


def _spark_dsg_suffix(head: bytes) -> str | None:
    """``.json`` or ``.sparkdsg`` when an upload starting with ``head`` is a Spark-DSG graph; None: a tar."""
    if head.startswith(b"\x1f\x8b") or head[257:262] == b"ustar":
        return None  # gzip or tar
    if head.lstrip()[:1] == b"{":
        return ".json"
    if b"SPARK_DSG" in head[:64]:
        return ".sparkdsg"  # the binary encoding's header
    return None  # neither: the tar reader says what is wrong


def _read_graph(archive: IO[bytes], into: Path, suffix: str, limits: UploadLimits, names: UploadNames) -> SessionData:
    """A Spark-DSG body: positions and classes, no images; its objects are capped after the library read it."""
    path = into / f"upload{suffix}"
    with path.open("wb") as out:
        shutil.copyfileobj(archive, out)
    session_id = names.session_id or names.graph_session_id
    data = read_session(path, map_name=names.map_name, robot=names.robot, session_id=session_id)
    if len(data.objects) > limits.objects:
        raise DumpTooLargeError(
            f"{len(data.objects)} objects, more than the limit of {limits.objects}", limit="objects"
        )
    return data


def read_upload(
    archive: IO[bytes],
    limits: UploadLimits,
    check_classes: Callable[[Mapping[str, int]], None] | None = None,
    names: UploadNames | None = None,
) -> SessionData:
    """The session inside an upload (blocking: run it in a worker thread): a tar(.gz) of a session dump or of a
    REACT folder, or a Spark-DSG graph (JSON or binary).

    Raises :class:`TooLarge` past a limit and :class:`InvalidDataError` for anything else wrong; no
    message names the server's scratch directory.
    """
    names = names or UploadNames(map_name="")
    head = archive.read(512)
    archive.seek(0)
    with tempfile.TemporaryDirectory(prefix="react-upload-") as scratch:
        into = Path(scratch).resolve()
        try:
            suffix = _spark_dsg_suffix(head)
            if suffix is not None:
                return _read_graph(archive, into, suffix, limits, names)
            root = _extract(archive, into, limits)
            if not (root / "session.json").is_file():
                # A REACT folder: what it holds is bounded by the upload and unpacked caps, its pixels are not
                # totalled before decoding (its map views name no image sizes).
                return read_session(
                    root, map_name=names.map_name or None, robot=names.robot, session_id=names.session_id
                )
            data = read_dump(root, max_pixels=limits.pixels, max_objects=limits.objects, check_classes=check_classes)
            return dataclasses.replace(
                data, robot=names.robot or data.robot, session_id=names.session_id or data.session_id
            )
        except DumpTooLargeError as exc:
            raise TooLarge(f"session dump: {_scrub(str(exc), into)} ({_DUMP_LIMIT_SETTINGS[exc.limit]})") from None
        except InvalidSessionError as exc:
            raise InvalidDataError(f"session dump: {_scrub(str(exc), into)}") from None
        except InvalidDataError as exc:
            raise InvalidDataError(_scrub(str(exc), into)) from None


def read_upload_file(
    path: str, limits: UploadLimits, map_counts: Mapping[str, int], max_pairs: int, names: UploadNames | None = None
) -> SessionData:
    """:func:`read_upload` of the file at ``path``, refused past ``max_pairs`` for a map of ``map_counts``.

    Plain arguments only, so that it runs in :class:`UploadReader`'s process.
    """
    with open(path, "rb") as archive:
        return read_upload(
            archive, limits, lambda per_class: check_match_cost(per_class, map_counts, max_pairs), names
        )


class UploadReader:
    """A process that unpacks and reads uploads, one at a time, started on first use and replaced if it dies."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._pool: ProcessPoolExecutor | None = None

    def read(
        self,
        path: str,
        limits: UploadLimits,
        map_counts: Mapping[str, int],
        max_pairs: int,
        names: UploadNames | None = None,
    ) -> SessionData:
        """The session in the upload at ``path`` (blocking: call it from a worker thread)."""
        with self._lock:
            if self._pool is None:
                # spawn, not fork: a fork of the service would copy its threads' locks and its torch state.
                self._pool = ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn"))
            pool = self._pool
        try:
            return pool.submit(read_upload_file, path, limits, dict(map_counts), max_pairs, names).result()
        except BrokenProcessPool:
            logger.error("the upload reader process died reading %s; starting a new one", path)
            with self._lock:
                if self._pool is pool:
                    self._pool = None
            pool.shutdown(wait=False, cancel_futures=True)
            raise InvalidDataError("the upload could not be read: its reader process died (too large?)") from None

    def close(self) -> None:
        """Stop the reader process (if one was started)."""
        with self._lock:
            pool, self._pool = self._pool, None
        if pool is not None:
            pool.shutdown(wait=True, cancel_futures=True)


def _scrub(message: str, scratch: Path) -> str:
    """``message`` with the scratch directory taken out of its paths (they are the server's business)."""
    return message.replace(f"{scratch}/", "").replace(str(scratch), ".")


def _extract(archive: IO[bytes], into: Path, limits: UploadLimits) -> Path:
    """Unpack the tar member by member into ``into``, each checked from its header first. Returns the dump's root."""
    archive.seek(0)
    gzipped = archive.read(2) == GZIP_MAGIC
    archive.seek(0)
    source: IO[bytes] | gzip.GzipFile = gzip.GzipFile(fileobj=archive, mode="rb") if gzipped else archive
    stream = _Inflated(source, limits.unpacked_bytes)
    try:
        # "r|": a plain tar read forward only; the gzip layer (if any) is ours, so nothing is probed.
        with tarfile.open(fileobj=stream, mode="r|", tarinfo=_CheckedTarInfo) as tar:
            made: set[Path] = {into}
            for count, member in enumerate(tar, start=1):
                if count > limits.members:
                    raise TooLarge(f"upload has more than {limits.members} members (REACT_MAX_UPLOAD_MEMBERS)")
                # A dump is plain files and directories; a link, a device, an absolute path or '..' is an attack.
                name = PurePosixPath(member.name)
                if not (member.isfile() or member.isdir()) or name.is_absolute() or ".." in name.parts:
                    raise InvalidDataError(f"upload member {member.name!r}: only files and directories inside the dump")
                if member.size > limits.member_bytes:
                    raise TooLarge(
                        f"upload member {member.name!r} is {member.size} bytes, more than {limits.member_bytes} "
                        "(REACT_MAX_UPLOAD_MEMBER_BYTES)"
                    )
                _write_member(tar, member, into.joinpath(*name.parts), made)
            # Read to the end: gzip's trailer (CRC and length) is what proves the upload arrived whole; tarfile
            # alone accepts a stream cut short after its last complete member. Past the archive's end only its
            # zero padding may follow (a record, 10 KiB with GNU tar): gigabytes of zeros are a bomb, not a tar.
            trailing = 0
            while chunk := stream.read(1 << 16):
                trailing += len(chunk)
                if trailing > MAX_TRAILING_BYTES:
                    raise InvalidDataError(
                        f"upload is not a tar archive of a session dump: more than {MAX_TRAILING_BYTES} bytes "
                        "follow the end of the archive"
                    )
    except (tarfile.TarError, EOFError, OSError, zlib.error) as exc:
        raise InvalidDataError(f"upload is not a readable tar archive of a session dump: {exc}") from None
    try:
        return find_session_root(into)
    except InvalidSessionError as exc:
        raise InvalidDataError(f"upload: {exc}") from None


def _write_member(tar: tarfile.TarFile, member: tarfile.TarInfo, target: Path, made: set[Path]) -> None:
    """Write one checked member (a plain file or a directory, its path inside the scratch directory).

    Written here rather than by ``tar.extract``: nothing of the member's metadata (mode, owner, times) is
    wanted, and extract's per-member system calls made many empty members cost seconds. ``made`` are the
    directories created so far. A name given twice is refused (``x`` mode): a dump has no reason to overwrite.
    """
    if member.isdir():
        target.mkdir(parents=True, exist_ok=True)
        made.add(target)
        return
    if target.parent not in made:
        target.parent.mkdir(parents=True, exist_ok=True)
        made.add(target.parent)
    source = tar.extractfile(member)
    with target.open("xb") as out:
        if source is not None:
            shutil.copyfileobj(source, out, 1 << 20)


def check_attributes(data: SessionData, max_bytes: int) -> None:
    """Every object attribute of the session is at most ``max_bytes`` of JSON (413 otherwise)."""
    for obj in data.objects:
        for key, value in obj.attributes.items():
            check_attribute_size(value, f"object {obj.symbol} attribute {key!r}", max_bytes)


def check_attribute_size(value: Any, where: str, max_bytes: int) -> None:
    """An attribute value is at most ``max_bytes`` as JSON text (413 otherwise, naming the setting)."""
    size = len(json.dumps(value, ensure_ascii=False).encode("utf-8"))
    if size > max_bytes:
        raise TooLarge(f"{where}: value of {size} bytes, more than {max_bytes} (REACT_MAX_ATTRIBUTE_BYTES)")


def check_match_cost(per_class: Mapping[str, int], map_counts: Mapping[str, int], max_pairs: int) -> None:
    """The matcher's work on a session is bounded: per class, session × (session + map) objects.

    Clustering compares a class's session objects pairwise, and matching compares them with the map's objects
    of that class, so this sum is what one upload makes the matcher (and the map's lock) pay. ``per_class``
    counts the session's objects by class.
    """
    per_class = Counter(per_class)
    pairs = sum(n * (n + map_counts.get(label, 0)) for label, n in per_class.items())
    if pairs > max_pairs:
        label, n = per_class.most_common(1)[0]
        raise TooLarge(
            f"session would make the matcher compare {pairs} same-class pairs ({n} objects of class {label!r} "
            f"against {map_counts.get(label, 0)} of the map), more than {max_pairs} (REACT_MAX_MATCH_PAIRS)"
        )

"""Whole-session uploads: a tar (gzipped or not) of one dump, unpacked and read with every size bounded.

The route receives the body into a temporary file (capped by ``REACT_MAX_UPLOAD_BYTES`` while it arrives,
see ``service.guard``) and hands it to :func:`read_upload`: inflating, unpacking and decoding images are CPU
work that must never run on the event loop. Everything is streamed and checked before the work it would
cost: every tar header (count, size, type) in a first pass that writes nothing, the inflated total as it
inflates, the pixels from the dump's JSON (a REACT folder's from its PNG headers) before any image decodes,
the objects and the matcher's pairs before the session is built.
Gzip is told by its magic bytes and anything else read as a plain tar: never ``r:*``, which tries LZMA first.

:class:`UploadReader` runs all of it in a process of its own: parsing a large dump's JSON holds the GIL for
seconds (the event loop answered nothing meanwhile), and the memory a hostile upload makes the reader take is
the reader's, returned to the system when the process ends, never the service's. A read that runs past
``REACT_MAX_UPLOAD_READ_S`` is answered 413 and its process killed.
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
from dataclasses import dataclass
from multiprocessing.connection import Connection
from multiprocessing.process import BaseProcess
from pathlib import Path, PurePosixPath
from typing import IO, Any

from graph_store.errors import InvalidDataError
from react_sg_client.dump import read_dump
from react_sg_client.errors import DumpTooLargeError, InvalidSessionError
from react_sg_client.react_folder import read_react_folder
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
    #: Longest the reader process may take over one upload before it is killed (``REACT_MAX_UPLOAD_READ_S``).
    read_seconds: float = 120.0

    @classmethod
    def of(cls, settings: Settings) -> UploadLimits:
        """The limits the settings give."""
        return cls(
            unpacked_bytes=settings.max_unpacked_bytes,
            member_bytes=settings.max_upload_member_bytes,
            members=settings.max_upload_members,
            pixels=settings.max_upload_pixels,
            objects=settings.max_session_objects,
            read_seconds=settings.max_upload_read_s,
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
                # A REACT folder: its map views name no image sizes, so its pixels are summed from the PNG headers.
                return read_react_folder(
                    root,
                    map_name=names.map_name or None,
                    robot=names.robot,
                    session_id=names.session_id,
                    max_pixels=limits.pixels,
                    max_objects=limits.objects,
                    check_classes=check_classes,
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
        return read_upload(archive, limits, lambda per_class: check_match_cost(per_class, map_counts, max_pairs), names)


def _serve(connection: Connection) -> None:
    """The reader process: read each upload sent, answer (True, session) or (False, the exception)."""
    while True:
        try:
            job = connection.recv()
        except (EOFError, OSError):
            return  # the service closed its end: stop
        try:
            answer: tuple[bool, Any] = (True, read_upload_file(*job))
        except Exception as exc:
            answer = (False, exc)
        try:
            connection.send(answer)
        except Exception:  # an answer that does not pickle: say so rather than leave the service waiting
            logger.exception("the upload reader could not send its answer")
            connection.send((False, InvalidDataError("the upload could not be read")))


class UploadReader:
    """A process that unpacks and reads uploads, one at a time, started on first use (or by :meth:`start`) and
    replaced if it dies or runs past its deadline.

    The deadline (``UploadLimits.read_seconds``) is the backstop of every cap: an upload the caps let through
    that still keeps the reader busy longer gets a 413, and the process is killed, its memory with it.
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._process: BaseProcess | None = None
        self._connection: Connection | None = None

    def start(self) -> None:
        """Start the process now, so the first upload does not wait for its imports (returns at once)."""
        with self._lock:
            self._ensure_started()

    def _ensure_started(self) -> Connection:
        if self._process is None or self._connection is None or not self._process.is_alive():
            self._stop()
            # spawn, not fork: a fork of the service would copy its threads' locks and its torch state.
            context = multiprocessing.get_context("spawn")
            ours, theirs = context.Pipe()
            process = context.Process(target=_serve, args=(theirs,), name="react-upload-reader", daemon=True)
            process.start()
            theirs.close()
            self._process, self._connection = process, ours
        return self._connection

    @property
    def pid(self) -> int | None:
        """The reader process's id (None before it started)."""
        return None if self._process is None else self._process.pid

    def read(
        self,
        path: str,
        limits: UploadLimits,
        map_counts: Mapping[str, int],
        max_pairs: int,
        names: UploadNames | None = None,
    ) -> SessionData:
        """The session in the upload at ``path`` (blocking: call it from a worker thread).

        Uploads queue for the one process; each one's deadline starts when the process takes it.
        """
        with self._lock:
            connection = self._ensure_started()
            try:
                connection.send((path, limits, dict(map_counts), max_pairs, names))
                answered = connection.poll(limits.read_seconds)
                answer: tuple[bool, Any] | None = connection.recv() if answered else None
            except (EOFError, OSError):
                logger.error("the upload reader process died reading %s; starting a new one", path)
                self._stop()
                raise InvalidDataError("the upload could not be read: its reader process died (too large?)") from None
            if answer is None:
                logger.warning("the upload reader took more than %s s over %s; killing it", limits.read_seconds, path)
                self._stop()
                raise TooLarge(f"the upload took more than {limits.read_seconds:g} s to read (REACT_MAX_UPLOAD_READ_S)")
        ok, value = answer
        if not ok:
            failure: Exception = value
            raise failure
        data: SessionData = value
        return data

    def _stop(self) -> None:
        """Kill the process (if any) and forget it; the next read starts a new one."""
        process, connection = self._process, self._connection
        self._process = self._connection = None
        if connection is not None:
            connection.close()
        if process is not None:
            process.kill()
            process.join(timeout=10)

    def close(self) -> None:
        """Stop the reader process (if one was started): it ends when its pipe closes, killed if it does not."""
        with self._lock:
            process, connection = self._process, self._connection
            self._process = self._connection = None
        if connection is not None:
            connection.close()
        if process is not None:
            process.join(timeout=10)
            if process.is_alive():
                process.kill()
                process.join(timeout=10)


def _scrub(message: str, scratch: Path) -> str:
    """``message`` with the scratch directory taken out of its paths (they are the server's business)."""
    return message.replace(f"{scratch}/", "").replace(str(scratch), ".")


def _inflated(archive: IO[bytes], limits: UploadLimits) -> _Inflated:
    """The tar inside ``archive`` from its start (inflated when gzipped), capped at the unpacked limit."""
    archive.seek(0)
    gzipped = archive.read(2) == GZIP_MAGIC
    archive.seek(0)
    source: IO[bytes] | gzip.GzipFile = gzip.GzipFile(fileobj=archive, mode="rb") if gzipped else archive
    return _Inflated(source, limits.unpacked_bytes)


_BLOCK = 512
_EMPTY_BLOCK = bytes(_BLOCK)
_REGULAR_TYPES = (tarfile.REGTYPE, tarfile.AREGTYPE, tarfile.CONTTYPE)


def _read_block(stream: IO[bytes]) -> bytes:
    block = b""
    while len(block) < _BLOCK and (data := stream.read(_BLOCK - len(block))):
        block += data
    return block


def _skip(stream: IO[bytes], count: int) -> None:
    while count > 0:
        data = stream.read(min(count, 1 << 20))
        if not data:
            raise InvalidDataError("upload is not a readable tar archive of a session dump: it ends inside a member")
        count -= len(data)


def _header_field(block: bytes, start: int, end: int, what: str, index: int) -> int:
    """A numeric header field: octal text, or base-256 when its first byte has the high bit (GNU, large sizes)."""
    raw = block[start:end]
    if raw[0] & 0x80:
        if raw[0] == 0xFF:
            raise InvalidDataError(f"upload is not a readable tar archive of a session dump: member {index}: {what}<0")
        return int.from_bytes(bytes([raw[0] & 0x7F]) + raw[1:], "big")
    try:
        return int(raw.split(b"\0", 1)[0].strip() or b"0", 8)
    except ValueError:
        raise InvalidDataError(
            f"upload is not a readable tar archive of a session dump: member {index}: bad {what} field"
        ) from None


def scan_tar(stream: io.RawIOBase, limits: UploadLimits) -> int:
    """Check every header of the tar in ``stream`` before anything is written; returns the member count.

    Reads the 512-byte headers only (member data is skipped, never kept), so a tar of 100,000 empty members
    is refused at the first member past ``limits.members``, and one oversized or non-file member is refused
    from its header, before any earlier member was unpacked. Then reads to the end of the stream: a gzip's
    trailer (CRC and length) proves the upload arrived whole, and past the archive's end only its zero padding
    may follow (a record, 10 KiB with GNU tar): gigabytes of zeros are a bomb, not a tar. The unpacking pass
    (:func:`_extract`) checks each member again, as tarfile reads it.
    """
    members = 0
    # Buffered: headers are 512 bytes each, and 10,000 small reads through gzip cost more than the check.
    buffered = io.BufferedReader(stream, buffer_size=1 << 16)
    while len(block := _read_block(buffered)) == _BLOCK and block != _EMPTY_BLOCK:
        index = members + 1
        # The first header's checksum tells a tar from anything else; tarfile checks every one as it unpacks.
        if index == 1 and _header_field(block, 148, 156, "checksum", index) not in (
            sum(block[:148]) + 256 + sum(block[156:]),
            _signed_sum(block),
        ):
            raise InvalidDataError(
                f"upload is not a readable tar archive of a session dump: member {index}: bad header checksum"
            )
        kind = block[156:157]
        size = _header_field(block, 124, 136, "size", index)
        padded = -(-size // _BLOCK) * _BLOCK
        if kind in _HEADER_TYPES:
            if size > MAX_HEADER_BYTES:
                raise TooLarge(f"upload has an extended tar header of {size} bytes, more than {MAX_HEADER_BYTES}")
            _skip(buffered, padded)
            continue
        members = index
        if members > limits.members:
            raise TooLarge(f"upload has more than {limits.members} members (REACT_MAX_UPLOAD_MEMBERS)")
        if kind in _REGULAR_TYPES:
            if size > limits.member_bytes:
                raise TooLarge(
                    f"upload member {_header_name(block)!r} is {size} bytes, more than {limits.member_bytes} "
                    "(REACT_MAX_UPLOAD_MEMBER_BYTES)"
                )
            _skip(buffered, padded)
        elif kind != tarfile.DIRTYPE:
            raise InvalidDataError(f"upload member {_header_name(block)!r}: only files and directories inside the dump")
    if 0 < len(block) < _BLOCK:
        raise InvalidDataError("upload is not a readable tar archive of a session dump: it ends inside a header")
    trailing = 0
    while chunk := buffered.read(1 << 16):
        trailing += len(chunk)
        if trailing > MAX_TRAILING_BYTES:
            raise InvalidDataError(
                f"upload is not a tar archive of a session dump: more than {MAX_TRAILING_BYTES} bytes "
                "follow the end of the archive"
            )
    return members


def _header_name(block: bytes) -> str:
    """The member name a header gives (its ustar prefix joined), for messages: a pax path is not looked at."""
    prefix = block[345:500].split(b"\0", 1)[0] + b"/" if block[257:262] == b"ustar" and block[345] else b""
    return (prefix + block[:100].split(b"\0", 1)[0]).decode("utf-8", "replace")


def _signed_sum(block: bytes) -> int:
    """The header checksum as some old tars wrote it (bytes as signed chars)."""
    signed = sum(b - 256 if b > 127 else b for b in block[:148]) + 256
    return signed + sum(b - 256 if b > 127 else b for b in block[156:])


def _extract(archive: IO[bytes], into: Path, limits: UploadLimits) -> Path:
    """Unpack the tar member by member into ``into``, every header checked first. Returns the dump's root.

    Two passes over the (inflated) archive: :func:`scan_tar` checks every header and the archive's end without
    writing anything, then tarfile unpacks it, each member checked again from its header.
    """
    try:
        scan_tar(_inflated(archive, limits), limits)
    except (EOFError, OSError, zlib.error) as exc:
        raise InvalidDataError(f"upload is not a readable tar archive of a session dump: {exc}") from None
    stream = _inflated(archive, limits)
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
            # The archive's end (its trailer, what follows it) was checked by scan_tar.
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

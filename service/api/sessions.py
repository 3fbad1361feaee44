"""``/maps/{map}/sessions``: whole-session uploads, sessions and their change sets, graph export."""

from __future__ import annotations

import hashlib
import io
import tarfile
import tempfile
import uuid
import zlib
from pathlib import Path, PurePosixPath
from typing import Annotated, Any

from fastapi import APIRouter, HTTPException, Query, Request, Response, status
from sqlalchemy.orm import Session
from starlette.concurrency import run_in_threadpool

from clients.errors import InvalidSessionError
from clients.readers import find_session_root, read_session
from clients.schemas import ChangeSetRead, ListRead, MatchedRead, NewRead, SessionRead
from clients.session import SessionData
from clients.storable import storable_text
from graph_store import queries, sessions
from graph_store.errors import InvalidDataError, NotFoundError
from graph_store.models import DecisionKindDb
from graph_store.records import SessionInfo
from matcher import ChangeSet, Decision, DecisionKind
from service.api.deps import MapDep, ResourcesDep, SessionDep
from service.api.graphs import GRAPH_RESPONSES, graph_response
from service.auth import AuthorizedDep, check_robot
from service.export import Format, session_graph_bytes
from service.metrics import Metrics
from service.resources import Resources

router = APIRouter(prefix="/maps/{map_name}/sessions", tags=["sessions"])


def session_read(info: SessionInfo) -> SessionRead:
    """The API view of a session."""
    return SessionRead(
        id=info.id,
        map_id=info.map_id,
        robot=info.robot,
        external_id=info.external_id,
        status=info.status.value,
        started_at=info.started_at,
        applied_at=info.applied_at,
        sequence=info.sequence,
        error=info.error,
    )


def stored_change_set(db: Session, session_id: uuid.UUID) -> ChangeSetRead:
    """An applied change set, rebuilt from its audit decisions."""
    summary = queries.get_change_set(db, session_id=session_id)
    decisions = queries.list_decisions(db, session_id=session_id)
    return ChangeSetRead(
        session_id=session_id,
        provisional=False,
        sequence=summary.sequence,
        visual_threshold=summary.visual_threshold,
        matched=[
            MatchedRead(
                object_id=d.object_id,
                observation=d.observation_symbol or "",
                travel_distance=d.travel_distance or 0.0,
                visual_distance=d.visual_distance,
                size_difference=d.size_difference,
                unmatched_cost=d.unmatched_cost,
                novelty=d.novelty,
                reason=d.reason,
            )
            for d in decisions
            if d.kind is DecisionKindDb.MATCHED and d.object_id is not None
        ],
        absent=[d.object_id for d in decisions if d.kind is DecisionKindDb.ABSENT and d.object_id is not None],
        new=[
            NewRead(
                object_id=d.object_id,
                observation=d.observation_symbol or "",
                visual_distance=d.visual_distance,
                size_difference=d.size_difference,
                unmatched_cost=d.unmatched_cost,
                nearest_travel_distance=d.nearest_travel_distance,
                novelty=d.novelty,
                reason=d.reason,
            )
            for d in decisions
            if d.kind is DecisionKindDb.NEW
        ],
        unobserved=[d.object_id for d in decisions if d.kind is DecisionKindDb.UNOBSERVED and d.object_id is not None],
        total_travel_distance=summary.total_travel_distance,
    )


def provisional_change_set(session_id: uuid.UUID, change_set: ChangeSet) -> ChangeSetRead:
    """A change set computed for an open session; new objects have no identity yet."""
    audit = {d.observation_id: d for d in change_set.decisions if d.observation_id is not None}
    empty = Decision(DecisionKind.NEW, None, None)
    matched = []
    for m in change_set.matched:
        d = audit.get(m.observation_id, empty)
        matched.append(
            MatchedRead(
                object_id=uuid.UUID(m.object_id),
                observation=m.observation_id,
                travel_distance=m.travel_distance,
                visual_distance=m.visual_distance,
                size_difference=d.size_difference,
                unmatched_cost=d.unmatched_cost,
                novelty=d.novelty,
                reason=d.reason or None,
            )
        )
    new = []
    for n in change_set.new:
        d = audit.get(n.observation_id, empty)
        new.append(
            NewRead(
                object_id=None,
                observation=n.observation_id,
                visual_distance=d.visual_distance,
                size_difference=d.size_difference,
                unmatched_cost=d.unmatched_cost,
                nearest_travel_distance=d.nearest_travel_distance,
                novelty=d.novelty,
                reason=d.reason or None,
            )
        )
    return ChangeSetRead(
        session_id=session_id,
        provisional=True,
        sequence=None,
        visual_threshold=change_set.visual_threshold,
        matched=matched,
        absent=[uuid.UUID(a) for a in change_set.absent],
        new=new,
        unobserved=[uuid.UUID(u) for u in change_set.unobserved],
        total_travel_distance=change_set.total_travel_distance,
    )


#: An upload unpacks to at most this many times REACT_MAX_UPLOAD_BYTES (PNGs barely compress; a bigger ratio
#: is a decompression bomb).
MAX_EXPANSION = 4


def _too_large(detail: str) -> HTTPException:
    return HTTPException(status_code=status.HTTP_413_CONTENT_TOO_LARGE, detail=detail)


async def _read_body(request: Request, limit: int) -> bytes:
    declared = request.headers.get("content-length", "")
    if declared.isdigit() and int(declared) > limit:
        raise _too_large(f"upload of {declared} bytes exceeds the limit of {limit} bytes (REACT_MAX_UPLOAD_BYTES)")
    chunks, size = [], 0
    async for chunk in request.stream():
        size += len(chunk)
        if size > limit:
            raise _too_large(f"upload exceeds the limit of {limit} bytes (REACT_MAX_UPLOAD_BYTES)")
        chunks.append(chunk)
    return b"".join(chunks)


def _gunzip(archive: bytes, limit: int) -> bytes:
    """The tar inside a gzip upload, inflated at most to ``limit`` bytes; a cut-short stream is refused.

    tarfile alone accepts a gzip that ends early as long as the last member is whole; the gzip trailer (CRC and
    length) is what proves the upload arrived complete.
    """
    if not archive.startswith(b"\x1f\x8b"):
        return archive
    inflater = zlib.decompressobj(wbits=31)
    raw = inflater.decompress(archive, limit + 1)
    if len(raw) > limit:
        raise _too_large(f"upload unpacks to more than {MAX_EXPANSION} × the upload limit")
    if not inflater.eof:
        raise InvalidDataError("upload is not a readable tar archive of a session dump: the gzip stream is truncated")
    return raw


def _extract(archive: bytes, into: Path, limit: int) -> Path:
    """Unpack a (gzipped) tar of a session folder; members may not leave ``into``. Returns the folder's root."""
    try:
        with tarfile.open(fileobj=io.BytesIO(_gunzip(archive, limit * MAX_EXPANSION)), mode="r:*") as tar:
            members = tar.getmembers()
            for member in members:
                # A dump is plain files and directories; a link, a device, an absolute path or '..' is an attack.
                name = PurePosixPath(member.name)
                if not (member.isfile() or member.isdir()) or name.is_absolute() or ".." in name.parts:
                    raise InvalidDataError(f"upload member {member.name!r}: only files and directories inside the dump")
            unpacked = sum(m.size for m in members if m.isfile())
            if unpacked > limit * MAX_EXPANSION:
                raise _too_large(f"upload unpacks to {unpacked} bytes, more than {MAX_EXPANSION} × the upload limit")
            # The "data" filter refuses absolute paths, '..', links out of the tree and device files.
            tar.extractall(into, members=members, filter="data")
    except (tarfile.TarError, EOFError, OSError, zlib.error) as exc:
        raise InvalidDataError(f"upload is not a readable tar archive of a session dump: {exc}") from exc
    try:
        return find_session_root(into)
    except InvalidSessionError as exc:
        raise InvalidDataError(f"upload: {exc}") from None


@router.post(
    "",
    operation_id="upload_session",
    status_code=status.HTTP_201_CREATED,
    openapi_extra={
        "requestBody": {
            "required": True,
            "content": {
                "application/gzip": {"schema": {"type": "string", "format": "binary"}},
                "application/json": {"schema": {"type": "object"}},
                "application/octet-stream": {"schema": {"type": "string", "format": "binary"}},
            },
            "description": "a tar (optionally gzipped) of one session folder (a session dump, as react-sg simulate "
            "writes it, or a REACT reference folder), or a Spark-DSG graph file (JSON or binary)",
        }
    },
)
async def upload_session(
    map_name: str,
    request: Request,
    resources: ResourcesDep,
    key: AuthorizedDep,
    max_travel_distance: Annotated[
        float | None, Query(gt=0, allow_inf_nan=False, description="metres; default: the map's gate")
    ] = None,
    robot: Annotated[str | None, Query(min_length=1, max_length=200, description="default: the upload's")] = None,
    session: Annotated[
        str | None, Query(min_length=1, max_length=200, description="session id; default: the upload's")
    ] = None,
) -> ChangeSetRead:
    """Ingest a whole session and apply it; re-uploading an applied session returns its change set.

    The body is a tar(.gz) of a session dump or of a REACT folder, or a Spark-DSG graph (told apart by content).
    A graph names no session: its id defaults to a digest of the body, so a resent graph is the same session.
    """
    try:
        for value, what in ((map_name, "map name"), (robot, "robot"), (session, "session")):
            if value is not None:
                storable_text(value, what)
    except InvalidSessionError as exc:
        raise InvalidDataError(str(exc)) from None
    limit = request.app.state.settings.max_upload_bytes
    body = await _read_body(request, limit)
    graph_suffix = _spark_dsg_suffix(body)
    with tempfile.TemporaryDirectory(prefix="react-upload-") as scratch:
        try:
            if graph_suffix is None:
                root = _extract(body, Path(scratch), limit)
            else:
                root = Path(scratch) / f"upload{graph_suffix}"
                root.write_bytes(body)
                session = session or f"dsg-{hashlib.sha256(body).hexdigest()[:16]}"
            data = read_session(root, map_name=map_name, robot=robot, session_id=session)
        except InvalidSessionError as exc:
            raise InvalidDataError(f"session upload: {exc}") from exc
    check_robot(key, data.robot)
    parameters = {} if max_travel_distance is None else {"max_travel_distance": max_travel_distance}
    # Matching and embedding are CPU work: keep them off the event loop.
    return await run_in_threadpool(_ingest, resources, data, parameters, request.app.state.metrics)


def _spark_dsg_suffix(body: bytes) -> str | None:
    """``.json`` or ``.sparkdsg`` when the body is a Spark-DSG graph rather than a tar; None otherwise."""
    if body.startswith(b"\x1f\x8b") or body[257:262] == b"ustar":
        return None  # gzip or tar
    if body.lstrip()[:1] == b"{":
        return ".json"
    if b"SPARK_DSG" in body[:64]:
        return ".sparkdsg"  # the binary encoding's header
    return None  # neither: the tar reader says what is wrong


def _ingest(resources: Resources, data: SessionData, parameters: dict[str, Any], metrics: Metrics) -> ChangeSetRead:
    outcome = resources.ingestor.ingest(data, parameters=parameters)
    if outcome.applied_now:
        metrics.sessions_applied.inc()
    with resources.sessions.begin() as db:
        return stored_change_set(db, outcome.session_id)


def _session_of_map(db: SessionDep, map_info: MapDep, session_id: uuid.UUID) -> SessionInfo:
    info = sessions.get_session(db, session_id=session_id)
    if info.map_id != map_info.id:
        raise NotFoundError(f"session {session_id} is not a session of map {map_info.name!r}")
    return info


@router.get("", operation_id="list_sessions")
def list_sessions(map_info: MapDep, db: SessionDep) -> ListRead[SessionRead]:
    """Sessions of the map, applied ones in their applied order first."""
    data = [session_read(s) for s in sessions.list_sessions(db, map_id=map_info.id)]
    return ListRead(data=data, count=len(data))


@router.get("/{session_id}", operation_id="get_session")
def get_session(session_id: uuid.UUID, map_info: MapDep, db: SessionDep) -> SessionRead:
    """One session."""
    return session_read(_session_of_map(db, map_info, session_id))


@router.get("/{session_id}/changes", operation_id="get_session_changes")
def get_session_changes(
    session_id: uuid.UUID, map_info: MapDep, db: SessionDep, resources: ResourcesDep
) -> ChangeSetRead:
    """The session's change set: the applied one, or a provisional one while the session is open."""
    info = _session_of_map(db, map_info, session_id)
    if info.sequence is not None:
        return stored_change_set(db, session_id)
    return provisional_change_set(session_id, resources.ingestor.provisional(session_id))


@router.get(
    "/{session_id}/graph", operation_id="export_session_graph", response_class=Response, responses=GRAPH_RESPONSES
)
def export_session_graph(
    session_id: uuid.UUID,
    map_info: MapDep,
    db: SessionDep,
    format: Format = "spark_dsg",
) -> Response:
    """The session's whole scene graph as Spark-DSG (JSON or binary) or networkx node-link JSON, with object
    identities."""
    _session_of_map(db, map_info, session_id)
    graph = sessions.get_session_graph(db, session_id=session_id)
    return graph_response(session_graph_bytes(graph, format, session_id=session_id), format, f"session-{session_id}")

"""``/maps/{map}/sessions``: whole-session uploads, sessions and their change sets, graph export."""

from __future__ import annotations

import dataclasses
import hashlib
import tempfile
import uuid
from datetime import datetime
from typing import Annotated, Any

from fastapi import APIRouter, Query, Request, Response, status
from pydantic import BaseModel
from starlette.concurrency import run_in_threadpool

from graph_store import maps, queries, sessions
from graph_store.errors import InvalidDataError, NotFoundError
from graph_store.models import Role
from graph_store.records import SessionInfo
from react_sg_client.errors import InvalidSessionError
from react_sg_client.schemas import ChangeSetRead, ListRead, SessionRead
from react_sg_client.session import SessionData
from react_sg_client.storable import map_name as valid_map_name
from react_sg_client.storable import storable_text
from service.api.deps import MapDep, ResourcesDep, SessionDep
from service.api.graphs import GRAPH_RESPONSES, graph_response
from service.auth import AuthorizedDep, Forbidden, check_robot
from service.export import Format, session_graph_bytes
from service.live import applied_message
from service.metrics import Metrics
from service.resources import Resources
from service.settings import Settings
from service.upload import UploadLimits, UploadNames, check_attributes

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
    Only an admin key creates the map by uploading to a new name (as ``POST /maps`` does); the body's size is
    capped by ``service.guard`` while it arrives, the rest by ``service.upload`` in a process of its own.
    """
    try:
        valid_map_name(map_name)
        for value, what in ((robot, "robot"), (session, "session")):
            if value is not None:
                storable_text(value, what)
    except InvalidSessionError as exc:
        raise InvalidDataError(str(exc)) from None
    if key is not None and key.role is not Role.ADMIN and not await run_in_threadpool(_map_exists, resources, map_name):
        raise Forbidden(f"map {map_name!r} does not exist, and only an admin key creates maps (POST /maps)")
    settings: Settings = request.app.state.settings
    names = UploadNames(map_name=map_name, robot=robot, session_id=session)
    with tempfile.NamedTemporaryFile(prefix="react-upload-") as received:
        digest = hashlib.sha256()
        async for chunk in request.stream():
            received.write(chunk)
            digest.update(chunk)
        received.flush()
        names = dataclasses.replace(names, graph_session_id=f"dsg-{digest.hexdigest()[:16]}")
        # Inflating, unpacking and decoding images are CPU work: never on the event loop (nor in its process).
        data = await run_in_threadpool(_read, resources, received.name, names, settings)
    check_robot(key, data.robot)
    data = dataclasses.replace(data, map_name=map_name)
    parameters = {} if max_travel_distance is None else {"max_travel_distance": max_travel_distance}
    result = await run_in_threadpool(_ingest, resources, data, parameters, request.app.state.metrics, settings)
    # The viewers open on this map reload (service/live.py; zenoh sessions reach them through the worker).
    counts = {kind: len(getattr(result, kind)) for kind in ("matched", "new", "absent", "unobserved")}
    request.app.state.feed.publish(
        map_name,
        applied_message(session_id=str(result.session_id), robot=data.robot, sequence=result.sequence, counts=counts),
    )
    return result


def _map_exists(resources: Resources, name: str) -> bool:
    with resources.sessions.begin() as db:
        return maps.find_map_by_name(db, name=name) is not None


def _read(resources: Resources, path: str, names: UploadNames, settings: Settings) -> SessionData:
    """The uploaded session, refused before it is built when it would cost the matcher too much."""
    with resources.sessions.begin() as db:
        found = maps.find_map_by_name(db, name=names.map_name)
        counts = {} if found is None else queries.count_objects_by_label(db, map_id=found.id)
    return resources.uploads.read(path, UploadLimits.of(settings), counts, settings.max_match_pairs, names)


def _ingest(
    resources: Resources, data: SessionData, parameters: dict[str, Any], metrics: Metrics, settings: Settings
) -> ChangeSetRead:
    check_attributes(data, settings.max_attribute_bytes)
    outcome = resources.ingestor.ingest(data, parameters=parameters)
    if outcome.applied_now:
        metrics.sessions_applied.inc()
    return outcome.change_set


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
    return resources.ingestor.change_set(_session_of_map(db, map_info, session_id))


class TrajectoryPointRead(BaseModel):
    """One camera position of a session: where the robot's camera was when a frame was captured."""

    frame: str
    captured_at: datetime | None
    position: tuple[float, float, float]


@router.get("/{session_id}/trajectory", operation_id="get_session_trajectory")
def get_session_trajectory(session_id: uuid.UUID, map_info: MapDep, db: SessionDep) -> ListRead[TrajectoryPointRead]:
    """The robot's path in the session: the camera position of each posed frame, in capture order."""
    _session_of_map(db, map_info, session_id)
    points = [
        TrajectoryPointRead(frame=p.frame, captured_at=p.captured_at, position=p.position)
        for p in sessions.list_camera_positions(db, session_id=session_id)
    ]
    return ListRead(data=points, count=len(points))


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

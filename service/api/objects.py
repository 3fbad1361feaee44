"""``/maps/{map}/objects`` and ``/where``, clusters, views, search: what planners, robots, auditors ask of objects."""

from __future__ import annotations

import io
import uuid
from datetime import datetime
from typing import Annotated

import numpy as np
from fastapi import APIRouter, Depends, Path, Query, Request, Response, status
from PIL import Image

from graph_store import queries
from graph_store.attributes import add_attribute
from graph_store.errors import InvalidDataError, NotFoundError
from graph_store.models import Provenance
from graph_store.records import AttributeInfo, ObjectInfo
from react_sg_client.schemas import (
    AttributeCreate,
    AttributeRead,
    ClusterRead,
    HistoryEntryRead,
    ListRead,
    NeighbourRead,
    ObjectRead,
    ObjectStateName,
    Region,
    SearchCreate,
    WhereRead,
    parse_region,
)
from service.api.deps import MapDep, SessionDep, get_resources
from service.convert import decode_image, view_mask
from service.pixels import view_png, whole_frame
from service.upload import check_attribute_size
from service.where import ObjectFilter, object_history, where_is
from service.where import find_objects as find_where
from service.where import list_objects as list_map_objects

router = APIRouter(prefix="/maps/{map_name}", tags=["objects"])

#: Largest id or offset PostgreSQL's bigint holds: anything larger is refused as invalid input, not sent to SQL.
MAX_BIGINT = 2**63 - 1


def _object_of_map(db: SessionDep, map_info: MapDep, object_id: uuid.UUID) -> ObjectInfo:
    info = queries.get_object(db, object_id=object_id)
    if info.map_id != map_info.id:
        raise NotFoundError(f"object {object_id} is not an object of map {map_info.name!r}")
    return info


def _region(value: str | None) -> Region | None:
    if value is None:
        return None
    try:
        return parse_region(value)
    except ValueError as exc:
        raise InvalidDataError(str(exc)) from None


def object_filter(
    label: str | None = None,
    state: Annotated[list[ObjectStateName] | None, Query()] = None,
    room: Annotated[str | None, Query(description="room symbol or semantic label, e.g. R(1) or kitchen")] = None,
    region: Annotated[str | None, Query(description="box x0,y0,z0,x1,y1,z1 in metres")] = None,
    as_of: Annotated[datetime | None, Query(description="state as it was at this time")] = None,
    as_of_session: Annotated[uuid.UUID | None, Query(description="state right after this session")] = None,
    limit: Annotated[int, Query(ge=1, le=100_000)] = 1000,
    offset: Annotated[int, Query(ge=0, le=MAX_BIGINT)] = 0,
) -> ObjectFilter:
    """The object filters of the query string, shared by the object list and find."""
    return ObjectFilter(
        label=label,
        states=tuple(state or ()),
        room=room,
        region=_region(region),
        as_of=as_of,
        as_of_session=as_of_session,
        limit=limit,
        offset=offset,
    )


ObjectFilterDep = Annotated[ObjectFilter, Depends(object_filter)]


@router.get("/objects", operation_id="list_objects")
def list_objects(map_info: MapDep, db: SessionDep, filters: ObjectFilterDep) -> ListRead[ObjectRead]:
    """Objects of the map now, or as of a time or a session, filtered by class, state, room and box."""
    data = list_map_objects(db, map_id=map_info.id, filters=filters)
    return ListRead(data=data, count=len(data))


@router.get("/where", operation_id="find_objects")
def find_objects(map_name: str, db: SessionDep, filters: ObjectFilterDep) -> ListRead[WhereRead]:
    """Where each object is that the object list keeps for the same filters, in id order: one request.

    The same records zenoh's find answers; as of a time or a session, each object's room, last sighting and
    sessions since are those of that moment.
    """
    data = find_where(db, map_name=map_name, filters=filters)
    return ListRead(data=data, count=len(data))


@router.get("/objects/{object_id}", operation_id="where_is_object")
async def where_is_object(map_name: str, object_id: uuid.UUID, request: Request) -> WhereRead:
    """Where the object is now: position, state, room, when it was last seen, how many sessions since."""
    # Planners ask this at a high rate (benchmarks/api_load.py), so it runs on the event loop end to end: no
    # dependencies of its own and no worker thread (FastAPI runs each plain-def function on one, and under load
    # the hand-offs between threads cost more than the queries), the use case awaiting its one statement through
    # the async pool, outside a transaction.
    return await get_resources(request).read(where_is, map_name=map_name, object_id=object_id)


@router.get(
    "/objects/{object_id}/history", operation_id="get_object_history", response_model=ListRead[HistoryEntryRead]
)
async def get_object_history(map_name: str, object_id: uuid.UUID, request: Request) -> Response:
    """Every applied session's verdict on the object, oldest first."""
    # On the event loop through the read pool, as "where is" (no worker thread, no BEGIN and COMMIT, no ping: a
    # read that finds its connection dropped is tried again), and the JSON written by pydantic from the model:
    # FastAPI's own serialisation of a returned model (validated again, then json.dumps) took about ten times as
    # long for a year's thousand entries (the README's Scale table; benchmarks/storage.py measures the route).
    history = await get_resources(request).read(object_history, map_name=map_name, object_id=object_id)
    return Response(history.model_dump_json(), media_type="application/json")


def _attribute_read(a: AttributeInfo, provenance: Provenance) -> AttributeRead:
    return AttributeRead(
        key=a.key,
        value=a.value,
        vector=None if a.vector is None else [float(v) for v in a.vector],
        provenance=provenance.value,
        source_session_id=a.source_session_id,
        created_at=a.created_at,
    )


@router.get("/objects/{object_id}/attributes", operation_id="list_object_attributes")
def list_object_attributes(object_id: uuid.UUID, map_info: MapDep, db: SessionDep) -> ListRead[AttributeRead]:
    """The object's attributes, its own and those it shares with its cluster, each with its provenance.

    An own attribute measured in an earlier session than the object's latest sighting has been *transferred*
    (the object kept it when it moved); a cluster attribute is *inherited* by every member.
    """
    info = _object_of_map(db, map_info, object_id)
    own = queries.list_attributes(db, object_id=object_id)
    shared = queries.list_attributes(db, cluster_id=info.cluster_id)
    data = [
        _attribute_read(
            a,
            Provenance.TRANSFERRED
            if a.provenance is Provenance.MEASURED and a.source_session_id not in (None, info.last_seen_session_id)
            else a.provenance,
        )
        for a in own
    ] + [_attribute_read(a, Provenance.INHERITED) for a in shared]
    return ListRead(data=data, count=len(data))


@router.post(
    "/objects/{object_id}/attributes", operation_id="add_object_attribute", status_code=status.HTTP_201_CREATED
)
def add_object_attribute(
    object_id: uuid.UUID, body: AttributeCreate, map_info: MapDep, db: SessionDep, request: Request
) -> AttributeRead:
    """Attach an attribute (a JSON value and/or a vector, e.g. a CLIP embedding) to an object or its cluster."""
    check_attribute_size(body.value, "value", request.app.state.settings.max_attribute_bytes)
    info = _object_of_map(db, map_info, object_id)
    stored = add_attribute(
        db,
        map_id=map_info.id,
        key=body.key,
        value=body.value,
        vector=None if body.vector is None else np.asarray(body.vector, dtype=np.float32),
        object_id=None if body.shared else object_id,
        cluster_id=info.cluster_id if body.shared else None,
        source_session_id=info.last_seen_session_id,
    )
    return _attribute_read(stored, Provenance.INHERITED if body.shared else Provenance.MEASURED)


@router.get("/clusters", operation_id="list_clusters")
def list_clusters(map_info: MapDep, db: SessionDep) -> ListRead[ClusterRead]:
    """The map's clusters of identical-looking objects, with members and their image library (view ids)."""
    data = [
        ClusterRead(
            id=c.id,
            semantic_label=c.semantic_label,
            view_count=c.view_count,
            members=list(c.member_ids),
            views=[v for m in c.member_ids for v in queries.list_object_views(db, object_id=m, limit=5)][:20],
        )
        for c in queries.list_clusters(db, map_id=map_info.id)
    ]
    return ListRead(data=data, count=len(data))


@router.get("/objects/{object_id}/views", operation_id="list_object_views")
def list_object_views(object_id: uuid.UUID, map_info: MapDep, db: SessionDep) -> ListRead[int]:
    """Ids of the object's stored views, newest first (fetch each as an image from /views/{id}.png)."""
    _object_of_map(db, map_info, object_id)
    data = queries.list_object_views(db, object_id=object_id)
    return ListRead(data=data, count=len(data))


@router.get(
    "/views/{view_id}.png",
    operation_id="get_view_image",
    response_class=Response,
    responses={200: {"content": {"image/png": {}}}},
)
def get_view_image(view_id: Annotated[int, Path(ge=0, le=MAX_BIGINT)], map_info: MapDep, db: SessionDep) -> Response:
    """One view as a PNG: the frame cropped to the mask's box, background blacked out (kept by retention)."""
    pixels = queries.get_view_pixels(db, map_id=map_info.id, view_id=view_id)
    return Response(view_png(pixels), media_type="image/png")


#: RGB of the mask's outline on a full frame (the viewer's "moved" orange, readable on most scenes).
OUTLINE_RGB = (255, 96, 0)


@router.get(
    "/views/{view_id}/frame.png",
    operation_id="get_view_frame",
    response_class=Response,
    responses={200: {"content": {"image/png": {}}}, 410: {"description": "the map's retention dropped the frame"}},
)
def get_view_frame(view_id: Annotated[int, Path(ge=0, le=MAX_BIGINT)], map_info: MapDep, db: SessionDep) -> Response:
    """The whole frame a view was cut from, as a PNG, with the view's mask outlined (410 once retention dropped it)."""
    pixels = queries.get_view_pixels(db, map_id=map_info.id, view_id=view_id)
    rgb = decode_image(whole_frame(pixels)).copy()
    mask = view_mask(pixels.mask_box, pixels.mask, pixels.width, pixels.height)
    # The outline: mask pixels with a 4-neighbour outside it, thickened by one pixel so it shows when scaled.
    inner = mask.copy()
    inner[1:, :] &= mask[:-1, :]
    inner[:-1, :] &= mask[1:, :]
    inner[:, 1:] &= mask[:, :-1]
    inner[:, :-1] &= mask[:, 1:]
    edge = mask & ~inner
    thick = edge.copy()
    thick[1:, :] |= edge[:-1, :]
    thick[:-1, :] |= edge[1:, :]
    thick[:, 1:] |= edge[:, :-1]
    thick[:, :-1] |= edge[:, 1:]
    rgb[thick] = OUTLINE_RGB
    buffer = io.BytesIO()
    Image.fromarray(rgb).save(buffer, format="PNG")
    return Response(buffer.getvalue(), media_type="image/png")


@router.post("/search", operation_id="search_objects")
def search_objects(body: SearchCreate, map_info: MapDep, db: SessionDep) -> ListRead[NeighbourRead]:
    """Objects nearest to a vector: their visual embedding, or a named attribute vector (pgvector HNSW)."""
    if body.attribute is None:
        model = map_info.embedding_model
        if model is not None and len(body.vector) != model.dim:
            raise InvalidDataError(f"vector has dimension {len(body.vector)}, but the map's model has {model.dim}")
        hits = queries.nearest_objects(db, map_id=map_info.id, vector=body.vector, k=body.k)
    else:
        hits = queries.nearest_by_attribute(db, map_id=map_info.id, key=body.attribute, vector=body.vector, k=body.k)
    data = [NeighbourRead(object_id=uuid.UUID(str(h.id)), distance=h.distance) for h in hits]
    return ListRead(data=data, count=len(data))

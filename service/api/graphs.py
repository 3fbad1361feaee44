"""``/maps/{map}/graph``: the map itself as a graph, now or as of a session or a time (Spark-DSG or node-link)."""

from __future__ import annotations

import uuid
from datetime import datetime
from typing import Annotated

from fastapi import APIRouter, HTTPException, Query, Response, status

from service.api.deps import MapDep, SessionDep
from service.export import MEDIA_TYPES, Format, map_graph_bytes, map_snapshot

router = APIRouter(prefix="/maps/{map_name}", tags=["export"])

#: What the export routes answer with, for the OpenAPI document.
GRAPH_RESPONSES: dict[int | str, dict[str, object]] = {
    200: {
        "description": "Spark-DSG JSON (spark_dsg), Spark-DSG binary (sparkdsg) or networkx node-link JSON",
        "content": {"application/json": {}, "application/octet-stream": {}},
    }
}


def graph_response(body: bytes, format: Format, name: str) -> Response:
    """The export's body with its media type, named as a download."""
    suffix = ".sparkdsg" if format == "sparkdsg" else ".json"
    headers = {"Content-Disposition": f'attachment; filename="{name}{suffix}"'}
    return Response(body, media_type=MEDIA_TYPES[format], headers=headers)


@router.get("/graph", operation_id="export_map_graph", response_class=Response, responses=GRAPH_RESPONSES)
def export_map_graph(
    map_info: MapDep,
    db: SessionDep,
    format: Format = "spark_dsg",
    as_of: Annotated[datetime | None, Query(description="the map as it was at this time")] = None,
    as_of_session: Annotated[uuid.UUID | None, Query(description="the map right after this session")] = None,
) -> Response:
    """Every object of the map with its identity, state, label, cluster, last position and room."""
    if as_of is not None and as_of_session is not None:
        raise HTTPException(
            status.HTTP_422_UNPROCESSABLE_CONTENT, "as_of and as_of_session: give one of them, not both"
        )
    snapshot = map_snapshot(db, map_info=map_info, as_of=as_of, as_of_session=as_of_session)
    return graph_response(map_graph_bytes(snapshot, format), format, f"{map_info.name}-map")

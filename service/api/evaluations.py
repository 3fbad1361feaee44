"""``/maps/{map}/evaluation.png``: the F1-against-γ plot of the map's latest evaluation, for the viewer.

There is no evaluation store yet: ``react-sg evaluate`` writes ``sweep.png`` files to disk, and an operator
uploads the one that belongs to a map. The plot is kept under the service's state directory, one file per map.
Until one is uploaded the answer is an honest 404.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from fastapi import APIRouter, Depends, Request, Response, status
from fastapi.responses import FileResponse

from graph_store.errors import InvalidDataError, NotFoundError
from graph_store.records import MapInfo
from service.api.deps import MapDep
from service.auth import require_admin

router = APIRouter(prefix="/maps/{map_name}", tags=["evaluations"])

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
MAX_PLOT_BYTES = 10 * 1024 * 1024


def _plot_path(request: Request, map_info: MapInfo) -> Path:
    # By map id, not name: a map deleted and re-created under the same name must not show the old plot.
    state_dir: Path = request.app.state.settings.state_dir
    return state_dir / "evaluations" / f"{map_info.id}.png"


@router.get(
    "/evaluation.png",
    operation_id="get_evaluation_plot",
    response_class=FileResponse,
    responses={200: {"content": {"image/png": {}}}, 404: {"description": "no evaluation uploaded for this map"}},
)
def get_evaluation_plot(request: Request, map_info: MapDep) -> FileResponse:
    """The F1-against-γ plot of the map's evaluation (404 when none has been uploaded)."""
    path = _plot_path(request, map_info)
    if not path.is_file():
        raise NotFoundError(f"no evaluation plot for map {map_info.name!r}; upload one with PUT evaluation.png")
    return FileResponse(path, media_type="image/png", headers={"Cache-Control": "no-cache"})


@router.put(
    "/evaluation.png",
    operation_id="put_evaluation_plot",
    status_code=status.HTTP_204_NO_CONTENT,
    dependencies=[Depends(require_admin)],
    openapi_extra={"requestBody": {"required": True, "content": {"image/png": {"schema": {"type": "string"}}}}},
)
async def put_evaluation_plot(request: Request, map_info: MapDep) -> Response:
    """Store the F1-against-γ plot (``sweep.png`` of ``react-sg evaluate``) shown for the map."""
    chunks, size = [], 0
    async for chunk in request.stream():
        size += len(chunk)
        if size > MAX_PLOT_BYTES:
            raise InvalidDataError(f"evaluation plot exceeds {MAX_PLOT_BYTES} bytes")
        chunks.append(chunk)
    body = b"".join(chunks)
    if not body.startswith(PNG_SIGNATURE):
        raise InvalidDataError("evaluation plot must be a PNG image (body does not start with the PNG signature)")
    path = _plot_path(request, map_info)
    path.parent.mkdir(parents=True, exist_ok=True)
    # Write then rename, so a reader never gets half a file.
    descriptor, scratch = tempfile.mkstemp(dir=path.parent, suffix=".part")
    with os.fdopen(descriptor, "wb") as handle:
        handle.write(body)
    os.replace(scratch, path)
    return Response(status_code=status.HTTP_204_NO_CONTENT)

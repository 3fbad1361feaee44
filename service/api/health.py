"""``/health``: is the service up, is its database reachable, and which Postgres and pgvector does it run."""

from __future__ import annotations

from fastapi import APIRouter
from fastapi.responses import JSONResponse
from pydantic import BaseModel
from sqlalchemy.exc import SQLAlchemyError

from graph_store import database
from service import __version__, problems
from service.api.deps import ResourcesDep

router = APIRouter(tags=["health"])


class HealthRead(BaseModel):
    """The service is up and its database answers."""

    status: str
    version: str
    database: str
    postgres: str
    pgvector: str


@router.get(
    "/health",
    operation_id="get_health",
    response_model=HealthRead,
    responses={503: {"description": "the database is unreachable"}},
)
def get_health(resources: ResourcesDep) -> HealthRead | JSONResponse:
    """Report liveness and the database versions; 503 when the database does not answer."""
    try:
        versions = database.server_versions(resources.engine)
    except SQLAlchemyError as exc:
        return problems.problem(503, f"database unreachable: {type(exc).__name__}")
    return HealthRead(
        status="ok",
        version=__version__,
        database="embedded" if resources.embedded is not None else "external",
        postgres=versions["postgres"],
        pgvector=versions["pgvector"],
    )

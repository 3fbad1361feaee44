"""Typed FastAPI dependencies shared by the routers."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Annotated

from fastapi import Depends, Request
from sqlalchemy.orm import Session

from graph_store import maps
from graph_store.errors import NotFoundError
from graph_store.records import MapInfo
from service.resources import Resources


def get_resources(request: Request) -> Resources:
    """The resources the lifespan opened."""
    resources: Resources = request.app.state.resources
    return resources


def get_db(request: Request) -> Iterator[Session]:
    """A database session whose transaction commits when the route returns and rolls back when it raises."""
    with get_resources(request).sessions.begin() as session:
        yield session


ResourcesDep = Annotated[Resources, Depends(get_resources)]
SessionDep = Annotated[Session, Depends(get_db)]


def get_map_info(map_name: str, db: SessionDep) -> MapInfo:
    """The map named in the path (404 when there is none)."""
    found = maps.find_map_by_name(db, name=map_name)
    if found is None:
        raise NotFoundError(f"map {map_name!r} does not exist")
    return found


MapDep = Annotated[MapInfo, Depends(get_map_info)]

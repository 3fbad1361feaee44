"""``/maps``: the places robots map again and again."""

from __future__ import annotations

from fastapi import APIRouter, Depends, status

from graph_store import maps
from graph_store.records import MapInfo
from react_sg_client.schemas import ListRead, MapCreate, MapRead, ModelRead
from service.api.deps import MapDep, ResourcesDep, SessionDep
from service.auth import AuthorizedDep, require_admin

router = APIRouter(prefix="/maps", tags=["maps"])


def map_read(info: MapInfo) -> MapRead:
    """The API view of a map."""
    model = info.embedding_model
    return MapRead(
        id=info.id,
        name=info.name,
        description=info.description,
        visual_threshold=info.visual_threshold,
        max_travel_distance=info.max_travel_distance,
        embedding_model=ModelRead(name=model.name, version=model.version, dim=model.dim) if model else None,
        applied_sessions=info.applied_sessions,
        created_at=info.created_at,
    )


@router.post("", operation_id="create_map", status_code=status.HTTP_201_CREATED, dependencies=[Depends(require_admin)])
def create_map(body: MapCreate, db: SessionDep, resources: ResourcesDep) -> MapRead:
    """Create a map; it uses the service's embedding model and, unless given, its default γ; its retention
    policy is the service's default (``/maps/{map}/retention`` changes it).

    ``max_travel_distance`` is the default gate of the map's sessions; a session's own value wins.
    """
    model = resources.ingestor.register_model(db)
    info = maps.add_map(
        db,
        name=body.name,
        description=body.description,
        visual_threshold=body.visual_threshold or resources.ingestor.default_visual_threshold,
        embedding_model_id=model.id,
        max_travel_distance=body.max_travel_distance,
        retention_sessions=resources.ingestor.default_retention_sessions,
    )
    return map_read(info)


@router.get("", operation_id="list_maps")
def list_maps(db: SessionDep, key: AuthorizedDep) -> ListRead[MapRead]:
    """Every map the caller may read: all of them, or the one map its key is scoped to."""
    data = [map_read(m) for m in maps.list_maps(db) if key is None or key.map_id in (None, m.id)]
    return ListRead(data=data, count=len(data))


@router.get("/{map_name}", operation_id="get_map")
def get_map(map_info: MapDep) -> MapRead:
    """One map."""
    return map_read(map_info)

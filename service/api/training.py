"""``/maps/{map}/training``: train the map its own embedding model in the background, and watch it."""

from __future__ import annotations

from fastapi import APIRouter, Depends, status

from graph_store import labels, queries
from graph_store.errors import NotFoundError
from react_sg_client.schemas import TrainingCreate, TrainingRead
from service.api.deps import MapDep, ResourcesDep, SessionDep
from service.auth import require_admin
from service.training import TrainingJob

router = APIRouter(prefix="/maps/{map_name}/training", tags=["training"])


def training_read(job: TrainingJob) -> TrainingRead:
    """The API view of a job."""
    return TrainingRead(
        state=job.state,
        progress=job.progress,
        groups=job.groups,
        started_at=job.started_at,
        finished_at=job.finished_at,
        model_version=job.model_version,
        visual_threshold=job.visual_threshold,
        error=job.error,
    )


@router.post(
    "",
    operation_id="start_training",
    status_code=status.HTTP_202_ACCEPTED,
    dependencies=[Depends(require_admin)],
)
def start_training(body: TrainingCreate, map_info: MapDep, db: SessionDep, resources: ResourcesDep) -> TrainingRead:
    """Train on identity groups (default: confirmed label groups, else the map's clusters); 409 while one runs."""
    groups = body.groups
    if groups is None:
        # What a person confirmed in the viewer's labelling comes first; the map's own clusters otherwise.
        confirmed = [list(g.object_ids) for g in labels.list_label_groups(db, map_id=map_info.id).groups]
        clusters = [list(c.member_ids) for c in queries.list_clusters(db, map_id=map_info.id) if c.member_ids]
        groups = confirmed if len(confirmed) >= 2 else clusters
    foreign = queries.list_objects_not_in_map(db, map_id=map_info.id, object_ids=(o for g in groups for o in g))
    if foreign:
        # Training reads the groups' images: another map's objects would leak its images into this map's model.
        raise NotFoundError(f"groups: object {foreign[0]} is not an object of map {map_info.name!r}")
    options = {
        "epochs": body.epochs,
        "input_size": body.input_size,
        "embedding_dim": body.embedding_dim,
        "seed": body.seed,
        "val_fraction": body.val_fraction,
    }
    job = resources.training.start(
        map_info.id, groups, options, objective=body.objective, visual_threshold=body.visual_threshold
    )
    return training_read(job)


@router.get("", operation_id="get_training")
def get_training(map_info: MapDep, resources: ResourcesDep) -> TrainingRead:
    """The map's latest training job (404 when it never had one)."""
    job = resources.training.status(map_info.id)
    if job is None:
        raise NotFoundError(f"map {map_info.name!r} has no training job")
    return training_read(job)

"""``/maps/{map}/labels``: identity labelling, the paper's manual grouping step made a stream of one-key answers.

The viewer asks for proposals (same-class pairs the current embeddings put within a loose γ), a person answers
same / different, and the confirmed groups come back for the map's model training to read.
"""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query, status

from graph_store import labels, queries
from graph_store.labels import LabelInfo
from react_sg_client.schemas import (
    LabelCreate,
    LabelGroupRead,
    LabelGroupsRead,
    LabelProposalRead,
    LabelProposalsRead,
    LabelRead,
    ListRead,
)
from service.api.deps import MapDep, SessionDep
from service.auth import AuthorizedDep
from service.where import object_read

router = APIRouter(prefix="/maps/{map_name}/labels", tags=["labels"])

# Views shown per object of a proposed pair: enough to judge a look-alike from several sides, few enough to load fast.
PROPOSAL_VIEWS = 4


def label_read(info: LabelInfo) -> LabelRead:
    """The API view of a stored answer."""
    return LabelRead(
        id=info.id,
        object_a_id=info.object_a_id,
        object_b_id=info.object_b_id,
        same=info.same,
        visual_distance=info.visual_distance,
        labelled_by=info.labelled_by,
        created_at=info.created_at,
        updated_at=info.updated_at,
    )


@router.get("/proposals", operation_id="list_label_proposals")
def list_label_proposals(
    map_info: MapDep,
    db: SessionDep,
    factor: Annotated[float, Query(gt=0, le=10, description="loose γ = this × the map's γ")] = 1.5,
    limit: Annotated[int, Query(ge=1, le=100)] = 5,
) -> LabelProposalsRead:
    """Pairs of same-class objects whose embeddings are within the loose γ and whose verdict no answer implies."""
    max_distance = factor * map_info.visual_threshold
    found = labels.list_label_proposals(db, map_id=map_info.id, max_distance=max_distance, limit=limit)
    data = [
        LabelProposalRead(
            object_a=object_read(queries.get_object(db, object_id=p.object_a_id)),
            object_b=object_read(queries.get_object(db, object_id=p.object_b_id)),
            visual_distance=p.visual_distance,
            views_a=queries.list_object_views(db, object_id=p.object_a_id, limit=PROPOSAL_VIEWS),
            views_b=queries.list_object_views(db, object_id=p.object_b_id, limit=PROPOSAL_VIEWS),
        )
        for p in found
    ]
    return LabelProposalsRead(data=data, count=len(data), max_distance=max_distance)


@router.post("", operation_id="add_label", status_code=status.HTTP_201_CREATED)
def add_label(body: LabelCreate, map_info: MapDep, db: SessionDep, key: AuthorizedDep) -> LabelRead:
    """Answer whether two objects of the map are the same kind; answering a pair again replaces the answer."""
    stored = labels.add_label(
        db,
        map_id=map_info.id,
        object_a_id=body.object_a_id,
        object_b_id=body.object_b_id,
        same=body.same,
        labelled_by=None if key is None else key.name,
    )
    return label_read(stored)


@router.get("", operation_id="list_labels")
def list_labels(map_info: MapDep, db: SessionDep) -> ListRead[LabelRead]:
    """Every answer given on the map, oldest first."""
    data = [label_read(label) for label in labels.list_labels(db, map_id=map_info.id)]
    return ListRead(data=data, count=len(data))


@router.get("/groups", operation_id="list_label_groups")
def list_label_groups(map_info: MapDep, db: SessionDep) -> LabelGroupsRead:
    """Confirmed groups: connected components of "same" answers, plus labelled objects that stand alone."""
    found = labels.list_label_groups(db, map_id=map_info.id)
    data = [LabelGroupRead(semantic_label=g.semantic_label, object_ids=list(g.object_ids)) for g in found.groups]
    return LabelGroupsRead(
        data=data,
        count=len(data),
        labels=len(labels.list_labels(db, map_id=map_info.id)),
        conflicts=[(a, b) for a, b in found.conflicts],
    )

"""Attributes added outside a change set: a planner or a person attaching a value or a vector to an object."""

from __future__ import annotations

import uuid
from typing import Any

import numpy as np
from sqlalchemy.orm import Session

from graph_store.errors import InvalidDataError, NotFoundError
from graph_store.models import Attribute, Cluster, MapObjectRow, Provenance
from graph_store.records import AttributeInfo
from graph_store.vectors import as_vector, ensure_hnsw_indexes


def add_attribute(
    session: Session,
    *,
    map_id: uuid.UUID,
    key: str,
    value: Any = None,
    vector: Any = None,
    object_id: uuid.UUID | None = None,
    cluster_id: uuid.UUID | None = None,
    source_session_id: uuid.UUID | None = None,
    provenance: Provenance = Provenance.MEASURED,
) -> AttributeInfo:
    """Attach an attribute to one object or one cluster of ``map_id``; returns it as stored."""
    if (object_id is None) == (cluster_id is None):
        raise InvalidDataError(f"attribute {key!r} needs exactly one owner (object or cluster)")
    owner = session.get(MapObjectRow, object_id) if object_id else session.get(Cluster, cluster_id)
    if owner is None or owner.map_id != map_id:
        raise NotFoundError(f"{'object' if object_id else 'cluster'} {object_id or cluster_id} is not in map {map_id}")
    if value is None and vector is None:
        raise InvalidDataError(f"attribute {key!r} has neither a value nor a vector")
    array = None if vector is None else as_vector(vector)
    if array is not None:
        if array.size == 0 or not np.all(np.isfinite(array)):
            raise InvalidDataError(f"attribute {key!r} vector must be non-empty and finite")
        ensure_hnsw_indexes(session, dim=int(array.shape[0]), tables=("attribute",))
    row = Attribute(
        map_id=map_id,
        object_id=object_id,
        cluster_id=cluster_id,
        key=key,
        value=value,
        vector=array,
        vector_dim=None if array is None else int(array.shape[0]),
        provenance=provenance,
        source_session_id=source_session_id,
    )
    session.add(row)
    session.flush()
    session.refresh(row)
    return AttributeInfo(
        id=row.id,
        key=row.key,
        value=row.value,
        vector=array,
        provenance=row.provenance,
        source_session_id=row.source_session_id,
        object_id=row.object_id,
        cluster_id=row.cluster_id,
        created_at=row.created_at,
    )

"""Switching a map to another embedding model: every stored vector of the map recomputed, in one transaction.

The new model's view embeddings are computed beforehand, outside any transaction (that is the slow part); the
switch then writes them and derives everything else from them — observation medians, object embeddings from
each object's latest sighting, cluster means — so the map never mixes vectors of two models.
"""

from __future__ import annotations

import uuid
from collections import defaultdict
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from sqlalchemy import select, update
from sqlalchemy.orm import Session

from graph_store.errors import InvalidDataError, NotFoundError
from graph_store.maps import lock_map
from graph_store.models import (
    Cluster,
    EmbeddingModel,
    Frame,
    Map,
    MapObjectRow,
    MappingSession,
    Observation,
    PositionHistory,
    View,
)
from graph_store.sessions import set_view_embeddings
from graph_store.vectors import as_stored_view, drop_view_indexes
from matcher import median_embedding, weighted_mean_embedding


@dataclass(frozen=True)
class StoredView:
    """One stored view of a map, with what is needed to fetch its pixels."""

    view_id: int
    session_id: uuid.UUID
    object_id: uuid.UUID | None
    frame_external_id: str
    mask_box: tuple[int, int, int, int]
    mask: bytes


def list_map_views(session: Session, *, map_id: uuid.UUID) -> list[StoredView]:
    """Every stored view of the map's sessions, frame by frame (so each frame decodes once)."""
    rows = session.execute(
        select(View.id, Observation.session_id, Observation.object_id, Frame.external_id, View.mask_box, View.mask)
        .join(Observation, Observation.id == View.observation_id)
        .join(MappingSession, MappingSession.id == Observation.session_id)
        .join(Frame, Frame.id == View.frame_id)
        .where(MappingSession.map_id == map_id)
        .order_by(Observation.session_id, Frame.external_id, View.id)
    )
    return [
        StoredView(view_id=v, session_id=s, object_id=o, frame_external_id=f, mask_box=(b[0], b[1], b[2], b[3]), mask=m)
        for v, s, o, f, b, m in rows
    ]


def switch_map_model(
    session: Session,
    *,
    map_id: uuid.UUID,
    model_id: int,
    visual_threshold: float,
    view_embeddings: Mapping[int, Any],
) -> None:
    """Make ``model_id`` the map's model: write its view embeddings and derive every other vector from them."""
    lock_map(session, map_id=map_id)
    map_row = session.get(Map, map_id)
    if map_row is None:
        raise NotFoundError(f"map {map_id} does not exist")
    if session.get(EmbeddingModel, model_id) is None:
        raise NotFoundError(f"embedding model {model_id} does not exist")
    stored = {v.view_id for v in list_map_views(session, map_id=map_id)}
    missing = stored - set(view_embeddings)
    if missing:
        raise InvalidDataError(f"{len(missing)} views of map {map_id} have no embedding by the new model")
    set_view_embeddings(session, model_id=model_id, embeddings=view_embeddings)

    per_observation: dict[int, list[np.ndarray[Any, Any]]] = defaultdict(list)
    for observation_id, view_id in session.execute(
        select(View.observation_id, View.id)
        .join(Observation, Observation.id == View.observation_id)
        .join(MappingSession, MappingSession.id == Observation.session_id)
        .where(MappingSession.map_id == map_id)
    ):
        # As stored (half precision), so that the median equals the one a later re-run takes of the stored views.
        per_observation[observation_id].append(as_stored_view(view_embeddings[view_id]))
    medians = {o: median_embedding(np.stack(v)).astype(np.float32) for o, v in per_observation.items()}
    for observation_id, vector in medians.items():
        session.execute(
            update(Observation)
            .where(Observation.id == observation_id)
            .values(embedding=vector, embedding_dim=int(vector.shape[0]))
        )

    # An object's embedding is its latest sighting's node embedding.
    latest = session.execute(
        select(PositionHistory.object_id, PositionHistory.observation_id)
        .join(MapObjectRow, MapObjectRow.id == PositionHistory.object_id)
        .where(MapObjectRow.map_id == map_id, PositionHistory.observation_id.is_not(None))
        .order_by(PositionHistory.object_id, PositionHistory.sequence.desc())
    )
    # Vectors are written with UPDATE statements: the ORM's change detection compares old and new values with
    # ==, which NumPy arrays of different dimensions cannot answer.
    seen: set[uuid.UUID] = set()
    by_cluster: dict[uuid.UUID, list[tuple[np.ndarray[Any, Any], int]]] = defaultdict(list)
    members_of = select(MapObjectRow.id, MapObjectRow.cluster_id, MapObjectRow.view_count).where(
        MapObjectRow.map_id == map_id
    )
    objects = {object_id: (cluster_id, count) for object_id, cluster_id, count in session.execute(members_of)}
    for object_id, sighting in latest:
        if object_id in seen or sighting is None or sighting not in medians:
            continue
        seen.add(object_id)
        (cluster_id, view_count), vector = objects[object_id], medians[sighting]
        session.execute(
            update(MapObjectRow)
            .where(MapObjectRow.id == object_id)
            .values(embedding=vector, embedding_dim=int(vector.shape[0]))
        )
        by_cluster[cluster_id].append((vector, max(view_count, 1)))
    for cluster_id in session.scalars(select(Cluster.id).where(Cluster.map_id == map_id)).all():
        members = by_cluster.get(cluster_id)
        mean = None
        if members:
            weights = np.array([w for _, w in members])
            mean = weighted_mean_embedding(np.stack([m for m, _ in members]), weights).astype(np.float32)
        session.execute(
            update(Cluster)
            .where(Cluster.id == cluster_id)
            .values(embedding=mean, embedding_dim=None if mean is None else int(mean.shape[0]))
        )
    map_row.embedding_model_id = model_id
    map_row.visual_threshold = visual_threshold
    session.flush()
    # The map's views all have the new model's dimension now: the indexes of other dimensions index nothing.
    # Last, because dropping an index locks the view table against readers until the transaction ends.
    new_dim = session.scalars(select(EmbeddingModel.dim).where(EmbeddingModel.id == model_id)).one()
    drop_view_indexes(session, map_id=map_id, keep_dim=new_dim)

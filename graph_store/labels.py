"""Identity labels: people's same / different answers on object pairs, and the groups they confirm.

The paper trains its embedding model on the first visit's objects grouped by hand. Here a person answers pairs
the current embeddings find close (within a loose γ); "same" answers join objects into groups (connected
components), "different" answers keep groups apart, and every labelled object without a "same" answer is a
group of its own. Those groups are what the map's model trains on. Keyword-only functions; they may flush, the
caller commits.
"""

from __future__ import annotations

import uuid
from collections.abc import Iterable
from dataclasses import dataclass
from datetime import datetime
from typing import Any

import numpy as np
from sqlalchemy import func, select
from sqlalchemy.dialects.postgresql import insert
from sqlalchemy.orm import Session

from graph_store.errors import InvalidDataError, NotFoundError
from graph_store.models import IdentityLabel, MapObjectRow
from graph_store.vectors import as_vector

# Rows of the distance matrix computed at once: bounds memory at BLOCK × (objects of one class) floats.
BLOCK = 1024


@dataclass(frozen=True)
class LabelInfo:
    """One stored answer; ``object_a_id < object_b_id``."""

    id: int
    map_id: uuid.UUID
    object_a_id: uuid.UUID
    object_b_id: uuid.UUID
    same: bool
    visual_distance: float | None
    labelled_by: str | None
    created_at: datetime
    updated_at: datetime


@dataclass(frozen=True)
class LabelProposal:
    """A pair worth asking about: same class, embeddings close, and no answer implies the verdict yet."""

    object_a_id: uuid.UUID
    object_b_id: uuid.UUID
    semantic_label: str
    visual_distance: float


@dataclass(frozen=True)
class LabelGroup:
    """Objects confirmed to be the same kind (or one object confirmed to stand alone)."""

    semantic_label: str
    object_ids: tuple[uuid.UUID, ...]


@dataclass(frozen=True)
class LabelGroups:
    """The confirmed groups of a map, and the "different" answers that contradict them."""

    groups: tuple[LabelGroup, ...]
    # Pairs answered "different" whose objects "same" answers put in one group: a person should look again.
    conflicts: tuple[tuple[uuid.UUID, uuid.UUID], ...]


def _label_info(row: IdentityLabel) -> LabelInfo:
    return LabelInfo(
        id=row.id,
        map_id=row.map_id,
        object_a_id=row.object_a_id,
        object_b_id=row.object_b_id,
        same=row.same,
        visual_distance=row.visual_distance,
        labelled_by=row.labelled_by,
        created_at=row.created_at,
        updated_at=row.updated_at,
    )


def _distance(a: MapObjectRow, b: MapObjectRow) -> float | None:
    if a.embedding is None or b.embedding is None or a.embedding_dim != b.embedding_dim:
        return None
    return float(np.linalg.norm(as_vector(a.embedding) - as_vector(b.embedding)))


def add_label(
    session: Session,
    *,
    map_id: uuid.UUID,
    object_a_id: uuid.UUID,
    object_b_id: uuid.UUID,
    same: bool,
    labelled_by: str | None = None,
) -> LabelInfo:
    """Store (or replace) the answer on a pair of objects of one map and one class; returns the stored row."""
    if object_a_id == object_b_id:
        raise InvalidDataError(f"a label needs two different objects, got {object_a_id} twice")
    query = select(MapObjectRow).where(MapObjectRow.id.in_([object_a_id, object_b_id]))
    found = {o.id: o for o in session.scalars(query)}
    for object_id in (object_a_id, object_b_id):
        if object_id not in found or found[object_id].map_id != map_id:
            raise NotFoundError(f"object {object_id} is not an object of map {map_id}")
    a, b = sorted((found[object_a_id], found[object_b_id]), key=lambda o: o.id)
    if a.semantic_label != b.semantic_label:
        # Groups feed class-gated matching: a group spanning classes could never be used.
        raise InvalidDataError(
            f"objects {a.id} ({a.semantic_label!r}) and {b.id} ({b.semantic_label!r}) are of different classes"
        )
    values = {
        "map_id": map_id,
        "object_a_id": a.id,
        "object_b_id": b.id,
        "same": same,
        "visual_distance": _distance(a, b),
        "labelled_by": labelled_by,
    }
    statement = (
        insert(IdentityLabel)
        .values(**values)
        .on_conflict_do_update(
            index_elements=[IdentityLabel.object_a_id, IdentityLabel.object_b_id],
            set_={
                "same": same,
                "visual_distance": values["visual_distance"],
                "labelled_by": labelled_by,
                "updated_at": func.now(),
            },
        )
        .returning(IdentityLabel)
    )
    row = session.scalars(statement, execution_options={"populate_existing": True}).one()
    return _label_info(row)


def list_labels(session: Session, *, map_id: uuid.UUID) -> list[LabelInfo]:
    """Every answer of a map, oldest first."""
    rows = session.scalars(select(IdentityLabel).where(IdentityLabel.map_id == map_id).order_by(IdentityLabel.id))
    return [_label_info(r) for r in rows]


class _Components:
    """Union-find over object ids: the groups "same" answers make."""

    def __init__(self) -> None:
        self._parent: dict[uuid.UUID, uuid.UUID] = {}

    def find(self, item: uuid.UUID) -> uuid.UUID:
        parent = self._parent.setdefault(item, item)
        if parent != item:
            parent = self._parent[item] = self.find(parent)
        return parent

    def union(self, a: uuid.UUID, b: uuid.UUID) -> None:
        ra, rb = self.find(a), self.find(b)
        if ra != rb:
            # The smaller id becomes the root, so components do not depend on the answers' order.
            self._parent[max(ra, rb)] = min(ra, rb)


def _components(labels: Iterable[LabelInfo]) -> tuple[_Components, list[LabelInfo]]:
    """Components of the "same" answers, and the "different" answers."""
    components, different = _Components(), []
    for label in labels:
        components.find(label.object_a_id)
        components.find(label.object_b_id)
        if label.same:
            components.union(label.object_a_id, label.object_b_id)
        else:
            different.append(label)
    return components, different


def list_label_proposals(
    session: Session, *, map_id: uuid.UUID, max_distance: float, limit: int = 10
) -> list[LabelProposal]:
    """Same-class pairs with embedding distance ≤ ``max_distance`` whose verdict no answer implies; closest first.

    A pair is implied when "same" answers already join both objects, or when a "different" answer separates
    their groups; so each answer can retire many pairs, and confirming a group of n objects takes n − 1 answers.
    """
    if max_distance <= 0 or limit <= 0:
        return []
    components, different = _components(list_labels(session, map_id=map_id))
    rows = session.execute(
        select(MapObjectRow.id, MapObjectRow.semantic_label, MapObjectRow.embedding_dim, MapObjectRow.embedding)
        .where(MapObjectRow.map_id == map_id, MapObjectRow.embedding.is_not(None))
        .order_by(MapObjectRow.id)
    ).all()
    by_kind: dict[tuple[str, int], list[tuple[uuid.UUID, Any]]] = {}
    for object_id, label, dim, embedding in rows:
        by_kind.setdefault((label, int(dim)), []).append((object_id, embedding))
    apart = [(components.find(d.object_a_id), components.find(d.object_b_id)) for d in different]
    roots = sorted({components.find(r[0]) for r in rows} | {root for pair in apart for root in pair})
    root_index = {root: i for i, root in enumerate(roots)}
    separated = np.array(sorted({_pair_key(root_index[a], root_index[b], len(roots)) for a, b in apart}), np.int64)
    found: list[tuple[float, uuid.UUID, uuid.UUID, str]] = []
    for (label, _), members in sorted(by_kind.items()):
        ids = [m[0] for m in members]
        groups = np.array([root_index[components.find(i)] for i in ids], dtype=np.int64)
        vectors = np.stack([as_vector(m[1]) for m in members]).astype(np.float64)
        for i, j, distance in _close_pairs(vectors, groups, separated, len(roots), max_distance, limit):
            found.append((distance, ids[i], ids[j], label))
    found.sort(key=lambda f: (f[0], f[1], f[2]))
    return [
        LabelProposal(object_a_id=a, object_b_id=b, semantic_label=label, visual_distance=distance)
        for distance, a, b, label in found[:limit]
    ]


def _pair_key(i: Any, j: Any, count: int) -> Any:
    """One integer per unordered pair of component indexes (works on ints and on arrays)."""
    return np.minimum(i, j) * count + np.maximum(i, j)


def _close_pairs(
    vectors: np.ndarray[Any, Any],
    groups: np.ndarray[Any, Any],
    separated: np.ndarray[Any, Any],
    group_count: int,
    max_distance: float,
    limit: int,
) -> list[tuple[int, int, float]]:
    """``(i, j, distance)`` with i < j over (n, d) ``vectors``: close, in different groups, not separated.

    At most ``limit`` pairs per block of rows are kept, which is enough for the ``limit`` closest overall.
    """
    n = len(vectors)
    squared = np.einsum("ij,ij->i", vectors, vectors)
    kept: list[tuple[int, int, float]] = []
    for start in range(0, n, BLOCK):
        block = vectors[start : start + BLOCK]
        rows = np.arange(start, start + len(block))
        distances = np.sqrt(np.maximum(squared[rows, None] + squared[None, :] - 2.0 * block @ vectors.T, 0.0))
        ok = (np.arange(n)[None, :] > rows[:, None]) & (distances <= max_distance)
        ok &= groups[rows, None] != groups[None, :]
        i, j = np.nonzero(ok)
        i += start
        if separated.size and i.size:
            keep = ~np.isin(_pair_key(groups[i], groups[j], group_count), separated)
            i, j = i[keep], j[keep]
        values = distances[i - start, j]
        order = np.lexsort((j, i, values))[:limit]
        kept += [(int(i[k]), int(j[k]), float(values[k])) for k in order]
    return kept


def list_label_groups(session: Session, *, map_id: uuid.UUID) -> LabelGroups:
    """The confirmed groups of a map's labelled objects (largest first within a class), and the conflicts."""
    labels = list_labels(session, map_id=map_id)
    components, different = _components(labels)
    involved = sorted({i for label in labels for i in (label.object_a_id, label.object_b_id)})
    classes: dict[uuid.UUID, str] = {
        object_id: label
        for object_id, label in session.execute(
            select(MapObjectRow.id, MapObjectRow.semantic_label).where(MapObjectRow.id.in_(involved))
        )
    }
    members: dict[uuid.UUID, list[uuid.UUID]] = {}
    for object_id in involved:
        members.setdefault(components.find(object_id), []).append(object_id)
    groups = sorted(
        (LabelGroup(semantic_label=classes[ids[0]], object_ids=tuple(ids)) for ids in members.values()),
        key=lambda g: (g.semantic_label, -len(g.object_ids), g.object_ids[0]),
    )
    find = components.find
    conflicts = tuple((d.object_a_id, d.object_b_id) for d in different if find(d.object_a_id) == find(d.object_b_id))
    return LabelGroups(groups=tuple(groups), conflicts=conflicts)

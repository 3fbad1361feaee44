"""Input checks and canonical ordering shared by clustering, matching and the greedy baseline.

Everything the matcher is given passes through here once: shapes, finiteness, one embedding dimension, unique
ids. Errors name the offending field the way a caller wrote it (``observations[3].embedding``), with the id.
The prepared forms sort observations, objects and clusters by id, which is what makes every later step
independent of input order.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from matcher.errors import InvalidInputError
from matcher.geometry import EXTENT_COLUMNS, extent_row
from matcher.types import BoundingBox, FloatArray, MapCluster, MapObject, MapState, Observation

IntArray = NDArray[np.intp]


@dataclass(frozen=True)
class PreparedObservations:
    """One session's observations, validated and sorted by id.

    ``positions`` (n, 3); ``embeddings`` (e, d) stacks the e observations that have one, class by class
    (each class a contiguous block), and ``embedding_row`` (n,) points into it (-1: no embedding).
    ``by_class`` maps each class (sorted) to its observation indices (ascending). ``dim`` is d, or None when
    no observation has an embedding. ``extents`` (n, 6) holds each bounding box's side lengths, then its
    oriented sides (``matcher.geometry``: NaN where unknown, a whole NaN row without a box); None when no
    observation has a box. ``views`` holds each observation's view embeddings
    (k, d), None for those without; None when no observation has any.
    """

    observations: tuple[Observation, ...]
    positions: FloatArray
    embeddings: FloatArray
    embedding_row: IntArray
    view_counts: NDArray[np.int64]
    by_class: dict[str, list[int]]
    dim: int | None
    dim_source: str = ""
    extents: FloatArray | None = None
    views: tuple[FloatArray | None, ...] | None = None


@dataclass(frozen=True)
class PreparedMap:
    """The map state, validated and sorted by id.

    ``positions`` (m, 3) of the objects; ``object_cluster`` (m,) indexes ``clusters``; ``cluster_embeddings``
    (c, d) stacks the clusters that have one and ``cluster_row`` (len(clusters),) points into it (-1: none).
    ``objects_by_class`` maps each class to its object indices (ascending). ``extents`` (m, 6) are the
    objects' bounding-box sides and oriented sides, as for observations; None when no object has a box.
    """

    objects: tuple[MapObject, ...]
    clusters: tuple[MapCluster, ...]
    positions: FloatArray
    object_cluster: IntArray
    cluster_embeddings: FloatArray
    cluster_row: IntArray
    objects_by_class: dict[str, list[int]]
    clusters_by_class: dict[str, list[int]]
    dim: int | None
    extents: FloatArray | None = None


def _vector(value: object, field: str, ident: str, length: int | None, *, finite: bool = True) -> FloatArray:
    """``value`` as a float vector of the given length (any length when None), finite unless told not to."""
    if type(value) is np.ndarray and value.dtype == np.float64:
        vec: FloatArray = value  # the common case, and this runs once per node: skip the conversion
    else:
        try:
            vec = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise InvalidInputError(f"{field} (id {ident!r}) is not numeric: {exc}") from None
    if vec.ndim != 1 or (length is not None and vec.shape[0] != length) or vec.shape[0] == 0:
        want = f"({length},)" if length is not None else "(d,) with d >= 1"
        raise InvalidInputError(f"{field} (id {ident!r}) must have shape {want}, got {vec.shape}")
    if finite and not np.isfinite(vec).all():
        raise InvalidInputError(f"{field} (id {ident!r}) contains NaN or inf: {vec.tolist()[:6]}")
    return vec


def _require_finite(rows: FloatArray, field_of: Callable[[int], tuple[str, str]]) -> None:
    """Raise naming the first row of ``rows`` (n, k) that is not finite; ``field_of(row)`` is (field, id)."""
    # One vectorised test for the whole stack: per-vector checks cost more than the matching itself.
    bad = ~np.isfinite(rows).all(axis=1)
    if bad.any():
        k = int(np.argmax(bad))
        field, ident = field_of(k)
        raise InvalidInputError(f"{field} (id {ident!r}) contains NaN or inf: {rows[k].tolist()[:6]}")


def _view_count(value: object, field: str, ident: str) -> int:
    if type(value) is int and value >= 1:
        return value
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
        raise InvalidInputError(f"{field} (id {ident!r}) must be an integer >= 1, got {value!r}")
    return int(value)


def _check_dim(vec: FloatArray, field: str, ident: str, dim: int | None, source: str) -> int:
    if dim is not None and vec.shape[0] != dim:
        raise InvalidInputError(f"{field} (id {ident!r}) has dimension {vec.shape[0]}, expected {dim} like {source}")
    return int(vec.shape[0])


def _oriented(value: object, field: str, ident: str) -> FloatArray:
    """An oriented box's sides (3,), validated: finite, > 0."""
    sides = _vector(value, field, ident, 3)
    if np.any(sides <= 0):
        raise InvalidInputError(f"{field} (id {ident!r}) must be > 0, got {sides.tolist()}")
    return sides


def _extent_of(obs: Observation, k: int) -> FloatArray | None:
    """The side lengths and oriented sides (6,) of ``obs.bbox`` (``extent_row``), validated; None without a box."""
    box = obs.bbox
    if box is None:
        return None
    if not isinstance(box, BoundingBox):
        raise InvalidInputError(f"observations[{k}].bbox (id {obs.id!r}) must be a BoundingBox, got {box!r}")
    low = _vector(box.min, f"observations[{k}].bbox.min", obs.id, 3)
    high = _vector(box.max, f"observations[{k}].bbox.max", obs.id, 3)
    if np.any(high < low):
        raise InvalidInputError(
            f"observations[{k}].bbox (id {obs.id!r}): min {low.tolist()} exceeds max {high.tolist()}"
        )
    oriented = None
    if box.oriented_size is not None:
        oriented = _oriented(box.oriented_size, f"observations[{k}].bbox.oriented_size", obs.id)
    return extent_row(high - low, oriented)


def _views_of(obs: Observation, k: int) -> FloatArray | None:
    """``obs.view_embeddings`` as a finite (v >= 1, d) array matching the node embedding's d; None without."""
    if obs.view_embeddings is None:
        return None
    field = f"observations[{k}].view_embeddings"
    try:
        stack = np.asarray(obs.view_embeddings, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InvalidInputError(f"{field} (id {obs.id!r}) is not numeric: {exc}") from None
    d = None if obs.embedding is None else np.shape(obs.embedding)[-1]
    if stack.ndim != 2 or stack.shape[0] == 0 or (d is not None and stack.shape[1] != d):
        want = f"(v >= 1, {d})" if d is not None else "(v >= 1, d)"
        raise InvalidInputError(f"{field} (id {obs.id!r}) must have shape {want}, got {stack.shape}")
    if not np.isfinite(stack).all():
        raise InvalidInputError(f"{field} (id {obs.id!r}) contains NaN or inf")
    return stack


def prepare_observations(observations: Sequence[Observation]) -> PreparedObservations:
    """Validate one session's observations and sort them by id."""
    seen: dict[str, int] = {}
    positions: list[FloatArray] = []
    vectors: list[FloatArray | None] = []
    extents: list[FloatArray | None] = []
    views: list[FloatArray | None] = []
    dim: int | None = None
    dim_source = ""
    for k, obs in enumerate(observations):
        if not isinstance(obs, Observation):
            raise InvalidInputError(f"observations[{k}] must be an Observation, got {type(obs).__name__}")
        if not isinstance(obs.id, str) or not obs.id:
            raise InvalidInputError(f"observations[{k}].id must be a non-empty string, got {obs.id!r}")
        if obs.id in seen:
            raise InvalidInputError(f"observations[{k}].id {obs.id!r} repeats observations[{seen[obs.id]}]")
        seen[obs.id] = k
        if not isinstance(obs.semantic_label, str) or not obs.semantic_label:
            raise InvalidInputError(
                f"observations[{k}].semantic_label (id {obs.id!r}) must be a non-empty string, "
                f"got {obs.semantic_label!r}"
            )
        positions.append(_vector(obs.position, f"observations[{k}].position", obs.id, 3, finite=False))
        _view_count(obs.view_count, f"observations[{k}].view_count", obs.id)
        extents.append(_extent_of(obs, k))
        views.append(_views_of(obs, k))
        if obs.embedding is None:
            vectors.append(None)
            continue
        vec = _vector(obs.embedding, f"observations[{k}].embedding", obs.id, None, finite=False)
        dim = _check_dim(vec, f"observations[{k}].embedding", obs.id, dim, dim_source)
        dim_source = dim_source or f"observations[{k}].embedding"
        vectors.append(vec)

    order = sorted(range(len(observations)), key=lambda k: observations[k].id)
    ordered = tuple(observations[k] for k in order)
    embedding_row = np.full(len(order), -1, dtype=np.intp)
    stacked: list[FloatArray] = []
    stacked_fields: list[tuple[str, str]] = []
    by_class: dict[str, list[int]] = {}
    for new_index, observation in enumerate(ordered):
        by_class.setdefault(observation.semantic_label, []).append(new_index)
    by_class = dict(sorted(by_class.items()))
    # Stacked class by class, so each class's embeddings are one contiguous slice that clustering can use
    # without another copy (at 10,000 x 1,280 a copy is 100 MB).
    for indices in by_class.values():
        for new_index in indices:
            k = order[new_index]
            maybe = vectors[k]
            if maybe is not None:
                embedding_row[new_index] = len(stacked)
                stacked.append(maybe)
                stacked_fields.append((f"observations[{k}].embedding", observations[k].id))
    position_rows = np.array([positions[k] for k in order], dtype=np.float64).reshape(-1, 3)
    _require_finite(position_rows, lambda r: (f"observations[{order[r]}].position", ordered[r].id))
    embeddings = np.array(stacked, dtype=np.float64).reshape(len(stacked), dim or 0)
    _require_finite(embeddings, stacked_fields.__getitem__)
    return PreparedObservations(
        observations=ordered,
        positions=position_rows,
        embeddings=embeddings,
        embedding_row=embedding_row,
        view_counts=np.array([ordered[i].view_count for i in range(len(order))], dtype=np.int64),
        by_class=by_class,
        dim=dim,
        dim_source=dim_source,
        extents=_stack_extents([extents[k] for k in order]),
        views=None if all(v is None for v in views) else tuple(views[k] for k in order),
    )


def _stack_extents(extents: Sequence[FloatArray | None]) -> FloatArray | None:
    """(n, 6) extent rows with NaN rows for unknown ones; None when none is known (the cue has nothing)."""
    if all(e is None for e in extents):
        return None
    nan = np.full(EXTENT_COLUMNS, np.nan)
    return np.array([nan if e is None else e for e in extents], dtype=np.float64).reshape(-1, EXTENT_COLUMNS)


def prepare_map(
    map_state: MapState, *, dim: int | None = None, dim_source: str = "", check_object_embeddings: bool = False
) -> PreparedMap:
    """Validate the map state (against the session's embedding dimension when given) and sort it by id.

    Objects' own embeddings are checked for shape; their values only when ``check_object_embeddings``
    (REACT compares cluster embeddings, never these, and checking 10,000 vectors one by one costs more than
    the whole match).
    """
    if not isinstance(map_state, MapState):
        raise InvalidInputError(f"map_state must be a MapState, got {type(map_state).__name__}")
    cluster_index: dict[str, int] = {}
    clusters = sorted(map_state.clusters, key=lambda c: c.id)
    by_input = {id(c): k for k, c in enumerate(map_state.clusters)}
    cluster_vectors: list[FloatArray | None] = []
    for cluster in clusters:
        k = by_input[id(cluster)]
        if cluster.id in cluster_index:
            raise InvalidInputError(f"map_state.clusters[{k}].id {cluster.id!r} is not unique")
        cluster_index[cluster.id] = len(cluster_vectors)
        _view_count(cluster.view_count, f"map_state.clusters[{k}].view_count", cluster.id)
        if cluster.embedding is None:
            cluster_vectors.append(None)
            continue
        field = f"map_state.clusters[{k}].embedding"
        vec = _vector(cluster.embedding, field, cluster.id, None)
        dim = _check_dim(vec, field, cluster.id, dim, dim_source)
        dim_source = dim_source or field
        cluster_vectors.append(vec)

    objects = sorted(map_state.objects, key=lambda o: o.id)
    obj_input = {id(o): k for k, o in enumerate(map_state.objects)}
    seen: set[str] = set()
    positions: list[FloatArray] = []
    object_extents: list[FloatArray | None] = []
    object_cluster = np.empty(len(objects), dtype=np.intp)
    objects_by_class: dict[str, list[int]] = {}
    for i, obj in enumerate(objects):
        k = obj_input[id(obj)]
        if obj.id in seen:
            raise InvalidInputError(f"map_state.objects[{k}].id {obj.id!r} is not unique")
        seen.add(obj.id)
        if obj.cluster_id not in cluster_index:
            raise InvalidInputError(
                f"map_state.objects[{k}].cluster_id {obj.cluster_id!r} (id {obj.id!r}) names no cluster"
            )
        c = cluster_index[obj.cluster_id]
        if clusters[c].semantic_label != obj.semantic_label:
            raise InvalidInputError(
                f"map_state.objects[{k}].semantic_label {obj.semantic_label!r} (id {obj.id!r}) differs from "
                f"its cluster's {clusters[c].semantic_label!r}"
            )
        object_cluster[i] = c
        positions.append(_vector(obj.position, f"map_state.objects[{k}].position", obj.id, 3, finite=False))
        _view_count(obj.view_count, f"map_state.objects[{k}].view_count", obj.id)
        if obj.extent is not None:
            extent = _vector(obj.extent, f"map_state.objects[{k}].extent", obj.id, 3)
            if np.any(extent < 0):
                raise InvalidInputError(
                    f"map_state.objects[{k}].extent (id {obj.id!r}) must be >= 0, got {extent.tolist()}"
                )
            oriented = None
            if obj.oriented_size is not None:
                oriented = _oriented(obj.oriented_size, f"map_state.objects[{k}].oriented_size", obj.id)
            object_extents.append(extent_row(extent, oriented))
        else:
            object_extents.append(None)
        if obj.embedding is not None:
            field = f"map_state.objects[{k}].embedding"
            vec = _vector(obj.embedding, field, obj.id, None, finite=check_object_embeddings)
            dim = _check_dim(vec, field, obj.id, dim, dim_source)
            dim_source = dim_source or field
        objects_by_class.setdefault(obj.semantic_label, []).append(i)

    cluster_row = np.full(len(clusters), -1, dtype=np.intp)
    stacked: list[FloatArray] = []
    clusters_by_class: dict[str, list[int]] = {}
    for c, maybe in enumerate(cluster_vectors):
        if maybe is not None:
            cluster_row[c] = len(stacked)
            stacked.append(maybe)
        clusters_by_class.setdefault(clusters[c].semantic_label, []).append(c)
    position_rows = np.array(positions, dtype=np.float64).reshape(-1, 3)
    _require_finite(
        position_rows, lambda r: (f"map_state.objects[{obj_input[id(objects[r])]}].position", objects[r].id)
    )
    return PreparedMap(
        objects=tuple(objects),
        clusters=tuple(clusters),
        positions=position_rows,
        object_cluster=object_cluster,
        cluster_embeddings=np.array(stacked, dtype=np.float64).reshape(len(stacked), dim or 0),
        cluster_row=cluster_row,
        objects_by_class=dict(sorted(objects_by_class.items())),
        clusters_by_class=dict(sorted(clusters_by_class.items())),
        dim=dim,
        extents=_stack_extents(object_extents),
    )

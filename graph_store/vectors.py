"""pgvector helpers: per-dimension HNSW indexes and nearest-neighbour queries that use them.

Vector columns are dimensionless so that maps with different embedding models share tables. pgvector can only
index a fixed dimension, so each (table, column, dimension) gets a partial expression index
``USING hnsw ((col::vector(d)) vector_l2_ops) WHERE col_dim = d``; queries must use the same cast and predicate
(with the dimension as a literal, so the planner can prove the predicate) to be answered from the index.

The tables that hold a row per view or per observation, the bulk of a map's vectors, index a half-precision
copy instead (``col::halfvec(d)``, ``halfvec_l2_ops``): an HNSW element holds its vector, and at 1,280 float32
dimensions one element filled most of an 8 KB index page. View embeddings are moreover *stored* at half
precision (the column is ``halfvec``, migration 0009): a float32 copy beside the index's half one was most of a
session's bytes. Node embeddings (observations) stay float32: they are medians of the stored (rounded) views,
and what the matcher compares. A search through a half index ranks its candidates again by the distance of the
float32 query to the stored vectors (:func:`nearest_by_half_index`).
"""

from __future__ import annotations

from typing import Any, Literal

import numpy as np
from pgvector.sqlalchemy import HALFVEC
from pgvector.sqlalchemy import Vector as VectorType
from sqlalchemy import ColumnElement, Select, cast, func, literal_column, select, text
from sqlalchemy.orm import Session

from graph_store.models import HNSW_INDEX_PREFIX

Precision = Literal["vector", "halfvec"]

# (table, vector column, dimension column, what the HNSW index holds) of every indexed vector.
INDEXED_VECTORS: tuple[tuple[str, str, str, Precision], ...] = (
    ("view", "embedding", "embedding_dim", "halfvec"),
    ("observation", "embedding", "embedding_dim", "halfvec"),
    ("object", "embedding", "embedding_dim", "vector"),
    ("cluster", "embedding", "embedding_dim", "vector"),
    ("attribute", "vector", "vector_dim", "vector"),
)

# pgvector's HNSW limits: 2,000 dimensions for vector, 4,000 for halfvec.
MAX_INDEXED_DIM: dict[Precision, int] = {"vector": 2000, "halfvec": 4000}

# Candidates a half-precision index search fetches per result asked, before the float32 ranking picks the best.
# Measured on benchmarks/vector_search.py's views (20,000, 5 maps, default ef_search 40), recall@10 against exact
# search was 0.90 with 4 and 0.97 with 10, where the float32 index asked for 10 alone gave 0.78: the graph's
# search, not half precision, loses the neighbours, and more candidates find them.
RERANK_FACTOR = 10


def index_name(table: str, column: str, dim: int) -> str:
    """Name of the HNSW index of ``table.column`` for vectors of dimension ``dim`` (``_half_`` for halfvec)."""
    half = "half_" if _precision(table, column) == "halfvec" else ""
    return f"{HNSW_INDEX_PREFIX}{table}_{column}_{half}{dim}"


def _precision(table: str, column: str) -> Precision:
    return next((p for t, c, _, p in INDEXED_VECTORS if (t, c) == (table, column)), "vector")


def ensure_hnsw_indexes(session: Session, *, dim: int, tables: tuple[str, ...] | None = None) -> list[str]:
    """Create the missing HNSW indexes for dimension ``dim``; returns the names created.

    Checks the catalogue first so that the common case (indexes exist) takes no lock on the tables.
    """
    created = []
    for table, column, dim_column, precision in INDEXED_VECTORS:
        if tables is not None and table not in tables:
            continue
        if not 0 < dim <= MAX_INDEXED_DIM[precision]:
            continue
        name = index_name(table, column, dim)
        exists = session.execute(text("SELECT to_regclass(:name)"), {"name": name}).scalar_one()
        if exists is not None:
            continue
        session.execute(
            text(
                f'CREATE INDEX IF NOT EXISTS {name} ON "{table}" USING hnsw '
                f"(({column}::{precision}({dim})) {precision}_l2_ops) WHERE {dim_column} = {dim}"
            )
        )
        created.append(name)
    return created


# The largest finite half-precision value: a ``halfvec`` cannot hold more (nor infinity).
HALF_MAX = 65504.0


def as_vector(values: Any) -> np.ndarray[Any, np.dtype[np.float32]]:
    """A float32 (d,) array from whatever pgvector or a caller handed us."""
    return np.asarray(values, dtype=np.float32).reshape(-1)


def as_stored_view(values: Any) -> np.ndarray[Any, np.dtype[np.float32]]:
    """``values`` as a view embedding reads back from the store: rounded to half precision, as float32 (d,).

    Whoever derives vectors from view embeddings it holds in memory (node medians on a model switch) rounds them
    first, so that its result equals the one derived from the stored views. Values must be within ``HALF_MAX``.
    """
    return as_vector(values).astype(np.float16).astype(np.float32)


def binary(column: Any) -> ColumnElement[Any]:
    """``column`` (a pgvector ``vector`` or ``halfvec``) in pgvector's binary form, for :func:`from_binary`.

    Reading a vector as text and parsing it costs about ten times more than this (1,000 × 1,280-d: 0.5 s
    against 0.05 s), and the values come back bit for bit.
    """
    if isinstance(getattr(column, "type", None), HALFVEC):
        return func.halfvec_send(column)
    return func.vector_send(column)


def from_binary(data: bytes) -> np.ndarray[Any, np.dtype[np.float32]]:
    """A float32 (d,) array from pgvector's binary form: int16 dimension, int16 unused, then d big-endian float32
    (``vector``) or float16 (``halfvec``) values; the length tells which."""
    dim = int.from_bytes(data[:2], "big")
    half = len(data) - 4 == 2 * dim
    return np.frombuffer(data, dtype=">f2" if half else ">f4", offset=4).astype(np.float32)


def l2_distance_to(column: Any, dim_column: Any, query: np.ndarray[Any, Any]) -> tuple[ColumnElement[Any], Any]:
    """``(distance expression, dimension predicate)`` that lets the planner use the HNSW index for ``dim``."""
    dim = int(query.shape[0])
    distance = cast(column, VectorType(dim)).l2_distance(as_vector(query))
    predicate = dim_column == literal_column(str(dim))
    return distance, predicate


def half_l2_distance_to(column: Any, dim_column: Any, query: np.ndarray[Any, Any]) -> tuple[ColumnElement[Any], Any]:
    """As :func:`l2_distance_to`, in half precision: the expression a ``halfvec`` HNSW index answers."""
    dim = int(query.shape[0])
    distance = cast(column, HALFVEC(dim)).l2_distance(cast(as_vector(query), HALFVEC(dim)))
    predicate = dim_column == literal_column(str(dim))
    return distance, predicate


def nearest_by_half_index(
    candidates: Select[Any], key: Any, column: Any, dim_column: Any, query: np.ndarray[Any, Any], k: int
) -> Select[Any]:
    """``(key, float32 distance)`` of the ``k`` nearest rows of ``candidates`` (a select of the rows allowed, from
    a table with a half index on ``column``), nearest first, ties by ``key``.

    The half index orders ``RERANK_FACTOR * k`` candidates (by the half-rounded query's distance); the float32
    query's distances to them order the answer, so the distances returned are exact for the stored vectors.
    """
    half, same_dim = half_l2_distance_to(column, dim_column, query)
    exact, _ = l2_distance_to(column, dim_column, query)
    near = (
        candidates.add_columns(exact.label("distance"))
        .where(same_dim)
        .order_by(half)
        .limit(RERANK_FACTOR * k)
        .subquery("near")
    )
    return select(near.c[key.name], near.c.distance).order_by(near.c.distance, near.c[key.name]).limit(k)

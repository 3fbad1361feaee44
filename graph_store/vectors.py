"""pgvector helpers: per-dimension HNSW indexes and nearest-neighbour queries that use them.

Vector columns are dimensionless so that maps with different embedding models share tables. pgvector can only
index a fixed dimension, so each (table, column, dimension) gets a partial expression index
``USING hnsw ((col::vector(d)) vector_l2_ops) WHERE col_dim = d``; queries must use the same cast and predicate
(with the dimension as a literal, so the planner can prove the predicate) to be answered from the index.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from pgvector.sqlalchemy import Vector as VectorType
from sqlalchemy import ColumnElement, cast, literal_column, text
from sqlalchemy.orm import Session

from graph_store.models import HNSW_INDEX_PREFIX

# (table, vector column, dimension column) of every indexed vector.
INDEXED_VECTORS: tuple[tuple[str, str, str], ...] = (
    ("view", "embedding", "embedding_dim"),
    ("observation", "embedding", "embedding_dim"),
    ("object", "embedding", "embedding_dim"),
    ("cluster", "embedding", "embedding_dim"),
    ("attribute", "vector", "vector_dim"),
)

# pgvector's HNSW limit for the vector type.
MAX_INDEXED_DIM = 2000


def index_name(table: str, column: str, dim: int) -> str:
    """Name of the HNSW index of ``table.column`` for vectors of dimension ``dim``."""
    return f"{HNSW_INDEX_PREFIX}{table}_{column}_{dim}"


def ensure_hnsw_indexes(session: Session, *, dim: int, tables: tuple[str, ...] | None = None) -> list[str]:
    """Create the missing HNSW indexes for dimension ``dim``; returns the names created.

    Checks the catalogue first so that the common case (indexes exist) takes no lock on the tables.
    """
    if not 0 < dim <= MAX_INDEXED_DIM:
        return []
    created = []
    for table, column, dim_column in INDEXED_VECTORS:
        if tables is not None and table not in tables:
            continue
        name = index_name(table, column, dim)
        exists = session.execute(text("SELECT to_regclass(:name)"), {"name": name}).scalar_one()
        if exists is not None:
            continue
        session.execute(
            text(
                f'CREATE INDEX IF NOT EXISTS {name} ON "{table}" USING hnsw '
                f"(({column}::vector({dim})) vector_l2_ops) WHERE {dim_column} = {dim}"
            )
        )
        created.append(name)
    return created


def as_vector(values: Any) -> np.ndarray[Any, np.dtype[np.float32]]:
    """A float32 (d,) array from whatever pgvector or a caller handed us."""
    return np.asarray(values, dtype=np.float32).reshape(-1)


def l2_distance_to(column: Any, dim_column: Any, query: np.ndarray[Any, Any]) -> tuple[ColumnElement[Any], Any]:
    """``(distance expression, dimension predicate)`` that lets the planner use the HNSW index for ``dim``."""
    dim = int(query.shape[0])
    distance = cast(column, VectorType(dim)).l2_distance(as_vector(query))
    predicate = dim_column == literal_column(str(dim))
    return distance, predicate

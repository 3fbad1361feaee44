"""pgvector helpers: per-dimension HNSW indexes and nearest-neighbour queries that use them.

Vector columns are dimensionless so that maps with different embedding models share tables. pgvector can only
index a fixed dimension, so each (table, column, dimension) gets a partial expression index
``USING hnsw ((col::vector(d)) vector_l2_ops) WHERE col_dim = d``; queries must use the same cast and predicate
(with the dimension as a literal, so the planner can prove the predicate) to be answered from the index.

Observations index a half-precision copy (``col::halfvec(d)``, ``halfvec_l2_ops``): an HNSW element holds its
vector, and at 1,280 float32 dimensions one element filled most of an 8 KB index page. Node embeddings stay
float32: they are medians of the stored (rounded) views, and what the matcher compares.

Views, a row per view and most of a map's vectors, are *stored* at half precision (the column is ``halfvec``,
migration 0009) and indexed per map and dimension (migration 0012, :func:`ensure_view_index`): a partial index
``WHERE embedding_dim = d AND map_id = '...'``, so that a search reads only the asked map's graph, however many
maps share the table. At 1,024 dimensions and more the index holds the vector's binary quantisation
(``binary_quantize(col)::bit(d)``, hamming: 160 bytes at 1,280 dimensions, against 2.5 KB of half vector, whose
elements fit two to a page), below that the half vector. A search takes ``VIEW_CANDIDATES_PER_RESULT`` candidates
per result from the index and orders them by the float32 query's exact distance to the stored vectors
(:func:`nearest_in_view_index`). README, Scale, has the measurements behind both choices.
"""

from __future__ import annotations

import logging
import uuid
from typing import Any, Literal

import numpy as np
from pgvector.sqlalchemy import HALFVEC
from pgvector.sqlalchemy import Vector as VectorType
from sqlalchemy import ColumnElement, cast, func, literal_column, text
from sqlalchemy.orm import Session

from graph_store.models import HNSW_INDEX_PREFIX

logger = logging.getLogger(__name__)

Precision = Literal["vector", "halfvec"]

# (table, vector column, dimension column, what the HNSW index holds) of every vector indexed per dimension.
# Views are indexed per map and dimension instead (:func:`ensure_view_index`).
INDEXED_VECTORS: tuple[tuple[str, str, str, Precision], ...] = (
    ("observation", "embedding", "embedding_dim", "halfvec"),
    ("object", "embedding", "embedding_dim", "vector"),
    ("cluster", "embedding", "embedding_dim", "vector"),
    ("attribute", "vector", "vector_dim", "vector"),
)

# pgvector's HNSW limits: 2,000 dimensions for vector, 4,000 for halfvec.
MAX_INDEXED_DIM: dict[Precision, int] = {"vector": 2000, "halfvec": 4000}

# Per-map view indexes: graph_store/models.py's HNSW prefix, "view_", then as view_index_name says.
VIEW_INDEX_PREFIX = f"{HNSW_INDEX_PREFIX}view_"

# Candidates a view index search hands over per result asked, before the float32 distance picks the best.
# benchmarks/view_index_variants.py --real (README, Scale) measured the choice: on the real views of the 20
# tuning scenes, recall@10 0.94 with 4, 0.98 with 10 and 0.997 with 20 (binary index, 1,280 dimensions).
VIEW_CANDIDATES_PER_RESULT = 20

# From this dimension on a view index holds the binary quantisation (one bit a dimension), below it the half
# vector: at 1,280 dimensions the codes kept recall (README, Scale); shorter codes were not measured, and a short
# half vector is a small index entry anyway.
VIEW_BINARY_FROM_DIM = 1024
# pgvector's HNSW limits: 64,000 bits, 4,000 halves.
MAX_VIEW_INDEX_DIM = 64000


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


def view_index_name(map_id: uuid.UUID, dim: int) -> str:
    """Name of the HNSW index of map ``map_id``'s views of dimension ``dim``: the prefix, the map's uuid in hex,
    ``_b`` (binary codes) or ``_h`` (half vectors) and the dimension; 13 + 32 + 2 + digits, under PostgreSQL's
    63 characters. What it holds is in the name so that an index of another kind (made under another rule)
    is never taken for the one a search expects."""
    kind = "b" if int(dim) >= VIEW_BINARY_FROM_DIM else "h"
    return f"{VIEW_INDEX_PREFIX}{map_id.hex}_{kind}{int(dim)}"


def _view_indexable(dim: int) -> bool:
    return 0 < dim <= (MAX_VIEW_INDEX_DIM if dim >= VIEW_BINARY_FROM_DIM else MAX_INDEXED_DIM["halfvec"])


def view_index_expression(dim: int) -> str:
    """What a view index of dimension ``dim`` holds, with its operator class (``CREATE INDEX ... (this)``)."""
    d = int(dim)
    if d >= VIEW_BINARY_FROM_DIM:
        return f"(binary_quantize(embedding)::bit({d})) bit_hamming_ops"
    return f"(embedding::halfvec({d})) halfvec_l2_ops"


def _view_index_order(dim: int) -> str:
    # The index's expression and operator, against the query as stored vectors are (half-rounded).
    d = int(dim)
    if d >= VIEW_BINARY_FROM_DIM:
        return f"binary_quantize(embedding)::bit({d}) <~> binary_quantize(CAST(:query AS halfvec({d})))"
    return f"embedding::halfvec({d}) <-> CAST(:query AS halfvec({d}))"


def _view_index_predicate(map_id: uuid.UUID, dim: int) -> str:
    # Literals, not parameters: the planner proves a partial index's predicate from the query's own WHERE.
    return f"embedding_dim = {int(dim)} AND map_id = '{uuid.UUID(str(map_id))}'"


def ensure_view_index(session: Session, *, map_id: uuid.UUID, dim: int) -> bool:
    """Create the HNSW index of map ``map_id``'s views of dimension ``dim`` if it is missing; True if created.

    Checks the catalogue first, so the common case (it exists) takes no lock. Creating one takes a SHARE ROW
    EXCLUSIVE lock on the view table until the transaction ends: writes of other maps' views wait meanwhile,
    and two transactions creating indexes take turns instead of deadlocking (two SHARE locks would each wait
    for the other's writes). Call it before the transaction writes views, as the repository functions do.
    """
    if not _view_indexable(dim):
        return False
    name = view_index_name(map_id, dim)
    if session.execute(text("SELECT to_regclass(:name)"), {"name": name}).scalar_one() is not None:
        return False
    session.execute(text('LOCK TABLE "view" IN SHARE ROW EXCLUSIVE MODE'))
    session.execute(
        text(
            f'CREATE INDEX IF NOT EXISTS {name} ON "view" USING hnsw '
            f"({view_index_expression(dim)}) WHERE {_view_index_predicate(map_id, dim)}"
        )
    )
    logger.info("created view index %s", name)
    return True


def list_view_indexes(session: Session, *, map_id: uuid.UUID | None = None) -> dict[str, tuple[uuid.UUID, int]]:
    """The per-map view indexes (of one map, or of all): ``{name: (map id, dimension)}``."""
    names = session.execute(
        text(
            "SELECT indexname FROM pg_indexes WHERE schemaname = current_schema() AND tablename = 'view' "
            "AND indexname ~ :pattern"
        ),
        {"pattern": f"^{VIEW_INDEX_PREFIX}{map_id.hex if map_id else '[0-9a-f]{32}'}_[bh][0-9]+$"},
    ).scalars()
    found = {}
    for name in names:
        hex_id, kind_dim = name[len(VIEW_INDEX_PREFIX) :].split("_")
        found[name] = (uuid.UUID(hex_id), int(kind_dim[1:]))
    return found


def drop_view_indexes(session: Session, *, map_id: uuid.UUID, keep_dim: int | None = None) -> list[str]:
    """Drop the map's view indexes (but the one a search of ``keep_dim`` uses); returns the names dropped.

    DROP INDEX locks the view table against every reader until the transaction ends: call it last.
    """
    dropped = []
    keep = None if keep_dim is None else view_index_name(map_id, keep_dim)
    for name in sorted(list_view_indexes(session, map_id=map_id)):
        if name != keep:
            session.execute(text(f'DROP INDEX IF EXISTS "{name}"'))
            dropped.append(name)
    return dropped


def nearest_in_view_index(
    session: Session, *, map_id: uuid.UUID, query: np.ndarray[Any, Any], k: int
) -> list[tuple[int, float]]:
    """``(view id, float32 distance)`` of the ``k`` views of map ``map_id`` nearest to ``query`` (d,), nearest
    first, ties by id; never a view of another map.

    Through the map's own HNSW index when it exists: it hands over ``VIEW_CANDIDATES_PER_RESULT * k``
    candidates by the half-rounded query's distance, and the float32 query's distances to the stored vectors
    order them. Without one (a dimension beyond pgvector's limits), every view of the map is compared.
    """
    dim = int(query.shape[0])
    candidates = VIEW_CANDIDATES_PER_RESULT * k
    indexed = session.execute(
        text("SELECT to_regclass(:name) IS NOT NULL"), {"name": view_index_name(map_id, dim)}
    ).scalar_one()
    if not indexed:
        where = _view_index_predicate(map_id, dim)
        exact = f"embedding::vector({dim}) <-> CAST(:query AS vector)"
        statement = f'SELECT id, {exact} AS distance FROM "view" WHERE {where} ORDER BY distance, id LIMIT :k'
        return [(int(i), float(d)) for i, d in session.execute(text(statement), {"query": _text(query), "k": k})]
    # The planner prices sorting every view of the map (by the btree on map_id) below the index scan, and at
    # thousands of views a map it picks the sort, which detoasts and compares each one: several times slower.
    # Sorts are off for this statement only (the re-rank of the candidates still sorts: nothing else can).
    # Custom plans too: psycopg prepares a statement run five times, and a generic plan cannot prove the
    # partial index's predicate. ef_search at least the candidates asked, or the scan stops short of them.
    was = session.execute(
        text(
            "SELECT current_setting('enable_sort'), current_setting('plan_cache_mode'), "
            "coalesce(current_setting('hnsw.ef_search', true), ''), "
            "set_config('enable_sort', 'off', true), set_config('plan_cache_mode', 'force_custom_plan', true)"
        )
    ).one()[:3]
    ef_search = max(int(was[2] or 40), candidates)
    session.execute(text("SELECT set_config('hnsw.ef_search', :ef, true)"), {"ef": str(ef_search)})
    parameters = {"query": _text(query), "candidates": candidates, "k": k}
    rows = session.execute(text(view_search_statement(map_id, dim)), parameters).all()
    session.execute(
        text(
            "SELECT set_config('enable_sort', :sort, true), set_config('plan_cache_mode', :plans, true), "
            "set_config('hnsw.ef_search', :ef, true)"
        ),
        {"sort": was[0], "plans": was[1], "ef": was[2] or "40"},
    )
    return [(int(i), float(d)) for i, d in rows]


def view_search_statement(map_id: uuid.UUID, dim: int) -> str:
    """The SQL of a search through map ``map_id``'s index of dimension ``dim``: parameters ``query`` (the
    vector as text), ``candidates`` and ``k``; rows ``(id, distance)``, nearest first."""
    exact = f"embedding::vector({int(dim)}) <-> CAST(:query AS vector)"
    return (
        f'SELECT id, distance FROM (SELECT id, {exact} AS distance FROM "view" '
        f"WHERE {_view_index_predicate(map_id, dim)} "
        f"ORDER BY {_view_index_order(dim)} LIMIT :candidates) AS near "
        "ORDER BY distance, id LIMIT :k"
    )


def _text(query: np.ndarray[Any, Any]) -> str:
    # repr of a float32 round-trips it exactly; pgvector parses this form for vector and halfvec alike.
    return "[" + ",".join(repr(float(x)) for x in as_vector(query)) + "]"

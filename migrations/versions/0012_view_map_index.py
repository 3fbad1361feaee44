"""Views carry their map, and each map's views get an HNSW index of their own (``graph_store.vectors``).

One index over every map's views had the search read the candidates of all maps to keep the asked map's
(``benchmarks/vector_search.py``: about 450 read for 100 kept with five maps, and more with every map added),
and its half-precision entries (about 4 KB a view) were the largest part of a session's bytes. A view now
carries its map (``view.map_id``, filled here from its observation's session), and a partial index per map and
dimension holds its views' binary quantisation (``binary_quantize``, 160 bytes at 1,280 dimensions) from 1,024
dimensions on, their half-precision vectors below; ``nearest_views`` re-ranks the index's candidates by the
exact distance (README, Scale: how that was chosen over half-precision and subvector indexes).

The upgrade fills ``map_id``, drops the shared view indexes and builds one index for every (map, dimension) of
a stored view embedding: it reads every stored view vector once. The downgrade drops the per-map indexes and
the column, and builds the shared half-precision indexes of 0009 again.

Revision ID: 0012
Revises: 0011
Create Date: 2026-12-17 23:45:00.000000
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op
from sqlalchemy import text
from sqlalchemy.dialects.postgresql import UUID

revision: str = "0012"
down_revision: str | None = "0011"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

# As graph_store.vectors has them at this revision: binary from 1,024 dimensions; pgvector's HNSW limits.
BINARY_FROM_DIM = 1024
MAX_BIT_DIM = 64000
MAX_HALF_DIM = 4000


def _drop_matching(pattern: str) -> None:
    names = op.get_bind().execute(
        text(
            "SELECT indexname FROM pg_indexes WHERE schemaname = current_schema() AND tablename = 'view' "
            "AND indexname ~ :pattern"
        ),
        {"pattern": pattern},
    )
    for (name,) in names.all():
        op.execute(f'DROP INDEX "{name}"')


def upgrade() -> None:
    op.add_column("view", sa.Column("map_id", UUID(as_uuid=True), nullable=True))
    op.execute(
        'UPDATE "view" v SET map_id = s.map_id FROM observation o JOIN "session" s ON s.id = o.session_id '
        "WHERE o.id = v.observation_id"
    )
    op.alter_column("view", "map_id", nullable=False)
    op.create_foreign_key("fk_view_map_id_map", "view", "map", ["map_id"], ["id"], ondelete="CASCADE")
    op.create_index("ix_view_map_id", "view", ["map_id"])
    _drop_matching("^ix_hnsw_view_embedding_half_[0-9]+$")
    # As graph_store.vectors.ensure_view_index makes them (that module may change; this revision may not).
    pairs = op.get_bind().execute(
        text('SELECT DISTINCT map_id, embedding_dim FROM "view" WHERE embedding_dim > 0 ORDER BY map_id, embedding_dim')
    )
    for map_id, dim in pairs.all():
        d = int(dim)
        if d >= BINARY_FROM_DIM and d <= MAX_BIT_DIM:
            kind, holds = "b", f"(binary_quantize(embedding)::bit({d})) bit_hamming_ops"
        elif d < BINARY_FROM_DIM and d <= MAX_HALF_DIM:
            kind, holds = "h", f"(embedding::halfvec({d})) halfvec_l2_ops"
        else:
            continue
        op.execute(
            f'CREATE INDEX IF NOT EXISTS ix_hnsw_view_{map_id.hex}_{kind}{d} ON "view" USING hnsw ({holds}) '
            f"WHERE embedding_dim = {d} AND map_id = '{map_id}'"
        )


def downgrade() -> None:
    _drop_matching("^ix_hnsw_view_[0-9a-f]{32}_[bh][0-9]+$")
    op.drop_index("ix_view_map_id", table_name="view")
    op.drop_constraint("fk_view_map_id_map", "view", type_="foreignkey")
    op.drop_column("view", "map_id")
    dims = op.get_bind().execute(
        text("SELECT DISTINCT dim FROM embedding_model WHERE dim BETWEEN 1 AND :max ORDER BY dim"),
        {"max": MAX_HALF_DIM},
    )
    for (dim,) in dims.all():
        op.execute(
            f'CREATE INDEX IF NOT EXISTS ix_hnsw_view_embedding_half_{int(dim)} ON "view" USING hnsw '
            f"((embedding::halfvec({int(dim)})) halfvec_l2_ops) WHERE embedding_dim = {int(dim)}"
        )

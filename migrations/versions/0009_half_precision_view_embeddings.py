"""View embeddings are stored at half precision (``halfvec``): the float32 copy beside the half index goes.

A view's float32 vector (5 KB at 1,280 dimensions, TOASTed) and its half-precision HNSW entry (0007) were most
of a session's bytes. The column becomes a dimensionless ``halfvec``; the half indexes of 0007 index it as they
indexed the cast (``embedding::halfvec(d)``), so they are dropped and built again around the type change.
Half precision holds values within ±65,504: the upgrade refuses, naming a view, when a stored vector has one
beyond (the service refuses them at the boundary from now on). The downgrade widens the column back to float32
(values as rounded: the precision dropped is gone).

Revision ID: 0009
Revises: 0008
Create Date: 2026-12-17 20:20:00.000000
"""

from collections.abc import Sequence

from alembic import op
from sqlalchemy import text

revision: str = "0009"
down_revision: str | None = "0008"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

HALF_MAX = 65504.0


def _drop_view_indexes() -> None:
    names = op.get_bind().execute(
        text(
            "SELECT indexname FROM pg_indexes WHERE schemaname = current_schema() AND tablename = 'view' "
            "AND indexname ~ '^ix_hnsw_view_embedding_half_[0-9]+$'"
        )
    )
    for (name,) in names.all():
        op.execute(f'DROP INDEX "{name}"')


def _create_view_indexes() -> None:
    # As graph_store.vectors.ensure_hnsw_indexes makes them, for every registered model's dimension.
    dims = op.get_bind().execute(text("SELECT DISTINCT dim FROM embedding_model WHERE dim BETWEEN 1 AND 4000"))
    for (dim,) in dims.all():
        op.execute(
            f'CREATE INDEX IF NOT EXISTS ix_hnsw_view_embedding_half_{int(dim)} ON "view" USING hnsw '
            f"((embedding::halfvec({int(dim)})) halfvec_l2_ops) WHERE embedding_dim = {int(dim)}"
        )


def upgrade() -> None:
    too_large = (
        op.get_bind()
        .execute(
            text(
                "SELECT v.id, x FROM view v CROSS JOIN LATERAL unnest(v.embedding::real[]) AS x "
                "WHERE v.embedding IS NOT NULL AND abs(x) > :max LIMIT 1"
            ),
            {"max": HALF_MAX},
        )
        .first()
    )
    if too_large is not None:
        raise RuntimeError(
            f"view {too_large[0]} has an embedding value {too_large[1]:g}, beyond half precision's ±{HALF_MAX:g}: "
            "re-embed or delete that view before upgrading"
        )
    _drop_view_indexes()
    op.execute('ALTER TABLE "view" ALTER COLUMN embedding TYPE halfvec USING embedding::halfvec')
    _create_view_indexes()


def downgrade() -> None:
    _drop_view_indexes()
    op.execute('ALTER TABLE "view" ALTER COLUMN embedding TYPE vector USING embedding::vector')
    _create_view_indexes()

"""View and observation HNSW indexes hold half-precision copies of the vectors; the columns stay float32.

An HNSW element holds its vector: at 1,280 float32 dimensions one element filled most of an 8 KB index page,
and these two tables hold a row per view and per observation, most of a map's vectors. The upgrade rebuilds
the indexes of every registered model's dimension (up to pgvector's 4,000 for halfvec), which reads every
stored vector of those tables once; the downgrade rebuilds the float32 ones (up to 2,000).

Revision ID: 0007
Revises: 0006
Create Date: 2026-12-17 17:20:00.000000
"""

from collections.abc import Sequence

from alembic import op
from sqlalchemy import text

revision: str = "0007"
down_revision: str | None = "0006"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

_TABLES = ("view", "observation")


def _drop_matching(pattern: str) -> None:
    names = op.get_bind().execute(
        text("SELECT indexname FROM pg_indexes WHERE schemaname = current_schema() AND indexname ~ :pattern"),
        {"pattern": pattern},
    )
    for (name,) in names.all():
        op.execute(f'DROP INDEX "{name}"')


def _create(precision: str, max_dim: int, suffix: str) -> None:
    dims = op.get_bind().execute(
        text("SELECT DISTINCT dim FROM embedding_model WHERE dim BETWEEN 1 AND :max ORDER BY dim"), {"max": max_dim}
    )
    for (dim,) in dims.all():
        for table in _TABLES:
            op.execute(
                f'CREATE INDEX IF NOT EXISTS ix_hnsw_{table}_embedding_{suffix}{int(dim)} ON "{table}" USING hnsw '
                f"((embedding::{precision}({int(dim)})) {precision}_l2_ops) WHERE embedding_dim = {int(dim)}"
            )


def upgrade() -> None:
    _drop_matching("^ix_hnsw_(view|observation)_embedding_[0-9]+$")
    _create("halfvec", 4000, "half_")


def downgrade() -> None:
    _drop_matching("^ix_hnsw_(view|observation)_embedding_half_[0-9]+$")
    _create("vector", 2000, "")

"""Retention: a map's policy (keep the whole frames of its last N sessions), and when a frame of an older session
was reduced to the pixels under its views' masks.

Revision ID: 0008
Revises: 0007
Create Date: 2026-12-17 17:00:00.000000
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0008"
down_revision: str | None = "0007"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.add_column("map", sa.Column("retention_sessions", sa.Integer(), nullable=True))
    op.create_check_constraint(op.f("ck_map_retention_sessions_non_negative"), "map", "retention_sessions >= 0")
    op.add_column("frame", sa.Column("image_reduced_at", sa.DateTime(timezone=True), nullable=True))


def downgrade() -> None:
    # A reduced frame stays reduced: its dropped pixels are gone, and without the column it reads as whole.
    op.drop_column("frame", "image_reduced_at")
    op.drop_constraint(op.f("ck_map_retention_sessions_non_negative"), "map", type_="check")
    op.drop_column("map", "retention_sessions")

"""A map's default maximum travel distance, the gate of every session that does not bring its own.

Revision ID: 0004
Revises: 0003
Create Date: 2026-12-17 10:45:00.000000
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0004"
down_revision: str | None = "0003"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.add_column("map", sa.Column("max_travel_distance", sa.Float(), nullable=True))


def downgrade() -> None:
    op.drop_column("map", "max_travel_distance")

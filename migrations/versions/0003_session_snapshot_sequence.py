"""The latest zenoh snapshot sequence of a session, stored with its layer, so an end after a restart counts it.

Revision ID: 0003
Revises: 0002
Create Date: 2026-12-13 00:10:00.000000
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0003"
down_revision: str | None = "0002"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.add_column("session", sa.Column("snapshot_sequence", sa.Integer(), server_default="0", nullable=False))


def downgrade() -> None:
    op.drop_column("session", "snapshot_sequence")

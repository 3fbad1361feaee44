"""The change set's σ: when viewpoint whitening ran, γ and every decision's V are in units of it.

Revision ID: 0011
Revises: 0010
Create Date: 2026-12-17 20:30:00.000000
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0011"
down_revision: str | None = "0010"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    # Change sets applied before this revision did not keep σ: they read as raw distances (NULL), which is
    # what they were unless whitening was switched on, and the row's parameters say whether it was.
    op.add_column("change_set", sa.Column("visual_scale", sa.Float(), nullable=True))


def downgrade() -> None:
    op.drop_column("change_set", "visual_scale")

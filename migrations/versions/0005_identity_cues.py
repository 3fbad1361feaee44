"""react-sg's identity cues: each decision's size difference, Absent/New cost, nearest candidate and view novelty;
object extents.

Revision ID: 0005
Revises: 0004
Create Date: 2026-12-17 10:50:00.000000
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op
from sqlalchemy.dialects import postgresql

revision: str = "0005"
down_revision: str | None = "0004"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

_DECISION_COLUMNS = ("size_difference", "unmatched_cost", "nearest_travel_distance", "novelty")


def upgrade() -> None:
    for name in _DECISION_COLUMNS:
        op.add_column("decision", sa.Column(name, sa.Float(), nullable=True))
    op.add_column("object", sa.Column("extent", postgresql.ARRAY(sa.Float()), nullable=True))


def downgrade() -> None:
    op.drop_column("object", "extent")
    for name in reversed(_DECISION_COLUMNS):
        op.drop_column("decision", name)

"""Retention: a map's policy (keep the frames of its last N sessions), frames whose image was dropped, and the
masked crop each view keeps once its frame's image is gone.

Revision ID: 0006
Revises: 0005
Create Date: 2026-12-17 17:00:00.000000
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0006"
down_revision: str | None = "0005"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.add_column("map", sa.Column("retention_sessions", sa.Integer(), nullable=True))
    op.create_check_constraint(op.f("ck_map_retention_sessions_non_negative"), "map", "retention_sessions >= 0")
    op.alter_column("frame", "image", existing_type=sa.LargeBinary(), nullable=True)
    op.add_column("frame", sa.Column("image_dropped_at", sa.DateTime(timezone=True), nullable=True))
    op.create_check_constraint(
        op.f("ck_frame_image_or_dropped"), "frame", "(image IS NULL) = (image_dropped_at IS NOT NULL)"
    )
    op.add_column("view", sa.Column("crop", sa.LargeBinary(), nullable=True))


def downgrade() -> None:
    # A frame whose image was dropped cannot get it back: downgrading a database that retention ran on fails
    # here (NOT NULL) rather than inventing pixels.
    op.drop_column("view", "crop")
    op.drop_constraint(op.f("ck_frame_image_or_dropped"), "frame", type_="check")
    op.drop_column("frame", "image_dropped_at")
    op.alter_column("frame", "image", existing_type=sa.LargeBinary(), nullable=False)
    op.drop_constraint(op.f("ck_map_retention_sessions_non_negative"), "map", type_="check")
    op.drop_column("map", "retention_sessions")

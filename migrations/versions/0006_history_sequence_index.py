"""An index of each object's position history in session order, covering what "as of" reads.

Revision ID: 0006
Revises: 0005
Create Date: 2026-12-17 17:00:00.000000
"""

from collections.abc import Sequence

from alembic import op

revision: str = "0006"
down_revision: str | None = "0005"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.create_index(
        "ix_position_history_object_id_sequence",
        "position_history",
        ["object_id", "sequence"],
        postgresql_include=["state", "x", "y", "z", "session_id"],
    )


def downgrade() -> None:
    op.drop_index("ix_position_history_object_id_sequence", table_name="position_history")

"""Each position-history entry keeps its observation's symbol, and the history index covers a whole entry.

An object's history after a year of sessions is a thousand entries. Looking each entry's symbol up in the
observation table was a thousand index probes into pages of as many sessions; with the symbol on the entry and
every column the answer reads in the index, the history is one index-only range scan, in session order.

Revision ID: 0010
Revises: 0009
Create Date: 2026-12-17 20:30:00.000000
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0010"
down_revision: str | None = "0009"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

INDEX = "ix_position_history_object_id_sequence"


def upgrade() -> None:
    op.add_column("position_history", sa.Column("observation_symbol", sa.String(100), nullable=True))
    op.execute(
        "UPDATE position_history h SET observation_symbol = o.symbol FROM observation o WHERE o.id = h.observation_id"
    )
    op.drop_index(INDEX, table_name="position_history")
    op.create_index(
        INDEX,
        "position_history",
        ["object_id", "sequence"],
        postgresql_include=["state", "x", "y", "z", "session_id", "observation_symbol", "recorded_at"],
    )


def downgrade() -> None:
    op.drop_index(INDEX, table_name="position_history")
    op.create_index(
        INDEX, "position_history", ["object_id", "sequence"], postgresql_include=["state", "x", "y", "z", "session_id"]
    )
    op.drop_column("position_history", "observation_symbol")

"""Identity labels: people's same / different answers on pairs of objects, the ground truth for training.

Revision ID: 0002
Revises: 0001
Create Date: 2026-12-14 10:00:00.000000
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0002"
down_revision: str | None = "0001"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.create_table(
        "identity_label",
        sa.Column("id", sa.BigInteger(), nullable=False),
        sa.Column("map_id", sa.UUID(), nullable=False),
        sa.Column("object_a_id", sa.UUID(), nullable=False),
        sa.Column("object_b_id", sa.UUID(), nullable=False),
        sa.Column("same", sa.Boolean(), nullable=False),
        sa.Column("visual_distance", sa.Float(), nullable=True),
        sa.Column("labelled_by", sa.String(length=200), nullable=True),
        sa.Column("created_at", sa.DateTime(timezone=True), server_default=sa.text("now()"), nullable=False),
        sa.Column("updated_at", sa.DateTime(timezone=True), server_default=sa.text("now()"), nullable=False),
        sa.CheckConstraint("object_a_id < object_b_id", name=op.f("ck_identity_label_ordered_pair")),
        sa.ForeignKeyConstraint(["map_id"], ["map.id"], name=op.f("fk_identity_label_map_id_map"), ondelete="CASCADE"),
        sa.ForeignKeyConstraint(
            ["object_a_id"], ["object.id"], name=op.f("fk_identity_label_object_a_id_object"), ondelete="CASCADE"
        ),
        sa.ForeignKeyConstraint(
            ["object_b_id"], ["object.id"], name=op.f("fk_identity_label_object_b_id_object"), ondelete="CASCADE"
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_identity_label")),
        sa.UniqueConstraint("object_a_id", "object_b_id", name=op.f("uq_identity_label_object_a_id_object_b_id")),
    )
    op.create_index(op.f("ix_identity_label_map_id"), "identity_label", ["map_id"], unique=False)
    op.create_index(op.f("ix_identity_label_object_b_id"), "identity_label", ["object_b_id"], unique=False)


def downgrade() -> None:
    op.drop_index(op.f("ix_identity_label_object_b_id"), table_name="identity_label")
    op.drop_index(op.f("ix_identity_label_map_id"), table_name="identity_label")
    op.drop_table("identity_label")

"""Oriented box sides: an observation's box and a map object's keep the object's own sides where measured.

Hydra's oriented boxes (and the simulator's object boxes) measure each object's footprint rectangle turned with
it, which does not change as the object turns; react-sg's size cue compares these where both boxes have them
(``matcher.geometry``). Rows written before this revision have none (NULL) and compare as axis-aligned boxes.

Revision ID: 0013
Revises: 0012
Create Date: 2026-12-24 10:40:00.000000
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op
from sqlalchemy.dialects import postgresql

revision: str = "0013"
down_revision: str | None = "0012"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.add_column("observation", sa.Column("bbox_oriented_size", postgresql.ARRAY(sa.Float()), nullable=True))
    op.add_column("object", sa.Column("oriented_size", postgresql.ARRAY(sa.Float()), nullable=True))


def downgrade() -> None:
    op.drop_column("object", "oriented_size")
    op.drop_column("observation", "bbox_oriented_size")

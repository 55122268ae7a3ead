"""The decision's lean towards another known ADL, beside b.

Revision ID: 0007
Revises: 0006
Create Date: 2026-12-24
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0007"
down_revision = "0006"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("observations") as batch:
        batch.add_column(sa.Column("lean", sa.Float))
        batch.add_column(sa.Column("t_lean", sa.Float))


def downgrade() -> None:
    with op.batch_alter_table("observations") as batch:
        batch.drop_column("t_lean")
        batch.drop_column("lean")

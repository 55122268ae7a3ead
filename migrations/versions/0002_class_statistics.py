"""Per-user class statistics snapshots and calibration provenance.

Revision ID: 0002
Revises: 0001
Create Date: 2026-12-13
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0002"
down_revision = "0001"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        "class_stats",
        sa.Column("user_id", sa.Integer, nullable=False),
        sa.Column("label", sa.String(200), nullable=False),
        sa.Column("n", sa.Integer, nullable=False),
        sa.Column("centroid", sa.LargeBinary, nullable=False),
        sa.Column("mean_distance", sa.Float, nullable=False),
        sa.Column("variance", sa.Float, nullable=False),
        sa.Column("last_observation", sa.Integer, nullable=False),
        sa.ForeignKeyConstraint(
            ["user_id"], ["users.id"], name="fk_class_stats_user_id_users", ondelete="CASCADE"
        ),
        sa.PrimaryKeyConstraint("user_id", "label", name="pk_class_stats"),
    )
    with op.batch_alter_table("observations") as batch:
        batch.add_column(sa.Column("n_k", sa.Integer))
        batch.add_column(sa.Column("personal", sa.Boolean))
        batch.add_column(sa.Column("calibration_score", sa.Float))


def downgrade() -> None:
    with op.batch_alter_table("observations") as batch:
        batch.drop_column("calibration_score")
        batch.drop_column("personal")
        batch.drop_column("n_k")
    op.drop_table("class_stats")

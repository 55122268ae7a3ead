"""Make the (user, label, time) index cover the trend aggregates.

Per-user trend queries read state, S and mean motion for one user and ADL
over a period; with those columns in the index they never touch the table.

Revision ID: 0003
Revises: 0002
Create Date: 2026-12-13
"""

from __future__ import annotations

from alembic import op

revision = "0003"
down_revision = "0002"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.drop_index("ix_observations_user_id_label_ts", table_name="observations")
    op.create_index(
        "ix_observations_user_id_label_ts_state_s_mean_motion",
        "observations",
        ["user_id", "label", "ts", "state", "s", "mean_motion"],
    )


def downgrade() -> None:
    op.drop_index("ix_observations_user_id_label_ts_state_s_mean_motion", table_name="observations")
    op.create_index("ix_observations_user_id_label_ts", "observations", ["user_id", "label", "ts"])

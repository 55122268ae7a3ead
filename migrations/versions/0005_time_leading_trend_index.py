"""An index that leads on time and covers the cohort trend aggregates.

A cohort's (or everyone's) trend over a period reads the rows of that
period: with (ts, user_id, label, state, s, mean_motion) it reads only
them, from the index, instead of scanning the table or walking each user's
index.

Revision ID: 0005
Revises: 0004
Create Date: 2026-12-15
"""

from __future__ import annotations

from alembic import op

revision = "0005"
down_revision = "0004"
branch_labels = None
depends_on = None

NAME = "ix_observations_ts_user_id_label_state_s_mean_motion"


def upgrade() -> None:
    op.create_index(NAME, "observations", ["ts", "user_id", "label", "state", "s", "mean_motion"])


def downgrade() -> None:
    op.drop_index(NAME, table_name="observations")

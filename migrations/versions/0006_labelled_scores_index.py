"""A partial index over a user's labelled scores, read when the user is loaded.

Loading a user reads the calibration score of each of their labelled
performances; without this index that read visits every row of their
history (blobs included). The index holds only the rows that have a score,
so unlabelled observes do not pay for it.

Revision ID: 0006
Revises: 0005
Create Date: 2026-12-15
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0006"
down_revision = "0005"
branch_labels = None
depends_on = None

NAME = "ix_observations_user_id_id_given_label_calibration_score"
WHERE = sa.text("calibration_score IS NOT NULL")


def upgrade() -> None:
    op.create_index(
        NAME,
        "observations",
        ["user_id", "id", "given_label", "calibration_score"],
        sqlite_where=WHERE,
        postgresql_where=WHERE,
    )


def downgrade() -> None:
    op.drop_index(NAME, table_name="observations")

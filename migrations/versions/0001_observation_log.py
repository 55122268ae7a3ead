"""The observation log: stores, seeds, users and observations.

Revision ID: 0001
Revises:
Create Date: 2026-12-13
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0001"
down_revision = None
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        "adlstate_meta",
        sa.Column("key", sa.String(64), nullable=False),
        sa.Column("value", sa.Text, nullable=False),
        sa.PrimaryKeyConstraint("key", name="pk_adlstate_meta"),
    )
    op.create_table(
        "seeds",
        sa.Column("id", sa.Integer, autoincrement=True, nullable=False),
        sa.Column("created_at", sa.Float, nullable=False),
        sa.Column("dim", sa.Integer, nullable=False),
        sa.Column("n_joints", sa.Integer, nullable=False),
        sa.Column("m_min", sa.Float, nullable=False),
        sa.Column("m_max", sa.Float, nullable=False),
        sa.Column("note", sa.Text, server_default="", nullable=False),
        sa.PrimaryKeyConstraint("id", name="pk_seeds"),
    )
    op.create_table(
        "seed_embeddings",
        sa.Column("seed_id", sa.Integer, nullable=False),
        sa.Column("position", sa.Integer, nullable=False),
        sa.Column("label", sa.String(200), nullable=False),
        sa.Column("embedding", sa.LargeBinary, nullable=False),
        sa.Column("motion", sa.LargeBinary, nullable=False),
        sa.ForeignKeyConstraint(
            ["seed_id"], ["seeds.id"], name="fk_seed_embeddings_seed_id_seeds", ondelete="CASCADE"
        ),
        sa.PrimaryKeyConstraint("seed_id", "position", name="pk_seed_embeddings"),
    )
    op.create_table(
        "users",
        sa.Column("id", sa.Integer, autoincrement=True, nullable=False),
        sa.Column("name", sa.String(200), nullable=False),
        sa.Column("created_at", sa.Float, nullable=False),
        sa.PrimaryKeyConstraint("id", name="pk_users"),
        sa.UniqueConstraint("name", name="uq_users_name"),
        sqlite_autoincrement=True,
    )
    op.create_table(
        "observations",
        sa.Column("id", sa.Integer, autoincrement=True, nullable=False),
        sa.Column("user_id", sa.Integer, nullable=False),
        sa.Column("seed_id", sa.Integer, nullable=False),
        sa.Column("ts", sa.Float, nullable=False),
        sa.Column("embedding", sa.LargeBinary, nullable=False),
        sa.Column("motion", sa.LargeBinary, nullable=False),
        sa.Column("mean_motion", sa.Float, nullable=False),
        sa.Column("state", sa.SmallInteger, nullable=False),
        sa.Column("label", sa.String(200)),
        sa.Column("given_label", sa.String(200)),
        sa.Column("entered", sa.String(200)),
        sa.Column("s", sa.Float),
        sa.Column("d_min", sa.Float),
        sa.Column("d_k", sa.Float),
        sa.Column("var_k", sa.Float),
        sa.Column("score", sa.Float),
        sa.Column("p_value", sa.Float),
        sa.Column("t_unseen", sa.Float),
        sa.Column("t_atypical", sa.Float),
        sa.Column("n_calibration", sa.Integer),
        sa.ForeignKeyConstraint(
            ["user_id"], ["users.id"], name="fk_observations_user_id_users", ondelete="CASCADE"
        ),
        sa.ForeignKeyConstraint(["seed_id"], ["seeds.id"], name="fk_observations_seed_id_seeds"),
        sa.PrimaryKeyConstraint("id", name="pk_observations"),
        # ids are never reused, even after a user's data is deleted
        sqlite_autoincrement=True,
    )
    op.create_index("ix_observations_user_id_id", "observations", ["user_id", "id"])
    op.create_index("ix_observations_user_id_ts", "observations", ["user_id", "ts"])
    op.create_index("ix_observations_user_id_label_ts", "observations", ["user_id", "label", "ts"])
    op.create_index("ix_observations_user_id_entered", "observations", ["user_id", "entered"])
    op.bulk_insert(
        sa.table("adlstate_meta", sa.column("key", sa.String), sa.column("value", sa.Text)),
        [{"key": "application", "value": "adlstate"}],
    )


def downgrade() -> None:
    op.drop_table("observations")
    op.drop_table("users")
    op.drop_table("seed_embeddings")
    op.drop_table("seeds")
    op.drop_table("adlstate_meta")

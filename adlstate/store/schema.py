"""The store's tables (SQLAlchemy Core). Migrations in ``migrations/`` build them.

Embeddings and motion vectors are float32 little-endian blobs on every
backend, so that they round-trip bit-exactly. Timestamps are UTC seconds
since the epoch (float64): one index serves every calendar window, on
SQLite and PostgreSQL alike.
"""

from __future__ import annotations

import sqlalchemy as sa

from adlstate.state import STATES
from adlstate.validation import TIMESTAMP_MAX, TIMESTAMP_MIN

#: Names constraints and indexes predictably, so migrations can refer to them.
NAMING_CONVENTION = {
    "ix": "ix_%(table_name)s_%(column_0_N_name)s",
    "uq": "uq_%(table_name)s_%(column_0_N_name)s",
    "ck": "ck_%(table_name)s_%(constraint_name)s",
    "fk": "fk_%(table_name)s_%(column_0_name)s_%(referred_table_name)s",
    "pk": "pk_%(table_name)s",
}

metadata = sa.MetaData(naming_convention=NAMING_CONVENTION)

#: How each decision's state is stored in ``observations.state``, by state value
#: (the codes of :mod:`adlstate.state`, where they are written once).
STATE_CODES = {state.value: code for code, state in enumerate(STATES)}

#: What the store writes in the columns that have a range, [low, high): state
#: codes and timestamps (epoch seconds in the documented range).
STORED_RANGES: dict[str, tuple[float, float]] = {
    "state": (0, len(STATE_CODES)),
    "ts": (TIMESTAMP_MIN, TIMESTAMP_MAX),
}

#: Marks a database as an adlstate store; anything else is refused.
meta = sa.Table(
    "adlstate_meta",
    metadata,
    sa.Column("key", sa.String(64), primary_key=True),
    sa.Column("value", sa.Text, nullable=False),
)

seeds = sa.Table(
    "seeds",
    metadata,
    sa.Column("id", sa.Integer, primary_key=True, autoincrement=True),
    sa.Column("created_at", sa.Float, nullable=False),
    sa.Column("dim", sa.Integer, nullable=False),
    sa.Column("n_joints", sa.Integer, nullable=False),
    sa.Column("m_min", sa.Float, nullable=False),
    sa.Column("m_max", sa.Float, nullable=False),
    sa.Column("note", sa.Text, nullable=False, server_default=""),
)

seed_embeddings = sa.Table(
    "seed_embeddings",
    metadata,
    sa.Column(
        "seed_id", sa.Integer, sa.ForeignKey("seeds.id", ondelete="CASCADE"), primary_key=True
    ),
    sa.Column("position", sa.Integer, primary_key=True),
    sa.Column("label", sa.String(200), nullable=False),
    sa.Column("embedding", sa.LargeBinary, nullable=False),
    sa.Column("motion", sa.LargeBinary, nullable=False),
)

#: The decision's calibration scores of a seed (adlstate.population), computed
#: once when the seed is made: (kind "r", "b", "p" (the population's range of
#: r's few-shot draws), "o" (r of a user's own class, within subjects) or "g"
#: (the seed subject of each member, as codes; size 0), label, "" for the pool,
#: size).
seed_calibration = sa.Table(
    "seed_calibration",
    metadata,
    sa.Column(
        "seed_id", sa.Integer, sa.ForeignKey("seeds.id", ondelete="CASCADE"), primary_key=True
    ),
    sa.Column("kind", sa.String(8), primary_key=True),
    sa.Column("label", sa.String(200), primary_key=True),
    sa.Column("size", sa.Integer, primary_key=True),
    sa.Column("scores", sa.LargeBinary, nullable=False),  # float64 (r, o, b: sorted)
)

users = sa.Table(
    "users",
    metadata,
    sa.Column("id", sa.Integer, primary_key=True, autoincrement=True),
    sa.Column("name", sa.String(200), nullable=False, unique=True),
    sa.Column("created_at", sa.Float, nullable=False),
    sqlite_autoincrement=True,
)

#: The observation log: every decision, with what it was decided against.
observations = sa.Table(
    "observations",
    metadata,
    sa.Column("id", sa.Integer, primary_key=True, autoincrement=True),
    sa.Column("user_id", sa.Integer, sa.ForeignKey("users.id", ondelete="CASCADE"), nullable=False),
    sa.Column("seed_id", sa.Integer, sa.ForeignKey("seeds.id"), nullable=False),
    sa.Column("ts", sa.Float, nullable=False),
    sa.Column("embedding", sa.LargeBinary, nullable=False),
    sa.Column("motion", sa.LargeBinary, nullable=False),
    sa.Column("mean_motion", sa.Float, nullable=False),
    # the codes of adlstate.state (0 non_adl, 1 seen, 2 unseen, 3 atypical)
    sa.Column("state", sa.SmallInteger, nullable=False),
    sa.Column("label", sa.String(200)),  # the nearest known ADL
    sa.Column("given_label", sa.String(200)),  # enrolment / confirmation
    sa.Column("entered", sa.String(200)),  # the user's class it joined, if any
    sa.Column("s", sa.Float),
    sa.Column("d_min", sa.Float),
    sa.Column("d_k", sa.Float),
    sa.Column("var_k", sa.Float),
    sa.Column("n_k", sa.Integer),
    sa.Column("score", sa.Float),  # the calibrated nonconformity score
    sa.Column("p_value", sa.Float),
    sa.Column("t_unseen", sa.Float),
    sa.Column("t_atypical", sa.Float),
    sa.Column("n_calibration", sa.Integer),
    sa.Column("personal", sa.Boolean),  # calibrated on the user's own history
    sa.Column("calibration_score", sa.Float),  # labelled: score against own class
    sa.Column("off_span", sa.Float),  # b, when r > t_unseen (adlstate.decision)
    sa.Column("t_shape", sa.Float),
    sa.Column("lean", sa.Float),  # towards another ADL, when r > t_unseen
    sa.Column("t_lean", sa.Float),
    sa.Index("ix_observations_user_id_id", "user_id", "id"),
    sa.Index("ix_observations_user_id_ts", "user_id", "ts"),
    # covers the per-user trend aggregates (adlstate.trends)
    sa.Index(
        "ix_observations_user_id_label_ts_state_s_mean_motion",
        "user_id",
        "label",
        "ts",
        "state",
        "s",
        "mean_motion",
    ),
    # leads on time: covers the cohort trend aggregates over a period
    sa.Index(
        "ix_observations_ts_user_id_label_state_s_mean_motion",
        "ts",
        "user_id",
        "label",
        "state",
        "s",
        "mean_motion",
    ),
    sa.Index("ix_observations_user_id_entered", "user_id", "entered"),
    # a user's labelled scores, read when the user is loaded: only rows with one
    sa.Index(
        "ix_observations_user_id_id_given_label_calibration_score",
        "user_id",
        "id",
        "given_label",
        "calibration_score",
        sqlite_where=sa.text("calibration_score IS NOT NULL"),
        postgresql_where=sa.text("calibration_score IS NOT NULL"),
    ),
    sqlite_autoincrement=True,
)

#: Per-user class statistics, written in the same transaction as the
#: observation that changed them; ``adlstate verify`` recomputes them.
class_stats = sa.Table(
    "class_stats",
    metadata,
    sa.Column(
        "user_id", sa.Integer, sa.ForeignKey("users.id", ondelete="CASCADE"), primary_key=True
    ),
    sa.Column("label", sa.String(200), primary_key=True),
    sa.Column("n", sa.Integer, nullable=False),
    sa.Column("centroid", sa.LargeBinary, nullable=False),  # float64
    sa.Column("mean_distance", sa.Float, nullable=False),
    sa.Column("variance", sa.Float, nullable=False),
    sa.Column("last_observation", sa.Integer, nullable=False),
)

"""Alembic glue: the shipped migrations, applied in code on a shared connection."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

import sqlalchemy as sa
from alembic import command
from alembic.config import Config
from alembic.runtime.migration import MigrationContext
from alembic.script import ScriptDirectory


def script_location() -> str:
    """The folder of the migrations, inside the installed package."""
    return str(Path(str(resources.files("adlstate._migrations"))))


def _config(connection: sa.Connection | None = None) -> Config:
    config = Config()
    config.set_main_option("script_location", script_location())
    if connection is not None:
        config.attributes["connection"] = connection
    return config


def script() -> ScriptDirectory:
    return ScriptDirectory.from_config(_config())


def head() -> str:
    """The newest revision this version of adlstate knows."""
    revision = script().get_current_head()
    assert revision is not None
    return revision


def known_revisions() -> list[str]:
    """Every revision, oldest first."""
    return [r.revision for r in reversed(list(script().walk_revisions()))]


def current(connection: sa.Connection) -> str | None:
    """The revision the database is at, None when it has none."""
    return MigrationContext.configure(connection).get_current_revision()


def upgrade(connection: sa.Connection, revision: str = "head") -> None:
    """Upgrade the database on ``connection`` to ``revision``."""
    command.upgrade(_config(connection), revision)

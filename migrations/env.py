"""Alembic environment: adlstate applies migrations in code, on a connection it passes in."""

from __future__ import annotations

from alembic import context

from adlstate.store.schema import metadata

connection = context.config.attributes.get("connection")
if connection is None:
    raise RuntimeError(
        "adlstate applies its migrations in code: use adlstate.Store(url).upgrade() "
        "or the `adlstate db upgrade` command"
    )

context.configure(
    connection=connection,
    target_metadata=metadata,
    render_as_batch=connection.dialect.name == "sqlite",
    compare_type=True,
)
with context.begin_transaction():
    context.run_migrations()

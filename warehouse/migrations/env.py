"""Alembic environment: always run on the connection `warehouse.db.migrate` hands over."""

from __future__ import annotations

from alembic import context

from warehouse.tables import metadata

connection = context.config.attributes.get("connection")
if connection is None:
    raise RuntimeError("run migrations through `yard-warehouse migrate`, which supplies the connection")
context.configure(connection=connection, target_metadata=metadata, render_as_batch=True,
                  compare_type=True)
with context.begin_transaction():
    context.run_migrations()

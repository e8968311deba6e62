"""Alembic's entry point for lqrrepro's migrations.

lqrrepro runs the migrations itself (:mod:`lqrrepro.store.migrate`, ``lqrrepro db upgrade``) and hands
its open connection in ``config.attributes["connection"]``: the whole upgrade is one transaction under
the same lock as schema creation. For writing a new migration with the ``alembic`` command, see
docs/interfaces.md ("Schema changes").
"""

from __future__ import annotations

from alembic import context
from sqlalchemy import create_engine
from sqlalchemy.pool import NullPool

from lqrrepro.store.models import Base

config = context.config
connection = config.attributes.get("connection")
if connection is not None:
    context.configure(connection=connection, target_metadata=Base.metadata, render_as_batch=True)
    with context.begin_transaction():
        context.run_migrations()
else:  # the alembic command line: alembic -c lqrrepro/store/migrations/alembic.ini -x db=URL ...
    url = context.get_x_argument(as_dictionary=True).get("db") or config.get_main_option("sqlalchemy.url")
    engine = create_engine(url, poolclass=NullPool)
    with engine.begin() as conn:
        context.configure(connection=conn, target_metadata=Base.metadata, render_as_batch=True)
        with context.begin_transaction():
            context.run_migrations()
    engine.dispose()

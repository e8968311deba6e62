"""runs.grid_point: the sensitivity-grid point of a run (schema version 2).

Revision ID: 0002
Revises: 0001
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0002"
down_revision = "0001"
branch_labels = None
depends_on = None


def upgrade() -> None:
    # lqrrepro at commit 2994d63 created the column with schema version 1 (before this migration)
    if "grid_point" not in {c["name"] for c in sa.inspect(op.get_bind()).get_columns("runs")}:
        op.add_column("runs", sa.Column("grid_point", sa.Text, nullable=True))
    op.execute(sa.text("UPDATE schema_version SET version = 2"))


def downgrade() -> None:
    with op.batch_alter_table("runs") as batch:  # SQLite cannot drop a column in place before 3.35
        batch.drop_column("grid_point")
    op.execute(sa.text("UPDATE schema_version SET version = 1"))

"""attempts.cpu_model, cpu_isa, kernels: the CPU an attempt ran on and the kernels' code path (schema 3).

Revision ID: 0003
Revises: 0002
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0003"
down_revision = "0002"
branch_labels = None
depends_on = None

COLUMNS = (("cpu_model", 255), ("cpu_isa", 64), ("kernels", 128))


def upgrade() -> None:
    for name, length in COLUMNS:  # unknown (NULL) for attempts made before: their CPU was not recorded
        op.add_column("attempts", sa.Column(name, sa.String(length), nullable=True))
    op.execute(sa.text("UPDATE schema_version SET version = 3"))


def downgrade() -> None:
    with op.batch_alter_table("attempts") as batch:  # SQLite cannot drop a column in place before 3.35
        for name, _ in reversed(COLUMNS):
            batch.drop_column(name)
    op.execute(sa.text("UPDATE schema_version SET version = 2"))

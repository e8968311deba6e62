"""${message} (schema version N: set it below and in models.SCHEMA_VERSION / SCHEMA_REVISION).

Revision ID: ${up_revision}
Revises: ${down_revision | comma,n}
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = ${repr(up_revision)}
down_revision = ${repr(down_revision)}
branch_labels = ${repr(branch_labels)}
depends_on = ${repr(depends_on)}


def upgrade() -> None:
    ${upgrades if upgrades else "pass"}
    op.execute(sa.text("UPDATE schema_version SET version = N"))


def downgrade() -> None:
    ${downgrades if downgrades else "pass"}
    op.execute(sa.text("UPDATE schema_version SET version = N - 1"))

"""Baseline: the schema of lqrrepro before migrations (commit 6db1fa3, schema version 1).

A database made before migrations has exactly these tables and no ``alembic_version``; ``lqrrepro db
upgrade`` stamps it with this revision and upgrades it from here.

Revision ID: 0001
Revises:
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

from lqrrepro import __version__

revision = "0001"
down_revision = None
branch_labels = None
depends_on = None

RUN_STATES = ("queued", "running", "done", "failed", "cancelled")


def upgrade() -> None:
    version = op.create_table(
        "schema_version",
        sa.Column("schema_version_id", sa.Integer, primary_key=True),
        sa.Column("version", sa.Integer, nullable=False),
        sa.Column("created_by", sa.String(64), nullable=False),
    )
    op.create_table(
        "runs",
        sa.Column("run_id", sa.Integer, primary_key=True, autoincrement=True),
        sa.Column("run_key", sa.String(64), nullable=False),
        sa.Column("cohort_key", sa.String(64), nullable=False),
        sa.Column("recipe_name", sa.String(128), nullable=False),
        sa.Column("recipe_content", sa.Text, nullable=False),
        sa.Column("variant", sa.String(64), nullable=False),
        sa.Column("env", sa.String(32), nullable=False),
        sa.Column("seed", sa.Integer, nullable=False),
        sa.Column(
            "state", sa.Enum(*RUN_STATES, name="run_state", native_enum=False, length=16), nullable=False
        ),
        sa.Column("attempts", sa.Integer, nullable=False),
        sa.Column("max_attempts", sa.Integer, nullable=False),
        sa.Column("lease_token", sa.String(64)),
        sa.Column("lease_expires", sa.Float),
        sa.Column("heartbeat_at", sa.Float),
        sa.Column("worker", sa.String(128)),
        sa.Column("host", sa.String(255)),
        sa.Column("created_at", sa.Float, nullable=False),
        sa.Column("started_at", sa.Float),
        sa.Column("finished_at", sa.Float),
        sa.Column("last_error", sa.Text),
        sa.Column("test_index", sa.Integer),
        sa.Column("learning_episodes", sa.Integer),
        sa.Column("learning_steps", sa.Integer),
        sa.Column("learning_time", sa.Float),
        sa.UniqueConstraint("run_key"),
    )
    op.create_index("ix_runs_claim", "runs", ["state", "cohort_key", "run_id"])
    op.create_table(
        "test_episodes",
        sa.Column("test_episode_id", sa.Integer, primary_key=True, autoincrement=True),
        sa.Column("run_id", sa.Integer, sa.ForeignKey("runs.run_id", ondelete="CASCADE"), nullable=False),
        sa.Column("test_index", sa.Integer, nullable=False),
        sa.Column("learning_episodes", sa.Integer, nullable=False),
        sa.Column("learning_steps", sa.Integer, nullable=False),
        sa.Column("learning_time", sa.Float, nullable=False),
        sa.Column("return", sa.Float),
        sa.Column("steps", sa.Integer, nullable=False),
        sa.Column("jerk", sa.Float),
        sa.Column("wall_time", sa.Float),
        sa.Column("attempt", sa.Integer, nullable=False),
        sa.UniqueConstraint("run_id", "test_index"),
    )
    op.create_table(
        "traces",
        sa.Column("trace_id", sa.Integer, primary_key=True, autoincrement=True),
        sa.Column("run_id", sa.Integer, sa.ForeignKey("runs.run_id", ondelete="CASCADE"), nullable=False),
        sa.Column("test_index", sa.Integer, nullable=False),
        sa.Column("data", sa.Text, nullable=False),
        sa.UniqueConstraint("run_id", "test_index"),
    )
    op.create_table(
        "diagnostics",
        sa.Column("diagnostic_id", sa.Integer, primary_key=True, autoincrement=True),
        sa.Column("run_id", sa.Integer, sa.ForeignKey("runs.run_id", ondelete="CASCADE"), nullable=False),
        sa.Column("attempt", sa.Integer, nullable=False),
        sa.Column("data", sa.Text, nullable=False),
        sa.Column("written_at", sa.Float, nullable=False),
        sa.UniqueConstraint("run_id"),
    )
    op.create_table(
        "attempts",
        sa.Column("attempt_id", sa.Integer, primary_key=True, autoincrement=True),
        sa.Column("run_id", sa.Integer, sa.ForeignKey("runs.run_id", ondelete="CASCADE"), nullable=False),
        sa.Column("attempt", sa.Integer, nullable=False),
        sa.Column("lease_token", sa.String(64), nullable=False),
        sa.Column("outcome", sa.String(16), nullable=False),
        sa.Column("worker", sa.String(128), nullable=False),
        sa.Column("host", sa.String(255), nullable=False),
        sa.Column("device", sa.String(64), nullable=False),
        sa.Column("cohort_size", sa.Integer, nullable=False),
        sa.Column("resumed", sa.Boolean, nullable=False),
        sa.Column("lqrrepro_version", sa.String(32), nullable=False),
        sa.Column("git_commit", sa.String(64)),
        sa.Column("git_dirty", sa.Boolean),
        sa.Column("python_version", sa.String(32), nullable=False),
        sa.Column("torch_version", sa.String(64)),
        sa.Column("numpy_version", sa.String(32)),
        sa.Column("started_at", sa.Float, nullable=False),
        sa.Column("finished_at", sa.Float),
        sa.Column("error", sa.Text),
    )
    op.create_index("ix_attempts_run", "attempts", ["run_id"])
    op.create_index("ix_attempts_token", "attempts", ["lease_token"])
    op.bulk_insert(version, [{"schema_version_id": 1, "version": 1, "created_by": __version__}])


def downgrade() -> None:
    for table in ("attempts", "diagnostics", "traces", "test_episodes", "runs", "schema_version"):
        op.drop_table(table)

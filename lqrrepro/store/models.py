"""The experiment database schema (SQLAlchemy 2 typed models).

Tables are plural with ``<thing>_id`` keys. Every timestamp is **unix seconds on the database's
clock** (a float), never the worker's: leases expire by one clock even when hosts disagree, and the
values compare the same way on SQLite and PostgreSQL. JSON payloads (recipe content, traces,
diagnostics) are stored as text so that NaN and +-inf survive on PostgreSQL, whose ``json`` type
rejects them.
"""

from __future__ import annotations

import enum

from sqlalchemy import Boolean, Enum, Float, ForeignKey, Index, Integer, String, Text, UniqueConstraint
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column

SCHEMA_VERSION = 3
"""the schema's version: the number of the newest migration in ``store/migrations/versions``.

Every change to the tables below comes with a migration that sets ``schema_version.version`` to its
number (see docs/interfaces.md); a database with a larger version is refused."""
SCHEMA_REVISION = "0003"
"the Alembic revision of that newest migration (recorded in the ``alembic_version`` table)"


class RunState(enum.Enum):
    queued = "queued"
    running = "running"
    done = "done"
    failed = "failed"
    cancelled = "cancelled"


class Base(DeclarativeBase):
    pass


class SchemaVersionModel(Base):
    """One row: the schema version and the lqrrepro version that created the database."""

    __tablename__ = "schema_version"
    schema_version_id: Mapped[int] = mapped_column(Integer, primary_key=True)
    version: Mapped[int] = mapped_column(Integer, nullable=False)
    created_by: Mapped[str] = mapped_column(String(64), nullable=False)


class RunModel(Base):
    """One (recipe content, variant, task, seed): the unit of work and of the results."""

    __tablename__ = "runs"
    __table_args__ = (
        UniqueConstraint("run_key"),
        Index("ix_runs_claim", "state", "cohort_key", "run_id"),
    )
    run_id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    run_key: Mapped[str] = mapped_column(String(64), nullable=False)
    "Recipe.run_key(variant, env, seed): a hash of everything that decides the result"
    cohort_key: Mapped[str] = mapped_column(String(64), nullable=False)
    "Recipe.cohort_key(variant, env): runs sharing it may train together in lockstep"
    recipe_name: Mapped[str] = mapped_column(String(128), nullable=False)
    recipe_content: Mapped[str] = mapped_column(Text, nullable=False)
    "the whole recipe as JSON (Recipe.to_dict()), enough to rebuild it on any host"
    grid_point: Mapped[str | None] = mapped_column(Text)
    "the sensitivity-grid point as JSON {dotted recipe key: value}; null for a recipe's own values"
    variant: Mapped[str] = mapped_column(String(64), nullable=False)
    env: Mapped[str] = mapped_column(String(32), nullable=False)
    seed: Mapped[int] = mapped_column(Integer, nullable=False)
    state: Mapped[RunState] = mapped_column(
        Enum(RunState, name="run_state", native_enum=False, length=16), nullable=False
    )
    attempts: Mapped[int] = mapped_column(Integer, nullable=False, default=0)
    "claims that counted (a clean release on Ctrl-C gives its attempt back)"
    max_attempts: Mapped[int] = mapped_column(Integer, nullable=False)
    lease_token: Mapped[str | None] = mapped_column(String(64))
    lease_expires: Mapped[float | None] = mapped_column(Float)
    heartbeat_at: Mapped[float | None] = mapped_column(Float)
    worker: Mapped[str | None] = mapped_column(String(128))
    host: Mapped[str | None] = mapped_column(String(255))
    created_at: Mapped[float] = mapped_column(Float, nullable=False)
    started_at: Mapped[float | None] = mapped_column(Float)
    finished_at: Mapped[float | None] = mapped_column(Float)
    last_error: Mapped[str | None] = mapped_column(Text)
    test_index: Mapped[int | None] = mapped_column(Integer)
    "progress: the last test episode written"
    learning_episodes: Mapped[int | None] = mapped_column(Integer)
    learning_steps: Mapped[int | None] = mapped_column(Integer)
    learning_time: Mapped[float | None] = mapped_column(Float)
    "progress: simulated seconds of learning at the last test episode"


class TestEpisodeModel(Base):
    """One greedy test episode of a run (a TestRecord)."""

    __tablename__ = "test_episodes"
    __test__ = False  # not a pytest class
    __table_args__ = (UniqueConstraint("run_id", "test_index"),)
    test_episode_id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    run_id: Mapped[int] = mapped_column(ForeignKey("runs.run_id", ondelete="CASCADE"), nullable=False)
    test_index: Mapped[int] = mapped_column(Integer, nullable=False)
    learning_episodes: Mapped[int] = mapped_column(Integer, nullable=False)
    learning_steps: Mapped[int] = mapped_column(Integer, nullable=False)
    learning_time: Mapped[float] = mapped_column(Float, nullable=False)
    return_: Mapped[float | None] = mapped_column("return", Float)
    steps: Mapped[int] = mapped_column(Integer, nullable=False)
    jerk: Mapped[float | None] = mapped_column(Float)
    wall_time: Mapped[float | None] = mapped_column(Float)
    attempt: Mapped[int] = mapped_column(Integer, nullable=False)
    "the run's attempt that wrote the row (a resumed attempt overwrites what it re-tests)"


class TraceModel(Base):
    """The full trajectory of one test episode, as JSON ``{name: [values per step]}``."""

    __tablename__ = "traces"
    __table_args__ = (UniqueConstraint("run_id", "test_index"),)
    trace_id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    run_id: Mapped[int] = mapped_column(ForeignKey("runs.run_id", ondelete="CASCADE"), nullable=False)
    test_index: Mapped[int] = mapped_column(Integer, nullable=False)
    data: Mapped[str] = mapped_column(Text, nullable=False)


class DiagnosticModel(Base):
    """Learner diagnostics of a run (the latest write wins), as JSON."""

    __tablename__ = "diagnostics"
    __table_args__ = (UniqueConstraint("run_id"),)
    diagnostic_id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    run_id: Mapped[int] = mapped_column(ForeignKey("runs.run_id", ondelete="CASCADE"), nullable=False)
    attempt: Mapped[int] = mapped_column(Integer, nullable=False)
    data: Mapped[str] = mapped_column(Text, nullable=False)
    written_at: Mapped[float] = mapped_column(Float, nullable=False)


class AttemptModel(Base):
    """Provenance of one claim of one run: who ran it, with what, and how it ended."""

    __tablename__ = "attempts"
    __table_args__ = (Index("ix_attempts_run", "run_id"), Index("ix_attempts_token", "lease_token"))
    attempt_id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    run_id: Mapped[int] = mapped_column(ForeignKey("runs.run_id", ondelete="CASCADE"), nullable=False)
    attempt: Mapped[int] = mapped_column(Integer, nullable=False)
    "runs.attempts right after the claim"
    lease_token: Mapped[str] = mapped_column(String(64), nullable=False)
    outcome: Mapped[str] = mapped_column(String(16), nullable=False)
    "running, done, failed, released (Ctrl-C), lost (lease reclaimed), cancelled"
    worker: Mapped[str] = mapped_column(String(128), nullable=False)
    host: Mapped[str] = mapped_column(String(255), nullable=False)
    device: Mapped[str] = mapped_column(String(64), nullable=False)
    cohort_size: Mapped[int] = mapped_column(Integer, nullable=False)
    resumed: Mapped[bool] = mapped_column(Boolean, nullable=False, default=False)
    "the run continued from a checkpoint of an earlier attempt"
    lqrrepro_version: Mapped[str] = mapped_column(String(32), nullable=False)
    git_commit: Mapped[str | None] = mapped_column(String(64))
    git_dirty: Mapped[bool | None] = mapped_column(Boolean)
    python_version: Mapped[str] = mapped_column(String(32), nullable=False)
    torch_version: Mapped[str | None] = mapped_column(String(64))
    numpy_version: Mapped[str | None] = mapped_column(String(32))
    cpu_model: Mapped[str | None] = mapped_column(String(255))
    "the CPU's model name (lqrrepro.kernels.cpu_model); NULL before schema 3"
    cpu_isa: Mapped[str | None] = mapped_column(String(64))
    "its vector instruction sets, e.g. ``avx2 avx512`` (lqrrepro.kernels.cpu_isa)"
    kernels: Mapped[str | None] = mapped_column(String(128))
    "the libraries' code path in effect, e.g. ``avx2 mkl=AVX2 aten=AVX2 numpy=X86_V3``"
    started_at: Mapped[float] = mapped_column(Float, nullable=False)
    finished_at: Mapped[float | None] = mapped_column(Float)
    error: Mapped[str | None] = mapped_column(Text)

"""Schema versions and upgrades: lqrrepro's Alembic migrations (``store/migrations``), run in process.

Every schema decision is here: :func:`prepare_database` (each ``Store.open``: check the version, create
the tables of a new database), :func:`check_schema` (refuse a newer or not yet upgraded one) and
:func:`upgrade` (``lqrrepro db upgrade``). It builds on :mod:`lqrrepro.store.engine`, never the reverse.

Two records say which schema a database has, and both are written by every migration:

* ``schema_version.version``: an integer, the number of the newest migration applied (1 for the
  baseline). lqrrepro before migrations (<= commit 6db1fa3) already refuses a database whose number is
  larger than its own, so a database upgraded here is refused by every older lqrrepro with a clear line;
* ``alembic_version.version_num``: Alembic's revision (``"0001"``, ``"0002"``, ...), absent in a
  database made before migrations; such a database is at revision 0001 (its tables are the baseline's).

An older schema is never upgraded behind the user's back: opening it names ``lqrrepro db upgrade``
(an upgrade is one way: the lqrrepro that wrote the database refuses it afterwards). The upgrade is one
transaction, taken under the same lock as schema creation, so concurrent ``db upgrade`` calls and
starting workers see either the old schema or the new one.
"""

from __future__ import annotations

import shutil
import sqlite3
import time
from dataclasses import dataclass
from pathlib import Path

from sqlalchemy import Connection, Engine, inspect, select, text
from sqlalchemy.engine import URL
from sqlalchemy.exc import IntegrityError, OperationalError, SQLAlchemyError

from lqrrepro import __version__
from lqrrepro.store.engine import (
    check_local_filesystem,
    display_url,
    make_engine,
    parse_url,
    sqlite_path,
    translate,
)
from lqrrepro.store.errors import DatabaseUnavailable, SchemaTooNew, SchemaTooOld
from lqrrepro.store.models import SCHEMA_REVISION, SCHEMA_VERSION, Base, SchemaVersionModel

MIGRATIONS = Path(__file__).resolve().parent / "migrations"
BASELINE_REVISION = "0001"
"the revision of a database made before migrations (schema version 1)"
SCHEMA_LOCK_KEY = 0x6C717272  # "lqrr": the PostgreSQL advisory lock that serialises schema changes


@dataclass(frozen=True)
class SchemaState:
    """What a database says about its schema."""

    version: int | None
    "schema_version.version; None when there are no lqrrepro tables"
    revision: str | None
    "alembic_version.version_num; None before migrations (or without tables)"
    created_by: str | None
    "the lqrrepro version that created the database"

    @property
    def empty(self) -> bool:
        return self.version is None

    @property
    def current(self) -> bool:
        return self.version == SCHEMA_VERSION and self.revision == SCHEMA_REVISION


@dataclass(frozen=True)
class UpgradeReport:
    before: SchemaState
    after: SchemaState
    backup: Path | None
    "the copy of a SQLite file taken before the upgrade"


def lock_schema(conn: Connection) -> None:
    """PostgreSQL: serialise schema creation and upgrades (SQLite's BEGIN IMMEDIATE already does)."""
    if conn.dialect.name == "postgresql":
        conn.execute(text("SELECT pg_advisory_xact_lock(:k)"), {"k": SCHEMA_LOCK_KEY})


def schema_state(conn: Connection) -> SchemaState:
    insp = inspect(conn)
    if not insp.has_table(SchemaVersionModel.__tablename__):
        return SchemaState(None, None, None)
    row = conn.execute(select(SchemaVersionModel.version, SchemaVersionModel.created_by)).first()
    revision = None
    if insp.has_table("alembic_version"):
        revision = conn.execute(text("SELECT version_num FROM alembic_version")).scalar()
    if row is None:
        return SchemaState(None, revision, None)
    return SchemaState(int(row.version), revision, row.created_by)


def _script():  # noqa: ANN202 - alembic's ScriptDirectory, imported lazily (alembic is slow to import)
    from alembic.script import ScriptDirectory

    return ScriptDirectory(str(MIGRATIONS))


def known_revisions() -> set[str]:
    return {s.revision for s in _script().walk_revisions()}


def _describe(state: SchemaState) -> str:
    rev = f"revision {state.revision}" if state.revision else "made before migrations"
    by = f", created by lqrrepro {state.created_by}" if state.created_by else ""
    return f"schema version {state.version} ({rev}{by})"


def is_newer(state: SchemaState) -> bool:
    """Made or upgraded by a newer lqrrepro: a larger version, or a revision unknown here."""
    if state.version is not None and state.version > SCHEMA_VERSION:
        return True
    return state.revision not in (None, SCHEMA_REVISION) and state.revision not in known_revisions()


def check_schema(state: SchemaState, where: str) -> None:
    """Refuse a database this lqrrepro cannot use: a newer schema, or an older one not yet upgraded."""
    if state.current:
        return
    if is_newer(state):
        raise SchemaTooNew(
            f"database {where} has {_describe(state)}, newer than this lqrrepro {__version__} understands "
            f"({SCHEMA_VERSION}); upgrade lqrrepro (pip install -U lqrrepro) or use another --db"
        )
    raise SchemaTooOld(
        f"database {where} has {_describe(state)}; this lqrrepro {__version__} needs schema version "
        f"{SCHEMA_VERSION}: upgrade it with lqrrepro --db {where} db upgrade"
    )


def _alembic_config(conn: Connection):  # noqa: ANN202 - alembic.config.Config
    from alembic.config import Config

    cfg = Config()
    cfg.set_main_option("script_location", str(MIGRATIONS))
    cfg.attributes["connection"] = conn
    return cfg


def create_schema(conn: Connection) -> None:
    """Make the tables of an empty database from the models and record the newest revision.

    That is what running every migration gives (Alembic's recommended way to start a database; the
    tests check both are the same schema), without importing Alembic on every first ``queue``.
    """
    Base.metadata.create_all(conn)
    conn.execute(
        text(
            "CREATE TABLE alembic_version (version_num VARCHAR(32) NOT NULL, "
            "CONSTRAINT alembic_version_pkc PRIMARY KEY (version_num))"
        )
    )
    conn.execute(text("INSERT INTO alembic_version (version_num) VALUES (:r)"), {"r": SCHEMA_REVISION})
    conn.execute(
        SchemaVersionModel.__table__.insert().values(
            schema_version_id=1, version=SCHEMA_VERSION, created_by=__version__
        )
    )


def prepare_database(u: URL, engine: Engine, *, create: bool) -> None:
    """Check the schema version and, if ``create``, create the tables (safe under concurrent starts).

    Nothing is written when the database is refused: a newer schema, or an older one that needs
    ``lqrrepro db upgrade`` (:func:`upgrade`), is detected before any DDL.
    """
    where = display_url(u)
    path = sqlite_path(u)
    if path is not None:
        if not path.exists() and not create:
            raise DatabaseUnavailable(f"no database at {path}; queue runs first: lqrrepro --db {where} queue")
        if not path.parent.is_dir():
            raise DatabaseUnavailable(
                f"cannot create database {path}: directory {path.parent} does not exist"
            )
        check_local_filesystem(path)
    for attempt in range(5):
        try:
            with engine.begin() as conn:
                lock_schema(conn)
                state = schema_state(conn)
                if not state.empty:
                    check_schema(state, where)
                    return
                if not create:
                    raise DatabaseUnavailable(
                        f"database {where} has no lqrrepro tables; queue runs first: "
                        f"lqrrepro --db {where} queue"
                    )
                create_schema(conn)
            return
        except (IntegrityError, OperationalError) as e:
            # Another process created the schema between our check and our CREATE: look again.
            if attempt == 4 or "already exists" not in str(e) and "UNIQUE" not in str(e).upper():
                raise translate(e, where) from e
            time.sleep(0.05 * (attempt + 1))
        except SQLAlchemyError as e:
            raise translate(e, where) from e


def _backup_sqlite(path: Path, version: int | None) -> Path:
    """A consistent copy of a SQLite file (the online backup API: safe while workers write)."""
    stamp = time.strftime("%Y%m%d-%H%M%S")
    dest = path.with_name(f"{path.name}.schema{version}-{stamp}.bak")
    free = shutil.disk_usage(path.parent).free
    if free < 2 * path.stat().st_size:
        raise DatabaseUnavailable(
            f"cannot back up {path} before the upgrade: {free // 2**20} MiB free beside it, it needs "
            f"{path.stat().st_size // 2**20} MiB; free some space first"
        )
    src = sqlite3.connect(path)
    try:
        dst = sqlite3.connect(dest)
        try:
            src.backup(dst)
        finally:
            dst.close()
    finally:
        src.close()
    return dest


def upgrade(engine: Engine, u: URL, where: str, *, backup: bool = True) -> UpgradeReport:
    """Upgrade the database to this lqrrepro's schema (a no-op when it is current).

    A SQLite file is first copied beside itself (``NAME.schemaN-DATE.bak``) unless ``backup`` is false.
    A database newer than this lqrrepro, or one without lqrrepro tables, is refused before any write.
    """
    from alembic import command

    with engine.connect() as conn:
        before = schema_state(conn)
        conn.rollback()
    if before.empty:
        raise DatabaseUnavailable(
            f"database {where} has no lqrrepro tables, nothing to upgrade; queue runs first: "
            f"lqrrepro --db {where} queue"
        )
    try:
        check_schema(before, where)
    except SchemaTooOld:
        pass
    else:
        return UpgradeReport(before, before, None)
    path = sqlite_path(u)
    copy = _backup_sqlite(path, before.version) if backup and path is not None else None
    with engine.begin() as conn:
        lock_schema(conn)
        state = schema_state(conn)  # again, under the lock: another upgrade may have run meanwhile
        if not state.current:
            cfg = _alembic_config(conn)
            if state.revision is None:
                if state.version != 1:
                    raise SchemaTooOld(
                        f"database {where} has {_describe(state)} but no migration revision; "
                        "only schema version 1 can be upgraded from there"
                    )
                command.stamp(cfg, BASELINE_REVISION)
            command.upgrade(cfg, "head")
        after = schema_state(conn)
    return UpgradeReport(before, after, copy)


def _open_engine(url: str) -> tuple[URL, Engine, str]:
    u = parse_url(url)
    where = display_url(u)
    path = sqlite_path(u)
    if path is not None:
        if not path.exists():
            raise DatabaseUnavailable(f"no database at {path}; queue runs first: lqrrepro --db {where} queue")
        check_local_filesystem(path)
    return u, make_engine(u), where


def database_schema(url: str) -> SchemaState:
    """The schema state of the database at ``url`` (any version; nothing is written)."""
    _, engine, where = _open_engine(url)
    try:
        with engine.connect() as conn:
            return schema_state(conn)
    except SQLAlchemyError as e:
        raise translate(e, where) from e
    finally:
        engine.dispose()


def upgrade_database(url: str, *, backup: bool = True) -> UpgradeReport:
    """``lqrrepro db upgrade``: :func:`upgrade` the database at ``url``."""
    u, engine, where = _open_engine(url)
    try:
        return upgrade(engine, u, where, backup=backup)
    except SQLAlchemyError as e:
        raise translate(e, where) from e
    finally:
        engine.dispose()

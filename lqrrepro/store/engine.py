"""Opening a database: URL checks, SQLite settings, error translation and the session scope.

SQLite is configured for several writer processes on one machine: WAL, ``busy_timeout`` of 30 s,
``synchronous=NORMAL``, and every transaction started with ``BEGIN IMMEDIATE`` so that a reader never
has to upgrade to a writer lock mid-transaction (the upgrade is what fails with "database is locked"
regardless of the busy timeout). A SQLite file on a network filesystem is refused.

The schema (its check, creation and upgrades) is :mod:`lqrrepro.store.migrate`'s, which builds on this
module; nothing here imports it.
"""

from __future__ import annotations

import shutil
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from sqlalchemy import Engine, create_engine, event
from sqlalchemy.engine import URL, make_url
from sqlalchemy.exc import (
    ArgumentError,
    DBAPIError,
    NoSuchModuleError,
    OperationalError,
    SQLAlchemyError,
)
from sqlalchemy.orm import Session, sessionmaker
from sqlalchemy.pool import NullPool

from lqrrepro.store.errors import (
    BadDatabaseUrl,
    DatabaseUnavailable,
    NetworkFilesystem,
    StoreError,
)

SQLITE_BUSY_TIMEOUT_MS = 30_000
DISK_FULL_BYTES = 1 << 20
"less free space than this beside a SQLite file that fails with a disk I/O error: the disk is full"
NETWORK_FS_TYPES = frozenset(
    {
        "nfs",
        "nfs4",
        "cifs",
        "smb",
        "smb2",
        "smb3",
        "smbfs",
        "fuse.sshfs",
        "sshfs",
        "afs",
        "ceph",
        "glusterfs",
        "fuse.glusterfs",
        "lustre",
        "gpfs",
        "beegfs",
        "fuse.s3fs",
        "davfs",
        "fuse.rclone",
    }
)


def parse_url(url: str) -> URL:
    """``--db`` as a SQLAlchemy URL; only SQLite and PostgreSQL are accepted."""
    try:
        u = make_url(url)
    except ArgumentError:
        raise BadDatabaseUrl(
            f"--db {url!r} is not a database URL; use sqlite:///PATH.db or "
            "postgresql+psycopg://USER@HOST:PORT/DBNAME"
        ) from None
    if u.get_backend_name() not in ("sqlite", "postgresql"):
        raise BadDatabaseUrl(
            f"--db {url!r}: backend {u.get_backend_name()!r} is not supported; use sqlite:///PATH.db or "
            "postgresql+psycopg://USER@HOST:PORT/DBNAME"
        )
    if u.get_backend_name() == "sqlite" and u.database in (None, "", ":memory:"):
        raise BadDatabaseUrl(f"--db {url!r}: an in-memory SQLite database cannot be shared; give a file path")
    return u


def display_url(u: URL) -> str:
    return u.render_as_string(hide_password=True)


def filesystem_type(path: Path, mounts_file: str = "/proc/mounts") -> str | None:
    """The type of the filesystem holding ``path`` (longest matching mount point), or None if unknown."""
    try:
        lines = Path(mounts_file).read_text().splitlines()
    except OSError:
        return None
    target = str(path.resolve())
    best, best_type = "", None
    for line in lines:
        fields = line.split()
        if len(fields) < 3:
            continue
        mount = fields[1].replace("\\040", " ")
        inside = target == mount or target.startswith(mount.rstrip("/") + "/")
        if inside and len(mount) >= len(best):
            best, best_type = mount, fields[2]
    return best_type


def check_local_filesystem(db_file: Path, mounts_file: str = "/proc/mounts") -> None:
    """Refuse a SQLite file on a network filesystem, where file locks are not reliable."""
    fs = filesystem_type(db_file.parent, mounts_file)
    if fs is not None and (fs in NETWORK_FS_TYPES or fs.split(".")[0] in ("nfs", "cifs", "smb")):
        raise NetworkFilesystem(
            f"SQLite database {db_file} is on a network filesystem ({fs}), where its locks are unreliable; "
            "use a local file, or PostgreSQL to share a queue: --db postgresql+psycopg://USER@HOST/DBNAME"
        )


def make_engine(u: URL) -> Engine:
    """An engine for ``u`` with the SQLite settings above; no connection is made yet."""
    try:
        if u.get_backend_name() == "sqlite":
            busy_ms = sqlite_busy_timeout_ms(u)
            engine = create_engine(
                u.difference_update_query(["timeout"]),
                connect_args={"timeout": busy_ms / 1000},
                poolclass=NullPool,
            )
            _configure_sqlite(engine, busy_ms)
        else:
            # No pool: a connection lives for one short transaction, so a server serves as many
            # workers as it has connections for their *concurrent* transactions, not for the workers.
            engine = create_engine(u, connect_args={"connect_timeout": 10}, poolclass=NullPool)
    except ImportError as e:
        raise BadDatabaseUrl(
            f"--db {display_url(u)}: its driver is not installed ({e}); for PostgreSQL use "
            "postgresql+psycopg://... with pip install 'lqrrepro[postgres]'"
        ) from None
    except (ArgumentError, NoSuchModuleError) as e:
        raise BadDatabaseUrl(f"--db {display_url(u)}: {_one_line(e)}") from None
    return engine


def sqlite_busy_timeout_ms(u: URL) -> int:
    """The busy timeout of a SQLite URL: ``?timeout=SECONDS`` (SQLite's own name), else 30 s."""
    raw = u.query.get("timeout")
    if raw is None:
        return SQLITE_BUSY_TIMEOUT_MS
    try:
        seconds = float(raw if isinstance(raw, str) else raw[-1])
    except ValueError:
        seconds = -1.0
    if not seconds >= 0:
        raise BadDatabaseUrl(
            f"--db {display_url(u)}: timeout={raw!r} is not a number of seconds >= 0 "
            "(the SQLite busy timeout)"
        )
    return int(seconds * 1000)


def _configure_sqlite(engine: Engine, busy_ms: int) -> None:
    @event.listens_for(engine, "connect")
    def _connect(dbapi_connection: Any, _record: Any) -> None:
        # Leave transaction control to the "begin" hook below (pysqlite's own BEGIN is DEFERRED).
        dbapi_connection.isolation_level = None
        cur = dbapi_connection.cursor()
        cur.execute(f"PRAGMA busy_timeout = {busy_ms}")
        for _ in range(50):
            try:
                cur.execute("PRAGMA journal_mode = WAL")
                break
            except Exception as e:  # the first switch to WAL needs a moment alone with the file
                if "locked" not in str(e):
                    raise
                time.sleep(0.1)
        cur.execute("PRAGMA synchronous = NORMAL")
        cur.execute("PRAGMA foreign_keys = ON")
        cur.close()

    @event.listens_for(engine, "begin")
    def _begin(conn: Any) -> None:
        mode = conn.get_execution_options().get("sqlite_begin", "IMMEDIATE")
        conn.exec_driver_sql(f"BEGIN {mode}")


def _one_line(e: BaseException) -> str:
    orig = getattr(e, "orig", None)
    msg = str(orig if orig is not None else e).strip()
    return msg.splitlines()[0] if msg else type(e).__name__


def translate(e: SQLAlchemyError, where: str) -> StoreError:
    """A SQLAlchemy error as a one-line domain error.

    :class:`DatabaseUnavailable` (the worker's retry waits it out) for what passes: a lost or refused
    connection, a SQLite lock held past the busy timeout, a full disk. ``StoreError`` for the rest.
    """
    msg = _one_line(e)
    if isinstance(e, OperationalError) or isinstance(e, DBAPIError) and e.connection_invalidated:
        if "locked" in msg:
            busy_s = _busy_timeout_of(where) / 1000
            return DatabaseUnavailable(
                f"database {where} stayed locked longer than its busy timeout ({busy_s:g} s): another "
                f"process holds its write lock ({msg}); if that is a tool (sqlite3, a backup), let it "
                "finish; if it is many workers, use PostgreSQL (--db postgresql+psycopg://...)"
            )
        if "full" in msg or "No space left" in msg or "disk I/O error" in msg and _sqlite_disk_full(where):
            return DatabaseUnavailable(
                f"database {where}: its disk is full ({msg}); free space there and run the command again "
                "(nothing written before is lost; running runs resume from their checkpoints)"
            )
        return DatabaseUnavailable(f"cannot use database {where}: {msg}")
    return StoreError(f"database {where}: {msg}")


def _sqlite_disk_full(where: str) -> bool:
    """The disk of a SQLite file has (next to) no space left: SQLite may report that as an I/O error."""
    try:
        path = sqlite_path(make_url(where))
        return path is not None and shutil.disk_usage(path.parent).free < DISK_FULL_BYTES
    except (ArgumentError, OSError):
        return False


def _busy_timeout_of(where: str) -> int:
    try:
        return sqlite_busy_timeout_ms(make_url(where))
    except (ArgumentError, BadDatabaseUrl):
        return SQLITE_BUSY_TIMEOUT_MS


@contextmanager
def session_scope(factory: sessionmaker[Session], where: str) -> Iterator[Session]:
    """Yield a session; commit on success, roll back on error, always close (Optuna style)."""
    session = factory()
    try:
        yield session
        session.commit()
    except SQLAlchemyError as e:
        session.rollback()
        raise translate(e, where) from e
    except BaseException:
        session.rollback()
        raise
    finally:
        session.close()


def sqlite_path(u: URL) -> Path | None:
    return Path(u.database).expanduser() if u.get_backend_name() == "sqlite" and u.database else None


def absolute_url(url: str) -> str:
    """``url`` with a relative (or ``~``) SQLite path made absolute: a batch task or another process may start
    in another directory. Any other URL is returned as it is."""
    u = make_url(url)
    path = sqlite_path(u)
    if path is None or u.database == ":memory:":
        return url
    return u.set(database=str(path.resolve())).render_as_string(hide_password=False)

"""Errors of the experiment database. Each is one line that names the database and the way out."""

from __future__ import annotations

from lqrrepro.errors import LqrreproError


class StoreError(LqrreproError):
    """The database cannot be opened or refused an operation."""


class BadDatabaseUrl(StoreError):
    """``--db`` is not a URL SQLAlchemy understands, or names an unsupported backend."""


class DatabaseUnavailable(StoreError):
    """The server cannot be reached, the file cannot be opened, or there is no lqrrepro schema."""


class SchemaTooNew(StoreError):
    """The database was written by a newer lqrrepro."""


class SchemaTooOld(StoreError):
    """The database was written by an older lqrrepro and needs ``lqrrepro db upgrade``."""


class NetworkFilesystem(StoreError):
    """A SQLite file on NFS/SMB/sshfs: its locks are unreliable there."""


class UnknownSelection(StoreError):
    """A filter names a variant or task that is not in the recipe."""


class BadExport(StoreError):
    """A directory that cannot be imported or read (not an export, newer format, missing file, bad value)."""

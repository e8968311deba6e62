"""What every command reads from the top-level options: the database URL (``--db`` / ``LQRREPRO_DB``)."""

from __future__ import annotations

from dataclasses import dataclass

import typer

DEFAULT_DB = "sqlite:///lqrrepro.db"


@dataclass(frozen=True)
class AppContext:
    db_url: str


def db_url(ctx: typer.Context) -> str:
    """The --db URL of the running command."""
    obj = ctx.find_root().obj
    return obj.db_url if isinstance(obj, AppContext) else DEFAULT_DB

"""What every command reads from the top-level options: the database URL (``--db`` / ``LQRREPRO_DB``), and
where the analysis commands read runs from (the database or ``--from-export``)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import typer

if TYPE_CHECKING:
    from lqrrepro.store.frames import Results

DEFAULT_DB = "sqlite:///lqrrepro.db"


@dataclass(frozen=True)
class AppContext:
    db_url: str


def db_url(ctx: typer.Context) -> str:
    """The --db URL of the running command."""
    obj = ctx.find_root().obj
    return obj.db_url if isinstance(obj, AppContext) else DEFAULT_DB


def results(ctx: typer.Context, from_export: list[Path] | None) -> Results:
    """Where an analysis command reads runs: the ``--from-export DIR`` directories when given (read as
    one), else the --db database."""
    from lqrrepro.store.frames import open_results

    return open_results(db_url(ctx), from_export)

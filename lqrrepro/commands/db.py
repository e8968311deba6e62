"""``lqrrepro db version`` and ``lqrrepro db upgrade``: the schema of a results database."""

from __future__ import annotations

import typer

from lqrrepro import __version__
from lqrrepro.commands._context import db_url
from lqrrepro.store.engine import display_url, parse_url
from lqrrepro.store.migrate import SchemaState, database_schema, is_newer, upgrade_database
from lqrrepro.store.models import SCHEMA_REVISION, SCHEMA_VERSION

db_app = typer.Typer(
    help="The database's schema: which version it has, and upgrading it to this lqrrepro's.",
    no_args_is_help=True,
)


def _schema(state: SchemaState) -> str:
    rev = f"revision {state.revision}" if state.revision else "no revision: made before migrations"
    by = f", created by lqrrepro {state.created_by}" if state.created_by else ""
    return f"schema version {state.version} ({rev}{by})"


@db_app.command("version")
def version(ctx: typer.Context) -> None:
    """Print the database's schema version and whether this lqrrepro can use it as it is.

    Example:

    \b
        lqrrepro --db sqlite:///lqrrepro.db db version
    """
    url = db_url(ctx)
    where = display_url(parse_url(url))
    state = database_schema(url)
    if state.empty:
        typer.echo(f"{where}: no lqrrepro tables (queue runs to create them)")
        return
    if state.current:
        verdict = f"current for lqrrepro {__version__}"
    elif is_newer(state):
        verdict = f"newer than lqrrepro {__version__} understands ({SCHEMA_VERSION}): upgrade lqrrepro"
    else:
        verdict = (
            f"lqrrepro {__version__} needs schema version {SCHEMA_VERSION} (revision {SCHEMA_REVISION}): "
            f"lqrrepro --db {where} db upgrade"
        )
    typer.echo(f"{where}: {_schema(state)}; {verdict}")


@db_app.command("upgrade")
def upgrade(
    ctx: typer.Context,
    backup: bool = typer.Option(
        True, "--backup/--no-backup", help="SQLite: copy the file beside itself before upgrading"
    ),
) -> None:
    """Upgrade the database's schema to this lqrrepro's, in one transaction (nothing is lost).

    Afterwards an older lqrrepro refuses the database: upgrade every host of a shared queue. Workers
    may keep running during the upgrade; a worker that opens the database later needs this lqrrepro.

    Example:

    \b
        lqrrepro --db sqlite:///lqrrepro.db db upgrade
    """
    url = db_url(ctx)
    where = display_url(parse_url(url))
    report = upgrade_database(url, backup=backup)
    if report.before == report.after:
        typer.echo(f"{where}: already at {_schema(report.after)}; nothing to do")
        return
    saved = f"; the old file is kept as {report.backup}" if report.backup else ""
    typer.echo(f"Upgraded {where} from {_schema(report.before)} to {_schema(report.after)}{saved}")

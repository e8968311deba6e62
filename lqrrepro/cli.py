"""The lqrrepro command line: parse, call one library function, render.

Every domain error (``LqrreproError``) raised below the CLI becomes one line on stderr and exit
code 2, in one place (:class:`_Group`), so users never see a traceback for their own mistakes.
Commands register themselves from the modules in ``lqrrepro/commands/``.
"""

from __future__ import annotations

from dataclasses import dataclass

import typer
from typer.core import TyperGroup

from lqrrepro import __version__
from lqrrepro.errors import LqrreproError

DEFAULT_DB = "sqlite:///lqrrepro.db"
_COMMAND_ORDER = (
    "queue",
    "work",
    "status",
    "retry",
    "cancel",
    "export",
    "run",
    "rollout",
    "variants",
    "table",
    "compare",
    "sensitivity",
    "figures",
    "db",
)


class _Group(TyperGroup):
    def invoke(self, ctx: typer.Context):  # type: ignore[override]
        try:
            return super().invoke(ctx)
        except LqrreproError as e:
            typer.echo(f"Error: {e}", err=True)
            raise typer.Exit(2) from None

    def list_commands(self, ctx: typer.Context) -> list[str]:
        # The order of a sweep: queue it, work it, watch it, then look at the results.
        known = [c for c in _COMMAND_ORDER if c in self.commands]
        return known + sorted(c for c in self.commands if c not in _COMMAND_ORDER)


app = typer.Typer(
    cls=_Group,
    add_completion=False,
    no_args_is_help=True,
    help="Reproduce Caarls (2020), Deep Reinforcement Learning with Embedded LQR Controllers.",
    pretty_exceptions_enable=False,
)


@dataclass(frozen=True)
class AppContext:
    db_url: str


def _version(value: bool) -> None:
    if value:
        typer.echo(f"lqrrepro {__version__}")
        raise typer.Exit()


@app.callback()
def _main(
    ctx: typer.Context,
    db: str = typer.Option(
        DEFAULT_DB, "--db", envvar="LQRREPRO_DB", help="database URL (SQLite or PostgreSQL)"
    ),
    version: bool = typer.Option(
        False, "--version", callback=_version, is_eager=True, help="print the version"
    ),
) -> None:
    ctx.obj = AppContext(db_url=db)


def db_url(ctx: typer.Context) -> str:
    """The --db URL of the running command."""
    obj = ctx.find_root().obj
    return obj.db_url if isinstance(obj, AppContext) else DEFAULT_DB


def _register() -> None:
    # Each module adds its commands to ``app``; importing them here keeps cli.py free of logic.
    import importlib
    import pkgutil

    import lqrrepro.commands as commands

    for info in sorted(pkgutil.iter_modules(commands.__path__), key=lambda m: m.name):
        importlib.import_module(f"lqrrepro.commands.{info.name}")


_register()


def main() -> None:
    app()

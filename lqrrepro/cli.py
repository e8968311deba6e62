"""The lqrrepro command line: parse, call one library function, render.

Every domain error (``LqrreproError``) raised below the CLI becomes one line on stderr and exit
code 2, in one place (:class:`_Group`), so users never see a traceback for their own mistakes.
The commands live in ``lqrrepro/commands/``, one module each; this file imports them and registers them
in the order of a sweep. A command module imports its heavy libraries (torch, pandas, scipy, matplotlib)
inside the command, so ``lqrrepro --help`` and ``--version`` load none of them.
"""

from __future__ import annotations

import typer
from typer.core import TyperGroup

from lqrrepro import __version__, kernels
from lqrrepro.commands._context import DEFAULT_DB, AppContext
from lqrrepro.commands.cancel import cancel
from lqrrepro.commands.compare import compare
from lqrrepro.commands.db import db_app
from lqrrepro.commands.export import export
from lqrrepro.commands.figures import figures
from lqrrepro.commands.import_runs import import_runs
from lqrrepro.commands.queue import queue
from lqrrepro.commands.retry import retry
from lqrrepro.commands.rollout import rollout
from lqrrepro.commands.run import run
from lqrrepro.commands.sensitivity import sensitivity
from lqrrepro.commands.status import status
from lqrrepro.commands.submit import submit_app
from lqrrepro.commands.table import table
from lqrrepro.commands.variants import variants
from lqrrepro.commands.verify import verify
from lqrrepro.commands.work import work
from lqrrepro.errors import LqrreproError

COMMANDS = (
    queue, work, status, retry, cancel, export, import_runs, verify, run, rollout, variants, table,
    compare, sensitivity, figures,
)  # fmt: skip
"the order of a sweep, which ``--help`` keeps: queue it, work it, watch it, then look at the results"


class _Group(TyperGroup):
    def invoke(self, ctx: typer.Context):  # type: ignore[override]
        try:
            return super().invoke(ctx)
        except LqrreproError as e:
            typer.echo(f"Error: {e}", err=True)
            raise typer.Exit(2) from None

    def list_commands(self, ctx: typer.Context) -> list[str]:
        return list(self.commands)  # registration order (click sorts by name)


app = typer.Typer(
    cls=_Group,
    add_completion=False,
    no_args_is_help=True,
    help="Reproduce Caarls (2020), Deep Reinforcement Learning with Embedded LQR Controllers.",
    pretty_exceptions_enable=False,
)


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
    try:
        kernels.requested_kernels()
    except ValueError as e:  # an unknown LQRREPRO_KERNELS: nothing would be pinned
        raise LqrreproError(str(e)) from None
    ctx.obj = AppContext(db_url=db)


_NAMES = {import_runs: "import"}  # ``import`` is a Python keyword
for _command in COMMANDS:
    app.command(_NAMES.get(_command))(_command)
# groups, listed after the commands: submit slurm; db version, db upgrade
app.add_typer(submit_app, name="submit")
app.add_typer(db_app, name="db")


def main() -> None:
    app()

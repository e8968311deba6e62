"""``lqrrepro cancel``: take queued and running runs out of the queue."""

from __future__ import annotations

import typer

from lqrrepro.cli import app, db_url
from lqrrepro.errors import LqrreproError
from lqrrepro.store import Store, sweep


@app.command()
def cancel(
    ctx: typer.Context,
    all_: bool = typer.Option(False, "--all", help="every queued and running run"),
    recipe: str | None = typer.Option(None, "--recipe", help="only runs of the recipe with this name"),
    variant: list[str] = typer.Option([], "--variant", help="only this variant (repeatable)"),  # noqa: B008
    env: list[str] = typer.Option([], "--env", help="only this task (repeatable)"),  # noqa: B008
    seeds: str | None = typer.Option(None, "--seeds", help="seeds, e.g. 0-19 or 0,3,5-7"),
) -> None:
    """Cancel queued and running runs; a worker running one stops writing it at its next write.

    Example:

    \b
        lqrrepro cancel --variant DQN-LQR-LD
        lqrrepro retry  # to queue cancelled runs again
    """
    if not (all_ or recipe or variant or env or seeds):
        raise LqrreproError("cancel what? pass --all, or narrow it with --recipe, --variant, --env, --seeds")
    flt = sweep.run_filter(recipe, variant, env, seeds)
    with Store.open(db_url(ctx), create=False) as store:
        n = store.cancel(flt)
    typer.echo(f"Cancelled {n} runs")

"""``lqrrepro cancel``: take queued and running runs out of the queue."""

from __future__ import annotations

import typer

from lqrrepro.commands._context import db_url
from lqrrepro.commands._options import EnvFilter, RecipeFilter, SeedsFilter, VariantFilter
from lqrrepro.errors import LqrreproError
from lqrrepro.store import Store, sweep


def cancel(
    ctx: typer.Context,
    all_: bool = typer.Option(False, "--all", help="every queued and running run"),
    recipe: RecipeFilter = None,
    variant: VariantFilter = [],  # noqa: B006 - never mutated
    env: EnvFilter = [],  # noqa: B006
    seeds: SeedsFilter = None,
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

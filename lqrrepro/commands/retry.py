"""``lqrrepro retry``: requeue failed (and cancelled) runs that have attempts left."""

from __future__ import annotations

import typer

from lqrrepro.commands._context import db_url
from lqrrepro.commands._options import EnvFilter, RecipeFilter, SeedsFilter, VariantFilter
from lqrrepro.store import RunState, Store, sweep


def retry(
    ctx: typer.Context,
    failed: bool = typer.Option(False, "--failed", help="only failed runs (default: failed and cancelled)"),
    recipe: RecipeFilter = None,
    variant: VariantFilter = [],  # noqa: B006 - never mutated
    env: EnvFilter = [],  # noqa: B006
    seeds: SeedsFilter = None,
    max_attempts: int | None = typer.Option(None, "--max-attempts", help="raise the runs' attempt limit"),
) -> None:
    """Requeue runs, up to their recipe's max attempts.

    Example:

    \b
        lqrrepro retry --failed --variant DDPG
        lqrrepro retry --failed --max-attempts 5
    """
    flt = sweep.run_filter(recipe, variant, env, seeds)
    states = [RunState.failed] if failed else [RunState.failed, RunState.cancelled]
    with Store.open(db_url(ctx), create=False) as store:
        result = store.retry(flt, states=states, max_attempts=max_attempts)
    typer.echo(f"Requeued {result.requeued} runs")
    if result.exhausted:
        typer.echo(
            f"{result.exhausted} runs have used all their attempts and stay as they are; "
            "allow more with --max-attempts N"
        )

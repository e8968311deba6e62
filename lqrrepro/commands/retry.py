"""``lqrrepro retry``: requeue failed (and cancelled) runs that have attempts left; with ``--done``, redo
done runs from scratch too (after a fix changed what the engine computes for them)."""

from __future__ import annotations

import typer

from lqrrepro.commands._context import db_url
from lqrrepro.commands._options import EnvFilter, RecipeFilter, SeedsFilter, VariantFilter
from lqrrepro.errors import LqrreproError
from lqrrepro.store import RunState, Store, sweep


def retry(
    ctx: typer.Context,
    failed: bool = typer.Option(False, "--failed", help="only failed runs (default: failed and cancelled)"),
    done: bool = typer.Option(
        False, "--done", help="done runs of the selection too: they start over and their results are deleted"
    ),
    recipe: RecipeFilter = None,
    variant: VariantFilter = [],  # noqa: B006 - never mutated
    env: EnvFilter = [],  # noqa: B006
    seeds: SeedsFilter = None,
    max_attempts: int | None = typer.Option(None, "--max-attempts", help="raise the runs' attempt limit"),
) -> None:
    """Requeue runs, up to their recipe's max attempts.

    With --done, done runs of the selection are requeued too and train again from scratch: their test
    episodes, traces and diagnostics are deleted (their attempts stay in the database, as history). For
    runs whose numbers an engine fix changed; it needs a selection (--variant, --env, --seeds or --recipe).

    Example:

    \b
        lqrrepro retry --failed --variant DDPG
        lqrrepro retry --failed --max-attempts 5
        lqrrepro retry --done --variant DQN-LQR-LD --env cartpole --seeds 0
    """
    if done and not (recipe or variant or env or seeds):
        raise LqrreproError(
            "retry --done without a selection would redo every done run; "
            "name them with --variant, --env, --seeds or --recipe"
        )
    flt = sweep.run_filter(recipe, variant, env, seeds)
    states = [RunState.failed] if failed else [RunState.failed, RunState.cancelled]
    if done:
        states.append(RunState.done)
    with Store.open(db_url(ctx), create=False) as store:
        result = store.retry(flt, states=states, max_attempts=max_attempts)
    redone = f" ({result.redone} done ones start over, their results deleted)" if result.redone else ""
    typer.echo(f"Requeued {result.requeued} runs{redone}")
    if result.exhausted:
        typer.echo(
            f"{result.exhausted} runs have used all their attempts and stay as they are; "
            "allow more with --max-attempts N"
        )

"""``lqrrepro queue``: put a recipe's sweep, or part of it, into the database."""

from __future__ import annotations

import typer

from lqrrepro.commands._context import db_url
from lqrrepro.errors import LqrreproError
from lqrrepro.recipe import load_recipe
from lqrrepro.store import Store, sweep


def queue(
    ctx: typer.Context,
    all_: bool = typer.Option(False, "--all", help="the recipe's whole sweep (variants x tasks x seeds)"),
    recipe: str = typer.Option("paper", "--recipe", help="recipe file or name in recipes/"),
    variant: list[str] = typer.Option([], "--variant", help="only this variant (repeatable)"),  # noqa: B008
    env: list[str] = typer.Option([], "--env", help="only this task (repeatable)"),  # noqa: B008
    seeds: str | None = typer.Option(None, "--seeds", help="seeds, e.g. 0-19 or 0,3,5-7"),
    dry_run: bool = typer.Option(False, "--dry-run", help="show what would be queued and its compute"),
    set_: list[str] = typer.Option([], "--set", help="recipe override path.to.key=value (repeatable)"),  # noqa: B008
    grid: list[str] = typer.Option(  # noqa: B008
        [],
        "--grid",
        help="sensitivity grid KEY=V1,V2,... (repeatable: the cartesian product; KEY1:KEY2=A1:A2,B1:B2 "
        "varies keys together); one run set per point, each with its own run keys",
    ),
) -> None:
    """Queue runs. Queueing is idempotent: runs already in the database are reported, not duplicated.

    Example:

    \b
        lqrrepro queue --all
        lqrrepro queue --recipe smoke --variant DQN --env pendulum --seeds 0-1
        lqrrepro queue --all --dry-run
        lqrrepro queue --variant DDPG --env pendulum --seeds 0-4 --grid ddpg.actor_learning_rate=3e-4,1e-3
    """
    r = load_recipe(recipe, set_)
    if not (all_ or variant or env or seeds):
        raise LqrreproError(
            f"nothing selected: pass --all for the whole sweep of recipe {r.name}, "
            "or narrow it with --variant, --env, --seeds"
        )
    selection = sweep.select(r, variant, env, seeds)
    points = sweep.grid_points(sweep.parse_grid(r, grid))
    specs = [spec for point in points for spec in sweep.expand(r, selection, point)]
    dims = [(len(selection.variants), "variant"), (len(selection.envs), "task")]
    dims.append((len(selection.seeds), "seed"))
    if grid:
        dims.append((len(points), "grid point"))
    shape = " x ".join(f"{n} {word}{'' if n == 1 else 's'}" for n, word in dims) + f" = {len(specs)} runs"
    if dry_run:
        typer.echo(f"Would queue recipe {r.name} ({r.source}): {shape}")
        for point in points:
            est = sweep.estimate(r.replace(point) if point else r, selection)
            if grid:
                typer.echo(f"grid point {sweep.grid_point_json(point) or '(the recipe itself)'}:")
            for g in est.groups:
                typer.echo(
                    f"  {g.variant:<15} {g.env:<9} seeds {sweep.format_seeds(g.seeds):<8} "
                    f"{len(g.seeds):>3} runs x {g.learning_steps:,} learning steps"
                )
        ests = [sweep.estimate(r.replace(p) if p else r, selection) for p in points]
        steps = sum(e.learning_steps for e in ests)
        updates = sum(e.updates for e in ests)
        typer.echo(
            f"Compute: {steps:,} learning steps, {updates:,} minibatch updates; roughly "
            f"{sum(e.core_hours for e in ests):,.1f} core-hours for lone seeds at "
            f"{sweep.UPDATES_PER_CORE_SECOND:.0f} updates/s per core (an upper bound; cohorts of seeds run "
            "several times faster per run)"
        )
        return
    with Store.open(db_url(ctx)) as store:
        result = store.queue(specs)
        where = store.url
    existing = ", ".join(f"{n} {state}" for state, n in sorted(result.existing.items()))
    typer.echo(f"Queued {result.queued} new runs of recipe {r.name} ({shape}) in {where}")
    if existing:
        typer.echo(f"Already in the database, left as they are: {existing}")

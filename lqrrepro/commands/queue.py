"""``lqrrepro queue``: put a recipe's sweep, or part of it, into the database."""

from __future__ import annotations

from typing import Any

import typer

from lqrrepro.commands._context import db_url
from lqrrepro.commands._options import EnvFilter, RecipeOption, SeedsFilter, SetOption, VariantFilter
from lqrrepro.duration import format_duration
from lqrrepro.errors import LqrreproError
from lqrrepro.recipe import Recipe, load_recipe
from lqrrepro.store import Store, sweep


def queue(
    ctx: typer.Context,
    all_: bool = typer.Option(False, "--all", help="the recipe's whole sweep (variants x tasks x seeds)"),
    recipe: RecipeOption = "paper",
    variant: VariantFilter = [],  # noqa: B006 - never mutated
    env: EnvFilter = [],  # noqa: B006
    seeds: SeedsFilter = None,
    dry_run: bool = typer.Option(
        False, "--dry-run", help="show what would be queued, its compute and the wall time of work -j JOBS"
    ),
    jobs: int | None = typer.Option(
        None, "--jobs", "-j", help="--dry-run: the workers of the estimate (default: this machine's CPUs)"
    ),
    cohort: int | None = typer.Option(
        None, "--cohort", help="--dry-run: work --cohort of the estimate (default: work's default)"
    ),
    calibrate_s: float | None = typer.Option(
        None,
        "--calibrate-s",
        help="--dry-run: seconds of training per algorithm and task to measure a rate the database has "
        f"none for (default {sweep.DEFAULT_CALIBRATE_S:g}; 0: none, those runs are left out of the estimate)",
    ),  # fmt: skip
    set_: SetOption = [],  # noqa: B006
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
        lqrrepro queue --all --dry-run    # what it would queue, and how long work -j $(nproc) takes
        lqrrepro queue --variant DDPG --env pendulum --seeds 0-4 --grid ddpg.actor_learning_rate=3e-4,1e-3
    """
    r = load_recipe(recipe, set_)
    if not (all_ or variant or env or seeds):
        raise LqrreproError(
            f"nothing selected: pass --all for the whole sweep of recipe {r.name}, "
            "or narrow it with --variant, --env, --seeds"
        )
    if not dry_run:
        given = [
            f
            for f, v in (("-j", jobs), ("--cohort", cohort), ("--calibrate-s", calibrate_s))
            if v is not None
        ]
        if given:
            raise LqrreproError(
                f"{', '.join(given)}: only with --dry-run (they shape its estimate; work takes its own -j)"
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
        ests = [sweep.estimate(r.replace(p) if p else r, selection) for p in points]
        for point, est in zip(points, ests, strict=True):
            if grid:
                typer.echo(f"grid point {sweep.grid_point_json(point) or '(the recipe itself)'}:")
            for g in est.groups:
                typer.echo(
                    f"  {g.variant:<15} {g.env:<9} seeds {sweep.format_seeds(g.seeds):<8} "
                    f"{len(g.seeds):>3} runs x {g.learning_steps:,} learning steps"
                )
        steps = sum(e.learning_steps for e in ests)
        updates = sum(e.updates for e in ests)
        typer.echo(f"Compute: {steps:,} learning steps, {updates:,} minibatch updates")
        calibrate = sweep.DEFAULT_CALIBRATE_S if calibrate_s is None else calibrate_s
        _echo_wall_time(ctx, r, points, selection, jobs, cohort, calibrate)
        return
    from lqrrepro.envs import make_task

    for point in points:  # a plug-in task whose methods return wrong shapes fails here, before the store
        for e in selection.envs:
            make_task(r.replace(point) if point else r, e)
    with Store.open(db_url(ctx)) as store:
        result = store.queue(specs)
        where = store.url
    existing = ", ".join(f"{n} {state}" for state, n in sorted(result.existing.items()))
    typer.echo(f"Queued {result.queued} new runs of recipe {r.name} ({shape}) in {where}")
    if existing:
        typer.echo(f"Already in the database, left as they are: {existing}")


def _echo_wall_time(
    ctx: typer.Context,
    recipe: Recipe,
    points: list[dict[str, Any]],
    selection: sweep.Selection,
    jobs: int | None,
    cohort: int | None,
    calibrate_s: float,
) -> None:
    """The wall time of ``work -j jobs`` for the selection, from the rates the database's last ``work``
    measured, else from a short calibration here (``store.sweep`` module docstring)."""
    import os

    from lqrrepro.work import DEFAULT_COHORT

    jobs = (os.cpu_count() or 1) if jobs is None else jobs
    cohort = DEFAULT_COHORT if cohort is None else cohort
    if jobs < 1 or cohort < 1:
        raise LqrreproError(f"--jobs {jobs} --cohort {cohort}: both must be at least 1")
    if calibrate_s < 0:
        raise LqrreproError(f"--calibrate-s {calibrate_s:g}: must be >= 0 (0: no calibration)")
    measured: list[Any] = []
    try:
        with Store.open(db_url(ctx), create=False) as store:  # a dry run never creates the database
            measured = store.cohort_rates()
    except LqrreproError:
        pass  # no database (yet), or one this lqrrepro cannot read: calibrate

    def calibrating(key: sweep.CostKey, size: int) -> None:
        typer.echo(
            f"calibrating {sweep.describe_cost_key(key)}: {calibrate_s:g} s of {key[0]} at cohort {size}"
        )

    est, rates, wanted = sweep.sweep_wall_time(
        recipe, points, selection, measured, jobs=jobs, cohort_size=cohort, calibrate_s=calibrate_s,
        on_calibrate=calibrating,
    )  # fmt: skip
    typer.echo(f"Rates (seed-steps per second of one worker) on {platform_name()}:")
    for key in wanted:
        rate = rates.get(key)
        if rate is None:
            typer.echo(f"  {sweep.describe_cost_key(key)}: none (left out of the estimate)")
        else:
            typer.echo(
                f"  {sweep.describe_cost_key(key)}: {rate.seed_steps_per_s:,.1f} "
                f"at cohort {rate.cohort_size}, {rate.source}"
            )
        for variant in selection.variants:  # a variant's own rate prices its runs (sweep.rate_for)
            own = rates.get((key, variant))
            if own is not None:
                typer.echo(
                    f"    {variant}: {own.seed_steps_per_s:,.1f} at cohort {own.cohort_size}, {own.source}"
                )
    if not est.cohorts:
        typer.echo(
            "Wall time: no estimate (no rate; pass --calibrate-s SECONDS or run work on a sample first)"
        )
        return
    partial = " for the runs with a rate" if est.missing else ""
    typer.echo(
        f"Wall time of work -j {jobs} --cohort {cohort}{partial}: about {format_duration(est.seconds)} "
        f"({len(est.cohorts)} cohort{'' if len(est.cohorts) == 1 else 's'}, "
        f"{format_duration(est.worker_seconds)} of one worker)"
    )


def platform_name() -> str:
    """This host's name and CPU count, for the estimate's label."""
    import os
    import platform

    return f"{platform.node()} ({os.cpu_count()} CPUs)"

"""``lqrrepro work``: a pool of worker processes that drains the queue."""

from __future__ import annotations

import json
import time
from pathlib import Path

import typer
from rich.console import Console, Group
from rich.live import Live
from rich.progress_bar import ProgressBar
from rich.table import Table
from rich.text import Text

from lqrrepro.commands._context import db_url
from lqrrepro.commands._options import EnvFilter, RecipeFilter, SeedsFilter, VariantFilter
from lqrrepro.commands.queue import platform_name
from lqrrepro.duration import format_compact, format_duration
from lqrrepro.errors import LqrreproError
from lqrrepro.paths import DEFAULT_CHECKPOINT_DIR
from lqrrepro.recipe import recipe_from_content, run_length
from lqrrepro.store import ClaimableCohort, ClaimScope, Store, StoreError, sweep
from lqrrepro.work import (
    DEFAULT_COHORT,
    DEFAULT_LEASE_S,
    Pool,
    PoolEvent,
    WorkError,
    WorkOptions,
    budget_deadline,
    calibrate_cohorts,
    partly_done_line,
    plan_work,
)


def _event_line(ev: PoolEvent) -> str | None:
    d = ev.data
    w = f"worker {ev.worker} (pid {ev.pid})"
    if ev.kind == "claimed":
        extra = []
        if d["reclaimed"]:
            extra.append(f"reclaimed {d['reclaimed']}")
        if d["checkpoints"]:
            extra.append(f"resuming {d['checkpoints']} from checkpoints")
        more = f" ({'; '.join(extra)})" if extra else ""
        return (f"{w}: {d['variant']} {d['env']} seeds {sweep.format_seeds(d['seeds'])} "
                f"(runs {d['run_ids']}){more}")  # fmt: skip
    if ev.kind == "finished":
        parts = [f"done {d['done']}"] if d["done"] else []
        if d["released"]:
            parts.append(f"released {d['released']} back to the queue")
        if d["lost"]:
            parts.append(f"lost {d['lost']} to another worker")
        return f"{w}: " + (", ".join(parts) or "nothing to report")
    if ev.kind == "failed":
        return f"{w}: runs {d['run_ids']} failed: {d['error']}"
    if ev.kind == "lost":
        return f"{w}: lease lost on runs {d['run_ids']} (reclaimed or cancelled); their writes are discarded"
    if ev.kind == "warning":
        return f"{w}: warning: {d['message']}"
    if ev.kind == "died":
        why = d.get("error") or f"exit code {d.get('exitcode')}"
        return f"{w} died ({why}); its runs are reclaimed when their lease expires"
    if ev.kind == "calibrating":
        return f"{w}: no rate for {d['variant']} {d['env']} here yet: {d['seconds']:g} s of calibration"
    if ev.kind == "over_budget":
        return (f"{w}: not claiming {d['variant']} {d['env']} seeds {sweep.format_seeds(d['seeds'])}: "
                f"about {format_duration(d['seconds'])} at the measured rate, "
                f"{format_duration(d['left_s'])} left"
                + (f" (a cohort of {d['seeds_that_fit']} would fit: claimed if nothing fits whole)"
                   if d.get("seeds_that_fit") else ""))  # fmt: skip
    if ev.kind == "stopping":
        if d["count"] == 1 and d.get("deadline"):
            return "time is up: workers checkpoint and release their runs (Ctrl-C to kill them now)"
        if d["count"] == 1:
            return "stopping: workers checkpoint and release their runs (again to kill them now)"
        return "killing workers; their runs are reclaimed when their lease expires"
    return None


def _point_words(grid_point: str) -> str:
    """A stored grid point, ``{"a.b": 10}``, as ``a.b=10``."""
    return ", ".join(f"{k}={json.dumps(v)}" for k, v in json.loads(grid_point).items())


def _scope_words(scope: ClaimScope) -> str:
    """How the claims are ordered, for the dry run's header."""
    if scope == ClaimScope():
        return "partly done runs first, then queue order"
    if scope.then_rest:
        return "partly done runs first, then the selected runs, then the rest, each in queue order"
    return "the selected runs only: partly done ones first, then queue order"


def _dry_run(
    url: str, jobs: int, cohort: int, device: str, checkpoint_dir: Path, calibrate_s: float, scope: ClaimScope
) -> None:
    """``work --dry-run``: :func:`lqrrepro.work.plan_work` of what ``scope`` may claim now, printed."""
    if jobs < 1 or cohort < 1:
        raise WorkError(f"-j {jobs} --cohort {cohort}: both must be at least 1")
    if calibrate_s < 0:
        raise WorkError(f"--calibrate-s {calibrate_s:g}: must be >= 0 (0: no calibration)")
    with Store.open(url, create=False) as store:  # a dry run never creates the database
        cohorts = store.claimable_cohorts(cohort, every=True, scope=scope)
        running = store.work_left(scope)[1]
        rates: dict[sweep.CostKey | sweep.VariantCostKey, sweep.Rate] = dict(
            sweep.measured_rates(store.cohort_rates())
        )
        where = store.url

    def say(c: ClaimableCohort) -> None:
        typer.echo(f"no rate for {c.variant} {c.env} here yet: {calibrate_s:g} s of calibration")

    if calibrate_s > 0:
        rates = {**calibrate_cohorts(cohorts, rates, calibrate_s, device, {}, say), **rates}
    if not cohorts:
        held = f" ({running} running under a live lease)" if running else ""
        what = "none of the selected runs is queued" if scope.restricts else "the queue is empty"
        typer.echo(f"Nothing is claimable in {where}: {what}{held}")
        return
    plan = plan_work(cohorts, rates, jobs, checkpoint_dir)
    runs = sum(len(c.runs) for c in cohorts)
    busy = f"; {running} running under a live lease, not in it" if running else ""
    typer.echo(
        f"work -j {jobs} --cohort {cohort} on {where}: {runs} claimable runs in {len(cohorts)} claims, "
        f"in the order they are taken ({_scope_words(scope)}){busy}"
    )
    used: dict[str, sweep.Rate] = {}
    for i, (c, price) in enumerate(plan.cohorts, 1):
        try:
            recipe = recipe_from_content(c.recipe_content)
            key = sweep.cost_key(recipe, c.variant, c.env)
            whole = run_length(recipe.task(c.env)).expected_steps
        except (LqrreproError, KeyError, ValueError):
            left = "a recipe this lqrrepro cannot read"
        else:
            left = f"{price.steps_left:,} of {whole:,} steps left"
            if price.rate is not None:
                own = rates.get((key, c.variant)) is price.rate
                label = (
                    f"{c.variant} {c.env}" if own else f"{sweep.describe_cost_key(key)}, its variants pooled"
                )
                used.setdefault(label, price.rate)
        resume = f", {price.resumes} resume here" if price.resumes else ""
        took = "no rate" if price.seconds is None else f"about {format_duration(price.seconds)}"
        seeds = sweep.format_seeds([r.seed for r in c.runs])
        point = f"({_point_words(c.grid_point)}) " if c.grid_point else ""
        typer.echo(f"  {i:>3}  {c.variant:<15} {c.env:<9} seeds {seeds:<8} {point}{left}{resume}: {took}")
    if used:
        typer.echo(f"Rates (seed-steps per second of one worker) on {platform_name()}:")
        for label, rate in used.items():
            typer.echo(f"  {label}: {rate.seed_steps_per_s:,.1f} at cohort {rate.cohort_size}, {rate.source}")
    priced = len(plan.cohorts) - plan.unpriced
    partial = f" for the {priced} claims with a rate ({plan.unpriced} without)" if plan.unpriced else ""
    typer.echo(
        f"Wall time of work -j {jobs} --cohort {cohort}{partial}: about {format_duration(plan.seconds)} "
        f"({format_duration(plan.worker_seconds)} of one worker)"
    )


def work(
    ctx: typer.Context,
    jobs: int = typer.Option(1, "-j", "--jobs", help="worker processes (one torch thread each)"),
    cohort: int = typer.Option(
        DEFAULT_COHORT, "--cohort", help="most runs (seeds) a worker trains in lockstep"
    ),
    device: str = typer.Option("cpu", "--device", help="torch device of the workers, e.g. cpu, cuda"),
    checkpoint_dir: Path = typer.Option(  # noqa: B008
        DEFAULT_CHECKPOINT_DIR, "--checkpoint-dir", help="per-run checkpoints; shared by all hosts of a queue"
    ),
    forever: bool = typer.Option(False, "--forever", help="wait for new runs instead of exiting when done"),
    lease: float = typer.Option(
        DEFAULT_LEASE_S, "--lease", help="seconds without a heartbeat before another worker may take a run"
    ),
    keep_checkpoints: bool = typer.Option(False, "--keep-checkpoints", help="keep checkpoints of done runs"),
    for_: str | None = typer.Option(
        None,
        "--for",
        help="work this long, e.g. 2h30m, 90m, 45s: claim no cohort that the rates measured on this "
        "database (or a short calibration, --calibrate-s) say cannot finish in the time left; at the end, "
        "checkpoint and release the runs as Ctrl-C does, and exit 0",
    ),
    until: str | None = typer.Option(
        None, "--until", help="as --for, up to a time: HH:MM (the next one), HH:MM:SS or an ISO date-time"
    ),
    calibrate_s: float = typer.Option(
        sweep.DEFAULT_CALIBRATE_S,
        "--calibrate-s",
        help="with --for/--until: seconds of training (queue --dry-run's calibration) that price a cohort "
        "with no measured rate on this database (0: such a cohort is claimed unpriced)",
    ),
    dry_run: bool = typer.Option(
        False,
        "--dry-run",
        help="train nothing: list the claims that would drain the queue, in order, each priced at the rates "
        "measured here from the steps its checkpoints leave, and the wall time of work -j JOBS",
    ),
    recipe: RecipeFilter = None,
    variant: VariantFilter = [],  # noqa: B006 - never mutated
    env: EnvFilter = [],  # noqa: B006
    seeds: SeedsFilter = None,
    then_rest: bool = typer.Option(
        False,
        "--then-rest",
        help="with --recipe/--variant/--env/--seeds: claim the selected runs first, then the rest of the "
        "queue (without it, only the selected runs)",
    ),
) -> None:
    """Claim and train queued runs until none is left. Ctrl-C checkpoints and requeues what is running.

    Example:

    \b
        lqrrepro work -j 8
        lqrrepro work -j 2 --for 2h30m    # stops by then; the next work resumes from the checkpoints
        lqrrepro --db postgresql+psycopg://lab@db/lqrrepro work -j 16 --checkpoint-dir /shared/ckpt
        lqrrepro work -j 2 --cohort 3 --dry-run    # what is left, claim by claim, and how long it takes
        lqrrepro work -j 2 --env flyer             # only the flyer's runs
        lqrrepro work -j 2 --seeds 0-2 --then-rest # seeds 0-2 of every cell first, then the rest

    A partly done run goes before a fresh one (its checkpoint holds sunk work), with --then-rest also one
    outside the selection.
    """
    selected = bool(recipe or variant or env or seeds)
    if then_rest and not selected:
        raise WorkError(
            "--then-rest: nothing selected to go first; add --recipe, --variant, --env or --seeds"
        )
    scope = ClaimScope(sweep.run_filter(recipe, variant, env, seeds), then_rest) if selected else ClaimScope()
    if dry_run:
        given = [flag for flag, on in (("--for", for_), ("--until", until), ("--forever", forever)) if on]
        if given:
            raise WorkError(
                f"--dry-run with {', '.join(given)}: the dry run prices the whole queue; give it alone "
                "(work --for claims only the cohorts of it that fit)"
            )
        _dry_run(db_url(ctx), jobs, cohort, device, checkpoint_dir, calibrate_s, scope)
        return
    deadline = budget_deadline(for_, until, time.time())
    budget = f"--for {for_}" if for_ is not None else f"--until {until}"
    opts = WorkOptions(
        url=db_url(ctx), jobs=jobs, cohort_size=cohort, device=device, checkpoint_dir=checkpoint_dir,
        forever=forever, lease_s=lease, keep_checkpoints=keep_checkpoints, deadline=deadline,
        calibrate_s=calibrate_s, scope=scope,
    )  # fmt: skip
    pool = Pool(opts)
    console = Console(stderr=True)
    state: dict[str, object] = {"counts": pool.counts(), "stopped": False, "time_up": False, "over": False}
    shown: set[str] = set()

    def render() -> Group:
        counts: dict[str, int] = state["counts"]  # type: ignore[assignment]
        total = sum(n for s, n in counts.items() if s != "cancelled")
        done = counts["done"]
        progress = pool.progress()  # the rate and ETA lqrrepro status shows
        rate = progress.rate if progress is not None else None
        eta_s = progress.eta_s if progress is not None else None
        speed = f"{rate:,.0f} seed-steps/s" if rate else "no rate yet"
        eta = format_compact(round(eta_s), days=True) if eta_s is not None else "-"
        head = Table.grid(padding=(0, 2))
        head.add_row(
            ProgressBar(total=max(total, 1), completed=done, width=40),
            Text(f"{done}/{total} runs done, {counts['failed']} failed, {counts['running']} running, "
                 f"{counts['queued']} queued | {speed} | ETA {eta}"),
        )  # fmt: skip
        workers = Table(box=None, padding=(0, 2))
        for col in ("worker", "pid", "state", "cohort", "learning time"):
            workers.add_column(col)
        for v in pool.views:
            cohort_text = f"{v.variant} {v.env} seeds {sweep.format_seeds(v.seeds)}" if v.seeds else ""
            lt = f"{v.learning_time:,.0f} s ({v.fraction:.0%})" if v.seeds else ""
            workers.add_row(str(v.index), str(v.pid), v.state, cohort_text, lt)
        return Group(head, workers)

    live = Live(render(), console=console, auto_refresh=False) if console.is_terminal else None

    def on_event(ev: PoolEvent) -> None:
        if ev.kind == "stopping":
            state["time_up" if ev.data.get("deadline") else "stopped"] = True
        if ev.kind == "over_budget":
            state["over"] = True
            key = f"{ev.data['variant']} {ev.data['env']} {ev.data['seeds']}"
            if key in shown:  # every worker skips it: say it once
                return
            shown.add(key)
        line = _event_line(ev)
        if line is not None:
            console.print(line, markup=False, highlight=False, soft_wrap=True)  # whole lines in logs

    def on_tick() -> None:
        state["counts"] = pool.counts()
        if live is not None:
            live.update(render(), refresh=True)

    if live is not None:
        with live:
            pool.run(on_event, on_tick)
    else:
        pool.run(on_event, on_tick)
    counts: dict[str, int] = state["counts"]  # type: ignore[assignment]  # the run's last tick, after all exited
    line = (
        f"{counts['done']} done, {counts['failed']} failed, {counts['queued']} queued, "
        f"{counts['running']} running, {counts['cancelled']} cancelled"
        + (" (of the selected runs)" if scope.restricts else "")
        + ("; failures: lqrrepro status" if counts["failed"] else "")
    )
    if deadline is not None and counts["queued"]:
        try:
            with Store.open(opts.url, create=False) as store:
                partly = store.partly_done()
        except StoreError:
            partly = []
        if state["time_up"]:
            line = f"Time is up ({budget}): {line}"
        elif state["over"]:
            left = format_duration(max(deadline - time.time(), 0))
            line = f"Stopped with {left} of {budget} left: {line}; the queued runs would not finish in it"
        if partly:
            line += "; " + partly_done_line(partly, opts.checkpoint_dir)
    typer.echo(line)
    if state["stopped"]:
        raise typer.Exit(130)
    if all(v.state == "died" for v in pool.views):
        # Not a crash loop: a worker that gave up (the database stayed unavailable) is not restarted.
        typer.echo("Error: every worker died (the reasons are above); run lqrrepro work again", err=True)
        raise typer.Exit(1)

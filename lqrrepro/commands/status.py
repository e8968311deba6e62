"""``lqrrepro status``: the sweep at a glance (one row per running cohort), per run, live, or as JSON."""

from __future__ import annotations

import json
import time

import typer
from rich.console import Console, Group
from rich.live import Live
from rich.table import Table
from rich.text import Text

from lqrrepro.commands._context import db_url
from lqrrepro.commands._options import EnvFilter, RecipeFilter, VariantFilter
from lqrrepro.duration import format_compact
from lqrrepro.store import FailedRun, RunState, StatusReport, Store, sweep
from lqrrepro.store.progress import RunningCohort, SweepProgress, sweep_progress

STATES = [s.value for s in RunState]


def _age(seconds: float | None) -> str:
    return "-" if seconds is None else format_compact(seconds)


def _eta(seconds: float | None) -> str:
    return "-" if seconds is None else format_compact(round(seconds), days=True)


def _count(n: float) -> str:
    """A seed-step count in a few characters: 950, 12.3k, 4.56M."""
    if n >= 1e6:
        return f"{n / 1e6:.3g}M"
    if n >= 1e4:
        return f"{n / 1e3:.3g}k"
    return f"{n:,.0f}"


def _fit(name: str, width: int) -> str:
    """``host:pid`` in at most ``width`` characters: the host is shortened, the pid kept."""
    if len(name) <= width:
        return name
    host, sep, pid = name.rpartition(":")
    if sep and len(pid) + 3 <= width:
        return host[: width - len(pid) - 2] + "…:" + pid
    return name[: max(width - 1, 1)] + "…"


def _table(
    title: str, columns: list[tuple[str, str]], rows: list[list[str]], width: int, shrink: int
) -> Table:
    """A borderless table whose column ``shrink`` (a host:pid) is shortened to fit ``width``."""
    widths = [max([len(h)] + [len(r[i]) for r in rows]) for i, (h, _) in enumerate(columns)]
    budget = width - sum(w for i, w in enumerate(widths) if i != shrink) - 2 * (len(columns) - 1)
    budget = max(budget, len(columns[shrink][0]))
    table = Table(box=None, padding=(0, 1), pad_edge=False, title=title, title_justify="left",
                  title_style="bold")  # fmt: skip
    for header, justify in columns:
        table.add_column(header, justify=justify, no_wrap=True)  # type: ignore[arg-type]
    for r in rows:
        table.add_row(*[_fit(v, budget) if i == shrink else v for i, v in enumerate(r)])
    return table


def render_summary(p: SweepProgress) -> Text:
    c = p.counts
    total = sum(n for s, n in c.items() if s != "cancelled")
    line = Text()
    line.append(f"{c['done']}/{total} runs done", style="bold")
    line.append(f", {c['running']} running, {c['queued']} queued")
    if c["failed"]:
        line.append(f", {c['failed']} failed", style="red")
    if c["cancelled"]:
        line.append(f", {c['cancelled']} cancelled")
    line.append("\n")
    rate = p.rate
    if rate is None:
        line.append("no recent test episodes to measure a rate" if c["running"] else "no run is running")
    else:
        line.append(f"{_count(rate)} seed-steps/s over the last {p.window_s / 60:.0f} min", style="bold")
    line.append(f", {_count(p.steps_left)} seed-steps left, ETA ")
    line.append(_eta(p.eta_s), style="bold")
    line.append(f"\nin {p.where}", style="dim")
    return line


def _progress_text(c: RunningCohort) -> str:
    slow = c.slowest
    total = c.length.learning_time
    return f"{slow.learning_time:,.0f}/{total:,.0f} s {c.fraction:4.0%}"


def render_cohorts(p: SweepProgress, width: int = 80) -> Table:
    columns = [("variant", "left"), ("task", "left"), ("seeds", "left"), ("worker", "left"),
               ("learning time", "right"), ("steps/s", "right"), ("ETA", "right")]  # fmt: skip
    rows = [
        [c.variant, c.env, sweep.format_seeds(c.seeds), c.worker, _progress_text(c),
         "-" if c.rate is None else _count(c.rate), _eta(c.eta_s)]
        for c in p.cohorts
    ]  # fmt: skip
    return _table("Running cohorts", columns, rows, width, shrink=3)


def render_failed(failed: list[FailedRun]) -> Table:
    title = "Failed (requeue with: lqrrepro retry --failed)"
    table = Table(box=None, padding=(0, 1), pad_edge=False, title=title, title_justify="left",
                  title_style="bold red")  # fmt: skip
    for col in ("variant", "task", "seeds", "attempts", "error"):
        table.add_column(col, no_wrap=col != "error")
    groups: dict[tuple[str, str, str], list[FailedRun]] = {}
    for f in failed:
        groups.setdefault((f.variant, f.env, f.error_line), []).append(f)
    for (variant, env, error), runs in groups.items():
        attempts = sorted({f"{f.attempts}/{f.max_attempts}" for f in runs})
        table.add_row(variant, env, sweep.format_seeds([f.seed for f in runs]), ",".join(attempts), error)
    return table


def render_status(p: SweepProgress, width: int = 80) -> Group:
    """The default view: the summary, one row per running cohort, failures grouped by error."""
    parts: list[Text | Table] = [render_summary(p)]
    if p.cohorts:
        parts += [Text(""), render_cohorts(p, width)]
    if p.failed:
        parts += [Text(""), render_failed(p.failed)]
    return Group(*parts)


def render_runs(report: StatusReport, p: SweepProgress, width: int = 80) -> Group:
    """``--runs``: counts per variant and task, one row per running run, failures."""
    counts = Table(box=None, padding=(0, 1), pad_edge=False, title="Runs by state", title_justify="left",
                   title_style="bold")  # fmt: skip
    counts.add_column("variant", no_wrap=True)
    counts.add_column("task", no_wrap=True)
    for state in STATES:
        counts.add_column(state, justify="right")
    for (variant, env), by_state in sorted(report.counts.items()):
        counts.add_row(variant, env, *[str(by_state.get(s, 0) or "") for s in STATES])
    totals = report.totals()
    counts.add_row("total", "", *[str(totals[s]) for s in STATES], style="bold")
    parts: list[Text | Table] = [render_summary(p), Text(""), counts]
    if p.cohorts:
        columns = [("run", "right"), ("variant", "left"), ("task", "left"), ("seed", "right"),
                   ("try", "right"), ("worker", "left"), ("learning time", "right"), ("steps/s", "right"),
                   ("beat", "right")]  # fmt: skip
        rows = []
        for c in p.cohorts:
            total = c.length.learning_time
            for r in c.runs:
                rate = "-" if r.rate is None else _count(r.rate)
                learned = f"{r.learning_time:,.0f}/{total:,.0f} s"
                rows.append([str(r.run_id), c.variant, c.env, str(r.seed), str(r.attempts), c.worker, learned,
                             rate, _age(r.heartbeat_age_s)])  # fmt: skip
        running = _table("Running", columns, rows, width, shrink=5)
        parts += [Text(""), running]
    if p.failed:
        parts += [Text(""), render_failed(p.failed)]
    return Group(*parts)


def status(
    ctx: typer.Context,
    watch: bool = typer.Option(False, "--watch", help="refresh every 2 s until Ctrl-C"),
    runs: bool = typer.Option(False, "--runs", help="counts per variant and task, one row per running run"),
    as_json: bool = typer.Option(False, "--json", help="the same as JSON, for scripts"),
    recipe: RecipeFilter = None,
    variant: VariantFilter = [],  # noqa: B006 - never mutated
    env: EnvFilter = [],  # noqa: B006
) -> None:
    """The sweep: done / running / queued, seed-steps per second and ETA, one row per running cohort
    (its slowest seed's learning time of the run length, its rate, its ETA) and failures.

    Progress comes from what workers write: the learning steps and wall time of every test episode.

    Example:

    \b
        lqrrepro status
        lqrrepro status --runs
        lqrrepro --db postgresql+psycopg://lab@db/lqrrepro status --watch
        lqrrepro status --json | jq .eta_s
    """
    flt = sweep.run_filter(recipe, variant, env, None)
    console = Console()
    with Store.open(db_url(ctx), create=False) as store:

        def view() -> Group:
            p = sweep_progress(store, flt, max_failed=10_000 if not watch else 50)
            if runs:
                return render_runs(store.status(flt, max_failed=0), p, console.width)
            return render_status(p, console.width)

        if as_json:
            data = sweep_progress(store, flt, max_failed=10_000).to_dict()
            if runs:
                by_pair = sorted(store.status(flt).counts.items())
                data["by_variant_task"] = [{"variant": v, "env": e, **n} for (v, e), n in by_pair]
            typer.echo(json.dumps(data, indent=2))
            return
        if not watch:
            console.print(view())
            return
        try:
            with Live(view(), console=console, auto_refresh=False) as live:
                while True:
                    time.sleep(2.0)
                    live.update(view(), refresh=True)
        except KeyboardInterrupt:
            pass

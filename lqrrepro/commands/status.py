"""``lqrrepro status``: what the queue holds, what runs where, what failed."""

from __future__ import annotations

import time

import typer
from rich.console import Console, Group
from rich.live import Live
from rich.table import Table

from lqrrepro.commands._context import db_url
from lqrrepro.commands._filters import EnvFilter, RecipeFilter, VariantFilter
from lqrrepro.store import FailedRun, RunState, StatusReport, Store, sweep

STATES = [s.value for s in RunState]


def _age(seconds: float | None) -> str:
    if seconds is None:
        return "-"
    s = int(abs(seconds))
    text = f"{s // 3600}h{s // 60 % 60:02d}m" if s >= 3600 else f"{s // 60}m{s % 60:02d}s"
    return text if seconds >= 0 else f"-{text}"


def render_status(report: StatusReport, where: str) -> Group:
    counts = Table(title=f"Runs in {where}", title_justify="left")
    counts.add_column("variant")
    counts.add_column("task")
    for state in STATES:
        counts.add_column(state, justify="right")
    for (variant, env), by_state in sorted(report.counts.items()):
        counts.add_row(variant, env, *[str(by_state.get(s, 0) or "") for s in STATES])
    totals = report.totals()
    counts.add_row("total", "", *[str(totals[s]) for s in STATES], style="bold")
    parts: list[Table] = [counts]
    if report.running:
        running = Table(title="Running", title_justify="left")
        for col in ("run", "variant", "task", "seed", "attempt", "worker", "learning time", "heartbeat",
                    "lease left"):  # fmt: skip
            running.add_column(col)
        for r in report.running:
            running.add_row(
                str(r.run_id), r.variant, r.env, str(r.seed), str(r.attempts), r.worker,
                "-" if r.learning_time is None else f"{r.learning_time:,.0f} s",
                f"{_age(r.heartbeat_age_s)} ago", _age(r.lease_left_s),
            )  # fmt: skip
        parts.append(running)
    if report.failed:
        failed = Table(title="Failed (requeue with: lqrrepro retry --failed)", title_justify="left")
        for col in ("variant", "task", "seeds", "runs", "attempts", "error"):
            failed.add_column(col)
        groups: dict[tuple[str, str, str], list[FailedRun]] = {}
        for f in report.failed:
            groups.setdefault((f.variant, f.env, f.error_line), []).append(f)
        for (variant, env, error), runs in groups.items():
            attempts = sorted({f"{f.attempts}/{f.max_attempts}" for f in runs})
            failed.add_row(variant, env, sweep.format_seeds([f.seed for f in runs]),
                           " ".join(str(f.run_id) for f in runs), ",".join(attempts), error)  # fmt: skip
        parts.append(failed)
    return Group(*parts)


def status(
    ctx: typer.Context,
    watch: bool = typer.Option(False, "--watch", help="refresh every 2 s until Ctrl-C"),
    recipe: RecipeFilter = None,
    variant: VariantFilter = [],  # noqa: B006 - never mutated
    env: EnvFilter = [],  # noqa: B006
) -> None:
    """Counts by state per variant and task, running runs with their progress, failures with their error.

    Example:

    \b
        lqrrepro status
        lqrrepro --db postgresql+psycopg://lab@db/lqrrepro status --watch
    """
    flt = sweep.run_filter(recipe, variant, env, None)
    console = Console()
    with Store.open(db_url(ctx), create=False) as store:
        if not watch:
            console.print(render_status(store.status(flt, max_failed=10_000), store.url))
            return
        try:
            with Live(
                render_status(store.status(flt), store.url), console=console, auto_refresh=False
            ) as live:
                while True:
                    time.sleep(2.0)
                    live.update(render_status(store.status(flt), store.url), refresh=True)
        except KeyboardInterrupt:
            pass

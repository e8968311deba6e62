"""``lqrrepro export``: the database as plain files (CSV and JSON lines) that ``lqrrepro import`` reads."""

from __future__ import annotations

from pathlib import Path

import typer

from lqrrepro.commands._context import db_url
from lqrrepro.store import export_files as f


def export(
    ctx: typer.Context,
    directory: Path = typer.Argument(..., help="directory to write the export into"),  # noqa: B008
    traces: str = typer.Option(
        "all", "--traces", help="all: every stored trace; last: each run's last one (what figures draw)"
    ),
    compress: bool = typer.Option(
        False, "--compress", help="write traces.jsonl and diagnostics.jsonl gzipped (.gz; import reads both)"
    ),
) -> None:
    """Write runs.csv (one row per run), test_episodes.csv (one row per test episode), attempts.csv
    (provenance), recipes.jsonl, traces.jsonl, diagnostics.jsonl and manifest.json.

    The CSVs are for analysis (pandas, R, a spreadsheet); the whole directory is what `lqrrepro import`
    merges into another database, e.g. results from a host that cannot reach the lab's database.

    Example:

    \b
        lqrrepro export results/
        lqrrepro --db sqlite:///laptop.db export laptop-runs/   # elsewhere: lqrrepro import laptop-runs/
        lqrrepro export --traces last results/paper-seeds0-4/   # small: only the traces figures draw
        lqrrepro export --traces last --compress results/paper-seeds0-4/   # a quarter of that again
    """
    from lqrrepro.store.transfer import export_dir

    report = export_dir(db_url(ctx), directory, traces=traces, compress=compress)
    c = report.counts
    typer.echo(
        f"Wrote {directory / f.RUNS} ({c[f.RUNS]} runs) and {directory / f.TEST_EPISODES} "
        f"({c[f.TEST_EPISODES]} test episodes), with {c[f.ATTEMPTS]} attempts, {c[f.TRACES]} "
        f"traces and {c[f.DIAGNOSTICS]} diagnostics for lqrrepro import"
    )

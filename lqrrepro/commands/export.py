"""``lqrrepro export``: the runs and their test episodes as CSV files."""

from __future__ import annotations

from pathlib import Path

import typer

from lqrrepro.commands._context import db_url


def export(
    ctx: typer.Context,
    directory: Path = typer.Argument(..., help="directory to write runs.csv and test_episodes.csv into"),  # noqa: B008
) -> None:
    """Write runs.csv (one row per run) and test_episodes.csv (one row per test episode).

    Example:

    \b
        lqrrepro export results/
    """
    from lqrrepro.store.frames import export_csv

    runs_path, episodes_path, n_runs, n_episodes = export_csv(db_url(ctx), directory)
    typer.echo(f"Wrote {runs_path} ({n_runs} runs) and {episodes_path} ({n_episodes} test episodes)")

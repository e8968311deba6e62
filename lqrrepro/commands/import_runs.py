"""``lqrrepro import``: merge a directory written by ``lqrrepro export`` into this database."""

from __future__ import annotations

from pathlib import Path

import typer

from lqrrepro.commands._context import db_url


def import_runs(
    ctx: typer.Context,
    directory: Path = typer.Argument(..., help="a directory written by lqrrepro export"),  # noqa: B008
) -> None:
    """Merge the runs of an export into --db, by run key, in one transaction.

    New runs come in with their test episodes, traces, diagnostics and attempts; runs done in both
    with identical test episodes are skipped (importing twice changes nothing); a run done in both
    with different test episodes refuses the whole import; queued and running runs here are never
    touched; failed or cancelled runs here are replaced by done runs of the export. Every run brought
    in gets an attempts row with outcome "imported" saying where it came from.

    Example:

    \b
        lqrrepro --db sqlite:///laptop.db export laptop-runs/
        lqrrepro --db postgresql+psycopg://lab@db.lab/lqrrepro import laptop-runs/
    """
    from lqrrepro.store.transfer import import_dir

    r = import_dir(db_url(ctx), directory)
    states = ", ".join(f"{n} {s}" for s, n in sorted(r.by_state.items()))
    typer.echo(
        f"Imported {r.inserted} new runs, filled in {r.filled} queued here but never started, and replaced "
        f"{r.replaced} failed or cancelled ones"
        + (f" ({states})" if states else "")
        + f", {r.test_episodes} test episodes; skipped {r.identical} identical, {r.live} queued or running "
        f"here, {r.kept} not done in the export"
    )

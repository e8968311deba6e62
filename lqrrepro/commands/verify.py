"""``lqrrepro verify``: re-run the first test episodes of some of an export's runs, compare bit for bit."""

from __future__ import annotations

import json
from pathlib import Path

import typer

from lqrrepro.commands._options import EnvFilter, VariantFilter, check_choice
from lqrrepro.verify import DEFAULT_RUNS, DEFAULT_TESTS

FORMATS = ("text", "json")


def verify(
    directory: Path = typer.Argument(..., help="a directory written by lqrrepro export"),  # noqa: B008
    runs: int = typer.Option(DEFAULT_RUNS, "--runs", help="how many of the export's done runs to re-run"),
    tests: int = typer.Option(DEFAULT_TESTS, "--tests", help="compare each run's first K test episodes"),
    sample_seed: int = typer.Option(0, "--seed-of-sample", help="which sample (the same on every machine)"),
    variants: VariantFilter = [],  # noqa: B006
    envs: EnvFilter = [],  # noqa: B006
    fmt: str = typer.Option("text", "--format", help=f"output format: {', '.join(FORMATS)}"),
    quiet: bool = typer.Option(False, "--quiet", help="no progress bar"),
) -> None:
    """Re-run the first --tests test episodes of --runs of an export's done runs; say, per run, whether the
    test returns match the export bit for bit (else by how much, and how many leading digits agree) and on
    which CPU each side was made. No database is needed: each run's recipe comes from the export.

    The sample is a fixed function of the export and --seed-of-sample, spread over cells, algorithms and
    tasks. Each run trains from scratch (one torch thread, no checkpoints) only until its --tests-th test.
    The exit code is 0 whatever matched; 2 for a bad export or option.

    Example:

    \b
        lqrrepro verify results/paper-seeds0-4/
        lqrrepro verify results/paper-seeds0-4/ --runs 6 --tests 1 --env pendulum --format json
    """
    from lqrrepro.verify import ExportRun, VerifyProgress, format_report, verify_export

    check_choice("format", fmt, FORMATS)

    def on_sample(sample: list[ExportRun], candidates: int) -> None:
        first = "the first test episode" if tests == 1 else f"the first {tests} test episodes"
        typer.echo(f"Re-running {first} of {len(sample)} of {candidates} done runs "
                   f"of {directory} (sample {sample_seed})", err=True)  # fmt: skip

    if quiet:
        report = verify_export(directory, runs=runs, tests=tests, sample_seed=sample_seed, variants=variants,
                               envs=envs)  # fmt: skip
    else:
        from rich.console import Console
        from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

        columns = (
            TextColumn("[bold]{task.description}"),
            BarColumn(),
            TextColumn("test {task.fields[tests]}"),
            TextColumn("{task.completed:.0f}/{task.total:.0f} steps"),
            TimeElapsedColumn(),
        )
        with Progress(*columns, console=Console(stderr=True), transient=False) as bar:
            jobs: dict[int, int] = {}

            def on_progress(p: VerifyProgress) -> None:
                if p.cohort not in jobs:
                    jobs[p.cohort] = bar.add_task(p.label, total=p.target_steps, tests="")
                bar.update(jobs[p.cohort], completed=min(p.steps, p.target_steps),
                           tests=f"{p.tests}/{p.target_tests}")  # fmt: skip

            report = verify_export(directory, runs=runs, tests=tests, sample_seed=sample_seed,
                                   variants=variants, envs=envs, on_progress=on_progress,
                                   on_sample=on_sample)  # fmt: skip
    if fmt == "json":
        typer.echo(json.dumps(report.as_dict(), indent=2))
    else:
        for line in format_report(report):
            typer.echo(line)

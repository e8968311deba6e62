"""``lqrrepro run``: train one cohort of seeds without the queue, with a progress bar."""

from __future__ import annotations

import math
import signal
import time
from pathlib import Path
from typing import Any

import typer

from lqrrepro.commands._options import RecipeOption, SeedsOption, SetOption
from lqrrepro.errors import LqrreproError
from lqrrepro.learn.sink import JsonlSink, ListSink, Sink, read_jsonl_records
from lqrrepro.learn.variants import VARIANTS, parse_variant
from lqrrepro.paths import make_dir
from lqrrepro.recipe import TASK_HELP, load_recipe, run_length_overrides
from lqrrepro.store.sweep import parse_seeds


def run(
    variant: str = typer.Argument(..., help=f"variant: {', '.join(VARIANTS)}"),
    env: str = typer.Argument(..., help=TASK_HELP),
    seeds: SeedsOption = "0-9",
    episodes: int | None = typer.Option(None, "--episodes", help="run length in learning episodes"),
    steps: int | None = typer.Option(None, "--steps", help="run length in learning steps"),
    out: Path | None = typer.Option(None, "--out", help="append test-episode records to this .jsonl"),  # noqa: B008
    checkpoint_dir: Path | None = typer.Option(  # noqa: B008
        None, "--checkpoint-dir", help="resume from and write checkpoints here (one .pt per run)"
    ),
    device: str = typer.Option("cpu", "--device", help="torch device: cpu, cuda or cuda:N"),
    overrides: SetOption = [],  # noqa: B006 - never mutated
    recipe: RecipeOption = "paper",
    quiet: bool = typer.Option(False, "--quiet", help="no progress bar"),
) -> None:
    """Train seeds of one variant on one task in lockstep; write test records; print a summary.

    Re-running the same command with the same --checkpoint-dir resumes every seed where its last
    checkpoint left it (bit for bit). SIGINT or SIGTERM writes checkpoints and exits.

    Example:

    \b
    lqrrepro run DQN pendulum --seeds 0-4 --out dqn.jsonl --checkpoint-dir ckpt
    lqrrepro run DDPG pendulum --seeds 7 --episodes 50 --set protocol.checkpoint_interval_s=60
    """
    import torch

    from lqrrepro.analysis.run_summary import seed_summaries
    from lqrrepro.analysis.stats import rise_rule
    from lqrrepro.learn.cohort import CohortProgress, train_cohort
    from lqrrepro.work import check_device

    v = parse_variant(variant)
    from lqrrepro.envs.registry import require_env

    require_env(load_recipe(recipe, overrides), env)  # before the run length is set on its section
    length = run_length_overrides(env, episodes=episodes, steps=steps)
    check_device(device)  # the same check and words as work's
    rec = load_recipe(recipe, [*overrides, *length])
    seed_list = list(parse_seeds(seeds))
    if out is not None:
        if out.is_dir():
            raise LqrreproError(
                f"--out {out}: is a directory; give a file for the records, e.g. {out / 'runs.jsonl'}"
            )
        make_dir(out.parent, f"--out {out}")
    if checkpoint_dir is not None:
        make_dir(checkpoint_dir, f"--checkpoint-dir {checkpoint_dir}")
    torch.set_num_threads(1)

    memory = ListSink()  # keeps the records where no --out file does
    sink: Sink = JsonlSink(out, extra={"variant": v.name, "env": env}) if out is not None else memory

    stop = {"flag": False}

    def _on_signal(signum: int, frame: object) -> None:
        stop["flag"] = True

    previous = {sig: signal.signal(sig, _on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        if quiet:
            result = train_cohort(
                rec, v.name, env, seed_list, sink, checkpoint_dir=checkpoint_dir, device=device,
                should_stop=lambda: stop["flag"],
            )  # fmt: skip
        else:
            from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

            columns = (
                TextColumn("[bold]{task.description}"),
                BarColumn(),
                TextColumn("{task.fields[ltime]}"),
                TextColumn("test {task.fields[ret]}"),
                TextColumn("{task.fields[rate]} seed-steps/s"),
                TimeRemainingColumn(),
            )
            start = time.monotonic()
            first: dict[str, int] = {}

            with Progress(*columns, transient=False) as bar:
                job = bar.add_task(f"{v.name} {env} x{len(seed_list)}", total=1, ltime="", ret="-", rate="-")

                def on_progress(p: CohortProgress) -> None:
                    done = int(p.learning_steps.sum())
                    first.setdefault("steps", done)
                    elapsed = time.monotonic() - start
                    rate = (done - first["steps"]) / elapsed if elapsed > 0 else 0.0
                    finite = [r for r in p.last_return if not math.isnan(r)]
                    bar.update(
                        job, total=p.run_steps * len(p.seeds), completed=done,
                        ltime=f"{float(p.learning_time.mean()):.0f} s",
                        ret=f"{sum(finite) / len(finite):.1f}" if finite else "-", rate=f"{rate:.0f}",
                    )  # fmt: skip

                result = train_cohort(
                    rec, v.name, env, seed_list, sink, checkpoint_dir=checkpoint_dir, device=device,
                    should_stop=lambda: stop["flag"], on_progress=on_progress,
                )  # fmt: skip
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)

    for w in result.warnings:
        typer.echo(f"Warning: {w}", err=True)
    # Per seed, over every record of the run: a JsonlSink's file holds this session's records (each
    # (seed, test_index) once, the latest) and earlier sessions' of the same file.
    if out is not None:
        rows: list[dict[str, Any]] = list(read_jsonl_records(out).values()) if out.exists() else []
    else:
        rows = [{**r.row(), "variant": v.name, "env": env} for r in memory.records]
    rule = rise_rule(rec, env)
    for summary in seed_summaries(rule, v.name, env, seed_list, result.finished, result.resumed, rows):
        typer.echo(summary.line)
    if not all(result.finished.values()):
        typer.echo(
            "stopped: checkpoints written" if checkpoint_dir is not None else "stopped (no --checkpoint-dir)"
        )
        raise typer.Exit(130 if stop["flag"] else 1)

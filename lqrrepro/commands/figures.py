"""``lqrrepro figures``: the paper's Figure 3 (learning curves) and Figures 1-2 (2d-flyer state evolution)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import typer

from lqrrepro.commands._context import db_url
from lqrrepro.commands.table import recipe_episodes
from lqrrepro.recipe import load_recipe

if TYPE_CHECKING:
    from matplotlib.figure import Figure

STATE_FIGURES = {
    "flyer_state_dqn": ("DQN", "DQN-LQR-IA"),
    "flyer_state_ddpg": ("DDPG", "DDPG-LQR-IA"),
}
"Figures 1 and 2 of the paper: file stem -> the two variants side by side"


def save_figure(fig: Figure, directory: Path, stem: str) -> list[Path]:
    """Write ``stem.pdf`` and ``stem.png`` (200 dpi) into ``directory``; return both paths."""
    from lqrrepro.analysis.figures import style

    directory.mkdir(parents=True, exist_ok=True)
    paths = [directory / f"{stem}.pdf", directory / f"{stem}.png"]
    with style():
        fig.savefig(paths[0])
        fig.savefig(paths[1], dpi=200)
    return paths


def figures(
    ctx: typer.Context,
    recipe: str = typer.Option("paper", "--recipe", help="recipe name or .toml path"),
    out: Path = typer.Option(Path("figures"), "--out", help="directory for the PDF and PNG files"),  # noqa: B008
    seed: int = typer.Option(0, "--seed", help="seed whose last test episode the state figures show"),
) -> None:
    """Write the learning curves (Figure 3) and the 2d-flyer state evolution (Figures 1, 2) as PDF and PNG.

    Learning curves: mean and 95 % CI over the finished seeds after a 10-episode moving average, with
    the rise threshold. State evolution: the last test episode of --seed, states solid, actions dashed;
    written when the recipe has the flyer and both variants of the figure have a finished run.

    Example:

    \b
    lqrrepro figures --out paper/figures
    lqrrepro figures --recipe demo --out demo/figures --seed 1
    """
    from lqrrepro.analysis.figures import (
        figure_learning_curves,
        figure_state_evolution,
        last_test_trace,
        learning_curves,
        trace_arrays,
    )
    from lqrrepro.analysis.table import table_spec
    from lqrrepro.store.frames import recipe_runs, traces

    url = db_url(ctx)
    r = load_recipe(recipe)
    spec = table_spec(r)
    curves = learning_curves(recipe_episodes(url, r, spec))
    fig = figure_learning_curves(curves, spec.thresholds, spec.envs, spec.variants)
    written = save_figure(fig, out, "learning_curves")
    if "flyer" in spec.envs:
        run_ids = set(recipe_runs(url, r, spec.variants, spec.envs, spec.seeds)["run_id"])
        for stem, pair in STATE_FIGURES.items():
            if not set(pair) <= set(spec.variants):
                continue
            tr = traces(url, recipe=r.name, variants=pair, envs=("flyer",), seeds=(seed,))
            tr = tr[tr["run_id"].isin(run_ids)]
            if not set(pair) <= set(tr["variant"]):
                both = " and ".join(pair)
                typer.echo(
                    f"skipped {stem}: no finished flyer run with a trace for {both}, seed {seed}", err=True
                )
                continue
            arrays = {v: trace_arrays(last_test_trace(tr, v, "flyer", seed)) for v in pair}
            written += save_figure(figure_state_evolution(arrays, r.task("flyer").control_step), out, stem)
    for p in written:
        typer.echo(str(p))

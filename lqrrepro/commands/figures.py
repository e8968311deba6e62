"""``lqrrepro figures``: the paper's Figure 3 (learning curves) and Figures 1-2 (2d-flyer state evolution)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import typer

from lqrrepro.commands._context import results
from lqrrepro.commands._options import FromExportOption, RecipeOption
from lqrrepro.paths import make_dir
from lqrrepro.recipe import Recipe, load_recipe

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from lqrrepro.store.frames import Results

STATE_FIGURES = {
    "flyer_state_dqn": ("DQN", "DQN-LQR-IA"),
    "flyer_state_ddpg": ("DDPG", "DDPG-LQR-IA"),
}
"Figures 1 and 2 of the paper: file stem -> the two variants side by side"


def _flight_paths(source: Results, recipe: Recipe, run_ids: set[int], variants: list[str], seed: int,
                  out: Path) -> list[Path]:  # fmt: skip
    """flyer_path.pdf/.png from the last test episode of every finished flyer run of ``variants``."""
    from lqrrepro.analysis.figures import FlyerGeometry, figure_flight_paths, last_test_paths

    if not variants:
        return []
    runs = source.runs_frame(recipe=recipe.name, variants=variants, envs=("flyer",), states=("done",))
    runs = runs[runs["run_id"].isin(run_ids)]
    parts = [source.traces(run_id=int(r.run_id), test_index=int(r.test_index)) for r in runs.itertuples()]
    paths = {}
    for v in variants:
        by_seed = {s: xy for part in parts for s, xy in last_test_paths(part, v).items()}
        if by_seed:
            paths[v] = by_seed
    if not paths:
        typer.echo(
            f"skipped flyer_path: no finished flyer run with a trace for {', '.join(variants)}", err=True
        )
        return []
    return save_figure(figure_flight_paths(paths, FlyerGeometry.from_recipe(recipe), seed), out, "flyer_path")


def save_figure(fig: Figure, directory: Path, stem: str) -> list[Path]:
    """Write ``stem.pdf`` and ``stem.png`` (200 dpi) into ``directory``; return both paths."""
    from lqrrepro.analysis.figures import style

    make_dir(directory, f"--out {directory}")
    paths = [directory / f"{stem}.pdf", directory / f"{stem}.png"]
    with style():
        fig.savefig(paths[0])
        fig.savefig(paths[1], dpi=200)
    return paths


def figures(
    ctx: typer.Context,
    recipe: RecipeOption = "paper",
    out: Path = typer.Option(Path("figures"), "--out", help="directory for the PDF and PNG files"),  # noqa: B008
    seed: int = typer.Option(0, "--seed", help="seed whose last test episode the state figures show"),
    from_export: FromExportOption = None,
) -> None:
    """Write the learning curves (Figure 3), the 2d-flyer state evolution (Figures 1, 2) and the flyer's
    flight paths as PDF and PNG.

    Learning curves: mean and 95 % CI over the finished seeds after a 10-episode moving average, with
    the rise threshold. State evolution: the last test episode of --seed, states solid, actions dashed;
    written when the recipe has the flyer and both variants of the figure have a finished run. Flight
    paths (flyer_path): the x-y path of the last test episode of --seed (the other seeds faint) of
    DQN, DQN-LQR-IA, DDPG and DDPG-LQR-IA, around the slab, to scale.

    Example:

    \b
    lqrrepro figures --out paper/figures
    lqrrepro figures --recipe demo --out demo/figures --seed 1
    lqrrepro figures --from-export results/paper-seeds0-4 --recipe results/paper-seeds0-4/recipe.json
    """
    from lqrrepro.analysis.figures import (
        FLIGHT_PAIRS,
        figure_learning_curves,
        figure_state_evolution,
        last_test_trace,
        learning_curves,
        trace_arrays,
    )
    from lqrrepro.analysis.table import table_spec

    r = load_recipe(recipe)
    make_dir(out, f"--out {out}")  # before the analysis, not after it
    source = results(ctx, from_export)
    spec = table_spec(r)
    curves = learning_curves(source.recipe_test_episodes(r, spec.variants, spec.envs, spec.seeds))
    fig = figure_learning_curves(curves, spec.thresholds, spec.envs, spec.variants)
    written = save_figure(fig, out, "learning_curves")
    if "flyer" in spec.envs:
        run_ids = set(source.recipe_runs(r, spec.variants, spec.envs, spec.seeds)["run_id"])
        for stem, pair in STATE_FIGURES.items():
            if not set(pair) <= set(spec.variants):
                continue
            tr = source.traces(recipe=r.name, variants=pair, envs=("flyer",), seeds=(seed,))
            tr = tr[tr["run_id"].isin(run_ids)]
            if not set(pair) <= set(tr["variant"]):
                both = " and ".join(pair)
                typer.echo(
                    f"skipped {stem}: no finished flyer run with a trace for {both}, seed {seed}", err=True
                )
                continue
            arrays = {v: trace_arrays(last_test_trace(tr, v, "flyer", seed)) for v in pair}
            written += save_figure(figure_state_evolution(arrays, r.task("flyer").control_step), out, stem)
        flown = [v for p in FLIGHT_PAIRS for v in p if v in spec.variants]
        written += _flight_paths(source, r, run_ids, flown, seed, out)
    for p in written:
        typer.echo(str(p))

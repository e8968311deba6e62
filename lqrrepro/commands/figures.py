"""``lqrrepro figures``: the paper's Figure 3 (learning curves) and Figures 1-2 (2d-flyer state evolution)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import typer

from lqrrepro.commands._context import results
from lqrrepro.commands._options import FromExportOption, RecipeOption
from lqrrepro.paths import make_dir
from lqrrepro.recipe import load_recipe

if TYPE_CHECKING:
    from matplotlib.figure import Figure


def save_figure(fig: Figure, directory: Path, stem: str) -> list[Path]:
    """Write ``stem.pdf`` and ``stem.png`` (200 dpi) into the existing ``directory``; return both paths."""
    paths = [directory / f"{stem}.pdf", directory / f"{stem}.png"]
    from lqrrepro.analysis.figures import style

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
    from lqrrepro.analysis.figures import flight_path_variants, paper_figures
    from lqrrepro.analysis.table import table_spec
    from lqrrepro.store.frames import figure_frames

    r = load_recipe(recipe)
    make_dir(out, f"--out {out}")  # before the analysis, not after it
    spec = table_spec(r)
    frames = figure_frames(results(ctx, from_export), r, spec.variants, spec.envs, spec.seeds, seed,
                           flight_path_variants(spec.variants))  # fmt: skip
    drawn = paper_figures(*frames, r, spec.variants, spec.envs, spec.thresholds, seed)
    for line in drawn.skipped:
        typer.echo(line, err=True)
    for stem, fig in drawn.figures.items():
        for p in save_figure(fig, out, stem):
            typer.echo(str(p))

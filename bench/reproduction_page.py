"""docs/reproduction.md's generated block from one export directory alone (no database, no rerun).

    python bench/reproduction_page.py results/paper-seeds0-4 --figures docs/figures/reproduction \\
        --link figures/reproduction

prints the block (``lqrrepro.analysis.reproduction.render_page``) on stdout and writes its figures (per
task: ``learning_curves_<task>.png`` and ``rise_threshold_<task>.png``) into --figures, linked from the
page as --link/<name>. --explanations names the hand-written disagreements file
(docs/disagreements.toml) the page joins to the cells that disagree. The recipe is the export's
``recipe.json`` (``--recipe`` to override); the campaign's seeds are ``--seeds`` (default 0-4).
``make reproduction-page`` runs it through ``bench/fill_page.py``. A bad argument is one line on
stderr and exit code 2.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("export", type=Path, help="a directory written by lqrrepro export")
    ap.add_argument("--recipe", default=None, help="recipe name or path (default: EXPORT/recipe.json)")
    ap.add_argument("--seeds", default="0-4", help="the campaign's seeds, e.g. 0-4")
    ap.add_argument("--figures", type=Path, default=None, help="directory for the PNGs (default: none)")
    ap.add_argument("--link", default=None, help="the figures' directory as the page links it")
    ap.add_argument("--resamples", type=int, default=1000, help="bootstrap resamples of the threshold fit")
    ap.add_argument("--explanations", type=Path, default=None,
                    help="the disagreements file (e.g. docs/disagreements.toml; default: none)")  # fmt: skip
    args = ap.parse_args(argv)

    from lqrrepro.errors import LqrreproError

    try:
        text = page(args.export, args.recipe, args.seeds, args.figures, args.link, args.resamples,
                    args.explanations)  # fmt: skip
    except LqrreproError as e:
        print(f"Error: {e}", file=sys.stderr)
        return 2
    sys.stdout.write(text)
    return 0


def page(export: Path, recipe: str | None, seeds: str, figures: Path | None, link: str | None,
         resamples: int, explanations: Path | None = None) -> str:  # fmt: skip
    """Read the export, compute the page, write its figures, return its Markdown."""
    from lqrrepro.analysis.compare import read_published
    from lqrrepro.analysis.figures import (
        figure_learning_curves,
        figure_rise_vs_threshold,
        learning_curves,
        style,
    )
    from lqrrepro.analysis.reproduction import parse_explanations, render_page, reproduction, seeds_text
    from lqrrepro.analysis.stats import AnalysisError, published_cells
    from lqrrepro.analysis.table import table_spec
    from lqrrepro.recipe import RecipeError, load_recipe
    from lqrrepro.store.frames import ExportResults
    from lqrrepro.store.sweep import parse_seeds

    source = ExportResults(export)  # checks the directory first: a one-line error if it is no export
    if recipe is None:
        if not (export / "recipe.json").is_file():
            raise RecipeError(f"{export} has no recipe.json; name the recipe with --recipe")
        recipe = str(export / "recipe.json")
    r = load_recipe(recipe)
    spec = table_spec(r)
    campaign = parse_seeds(seeds)
    episodes = source.recipe_test_episodes(r, spec.variants, spec.envs, max(campaign) + 1)
    published = published_cells(read_published())
    notes = []
    if explanations is not None:
        if not explanations.is_file():
            raise AnalysisError(f"no disagreements file {explanations}; give an existing TOML file")
        notes = parse_explanations(explanations.read_text(), str(explanations))
    rep = reproduction(episodes, spec, published, campaign, resamples=resamples, explanations=notes)

    curve_links: dict[str, str] = {}
    threshold_links: dict[str, str] = {}
    if figures is not None:
        figures.mkdir(parents=True, exist_ok=True)
        base = link if link is not None else str(figures)
        eps = episodes[episodes["seed"].isin(list(campaign))]
        curves = learning_curves(eps) if len(eps) else None
        for env in spec.envs:
            if curves is not None and (curves["env"] == env).any():
                fig = figure_learning_curves(
                    curves[curves["env"] == env], spec.thresholds, [env], spec.variants
                )
                curve_links[env] = _save(fig, figures, base, f"learning_curves_{env}.png", style)
            if env in rep.study:
                fit, rise = rep.study[env]
                marks = {"recipe's": fit.recipe_threshold, "inferred": fit.best}
                fig = figure_rise_vs_threshold(rise, published, env, marks)
                threshold_links[env] = _save(fig, figures, base, f"rise_threshold_{env}.png", style)
    gains = _gain_lines(export, r, set(campaign))
    capture = _capture_lines(source, r, set(campaign))
    grids = _grid_lines(source, export, r, published)
    learning_end = _learning_end_lines(export, r, set(campaign))
    commits = (export / "commit.txt").read_text().split() if (export / "commit.txt").is_file() else []
    ran = f", runs by commit {', '.join(c[:10] for c in commits)}" if commits else ""
    src = f"`{export}/` (recipe {r.name}, seeds {seeds_text(campaign)}{ran})"
    return render_page(
        rep,
        source=src,
        curve_figures=curve_links,
        threshold_figures=threshold_links,
        gains=gains,
        capture=capture,
        learning_end=learning_end,
        grids=grids,
    )


def _grid_lines(source, export: Path, recipe, published) -> list[str]:  # noqa: ANN001
    """The campaign's grid studies of the export's finished runs (``lqrrepro sensitivity`` per grid)."""
    from lqrrepro.analysis.reproduction import render_grids
    from lqrrepro.analysis.sensitivity import grid_membership, grid_studies

    runs = grid_membership(source.runs_frame(recipe=recipe.name, states=("done",)), recipe)
    episodes = source.test_episodes_frame(recipe=recipe.name, states=("done",))
    return render_grids(grid_studies(runs, episodes, recipe, published), str(export))


def _capture_lines(source, recipe, seeds: set[int]) -> list[str]:  # noqa: ANN001
    """Where the capture runs' last test episodes went (analysis.capture), from the export's traces: the
    recipe's own runs and its grids', of the campaign's seeds."""
    from lqrrepro.analysis.capture import capture_entries, cell_capture, render_cell_capture
    from lqrrepro.analysis.table import ENV_TITLES

    runs = source.runs_frame(recipe=recipe.name, seeds=sorted(seeds), states=("done",))
    runs = runs[runs["variant"].str.fullmatch(r"(DQN|DDPG)-LQR(-LD)?")]
    if not len(runs):
        return []
    traces = source.traces(recipe=recipe.name, seeds=sorted(seeds), states=("done",),
                           variants=sorted(set(runs["variant"])))  # fmt: skip
    entries = capture_entries(traces, runs, recipe)
    return render_cell_capture(cell_capture(entries), ENV_TITLES) if len(entries) else []


def _gain_lines(export: Path, recipe, seeds: set[int]) -> list[str]:  # noqa: ANN001
    """The learned-gain table of the export's done -LD runs of the recipe's own point and the campaign's
    seeds, from runs.csv and diagnostics.jsonl (none if the export has no diagnostics)."""
    import json

    import numpy as np
    import pandas as pd

    from lqrrepro.analysis.learned_gains import cell_gains, gain_summary, render_cell_gains
    from lqrrepro.control.lqr import known_model_lqr
    from lqrrepro.envs import make_task
    from lqrrepro.store import export_files

    if not export_files.find(export, export_files.DIAGNOSTICS).is_file():
        return []
    runs = pd.read_csv(export / "runs.csv", dtype={"grid_point": str})
    own = runs["grid_point"].isna() | (runs["grid_point"] == "")
    runs = runs[own & (runs["state"] == "done") & runs["seed"].isin(seeds) & (runs["recipe"] == recipe.name)]
    diagnostics = [json.loads(line) for line in export_files.read_lines(export, export_files.DIAGNOSTICS)]
    ld_envs = set(runs.loc[runs["variant"].str.endswith("-LD"), "env"])
    norms = {e: float(np.linalg.norm(known_model_lqr(make_task(recipe, e)).K)) for e in ld_envs}
    summary = gain_summary(runs, diagnostics, norms)
    return render_cell_gains(cell_gains(summary), norms) if len(summary) else []


def _learning_end_lines(export: Path, recipe, seeds: set[int]) -> list[str]:  # noqa: ANN001
    """The end cells of the export's done runs that kept their learning episodes' returns, read from their
    tests and from their learning episodes (runs.csv, test_episodes.csv and diagnostics.jsonl)."""
    import json

    import pandas as pd

    from lqrrepro.analysis.compare import read_published
    from lqrrepro.analysis.learning_episodes import (
        cell_end_readings,
        latest_diagnostics,
        render_end_readings,
        run_end_readings,
    )
    from lqrrepro.analysis.stats import published_cells
    from lqrrepro.store import export_files

    if not export_files.find(export, export_files.DIAGNOSTICS).is_file():
        return []
    runs = pd.read_csv(export / "runs.csv", dtype={"grid_point": str})
    own = runs["grid_point"].isna() | (runs["grid_point"] == "")
    runs = runs[own & (runs["state"] == "done") & runs["seed"].isin(seeds) & (runs["recipe"] == recipe.name)]
    lines = export_files.read_lines(export, export_files.DIAGNOSTICS)
    diagnostics = latest_diagnostics(json.loads(line) for line in lines)
    per_run = run_end_readings(pd.read_csv(export / "test_episodes.csv"), runs, diagnostics)
    cells = cell_end_readings(per_run, published_cells(read_published()))
    return render_end_readings(cells) if len(cells) else []


def _save(fig, directory: Path, link: str, name: str, style) -> str:  # noqa: ANN001
    with style():
        fig.savefig(directory / name, dpi=150, metadata={"Software": None})
    return f"{link}/{name}"


if __name__ == "__main__":
    sys.exit(main())

"""``lqrrepro compare``: our Table 1 against the published one, cell by cell and claim by claim."""

from __future__ import annotations

import typer

from lqrrepro.commands._context import results
from lqrrepro.commands._options import (
    FromExportOption,
    RecipeOption,
    RiseAtOption,
    ThresholdOption,
    check_choice,
)
from lqrrepro.recipe import load_recipe


def compare(
    ctx: typer.Context,
    recipe: RecipeOption = "paper",
    fmt: str = typer.Option(
        "markdown", "--format", help="output format: markdown, latex, or csv (the cells, one row each)"
    ),
    allow_partial: bool = typer.Option(
        False, "--allow-partial", help="compare cells with fewer seeds than the recipe asks for"
    ),
    rise_at: RiseAtOption = None,
    threshold: ThresholdOption = [],  # noqa: B006
    from_export: FromExportOption = None,
) -> None:
    """Compare our Table 1 with the published one; decide each of the paper's claims on both.

    Every cell: consistent when |ours - paper| <= sqrt(ci_ours^2 + ci_paper^2). A cell with runs that never
    rose (†k) is a lower bound: slower than published (bound), not comparable (runs shorter than the
    published rise), or undecided. Ranks: Kendall's tau of the variants within each family, task and
    metric, cells with such runs left out. Claims: Welch tests and CI overlap at 95 % from mean, CI and n,
    Gehan's rank test on the runs where a rise cell has runs that never rose (the procedure is in
    lqrrepro/analysis/compare.py).

    Example:

    \b
    lqrrepro compare --format latex > paper/comparison.tex
    lqrrepro compare --format csv > comparison.csv
    lqrrepro compare --recipe demo --allow-partial
    lqrrepro compare --rise-at first
    lqrrepro compare --from-export results/paper-seeds0-4 --recipe results/paper-seeds0-4/recipe.json \\
        --allow-partial
    """
    from lqrrepro.analysis.compare import COMPARE_FORMATS, read_published, render_comparison
    from lqrrepro.analysis.compare import compare as compare_tables
    from lqrrepro.analysis.stats import cell_summaries, published_cells, run_summaries
    from lqrrepro.analysis.table import build_table, parse_thresholds, table_spec

    check_choice("format", fmt, COMPARE_FORMATS)
    r = load_recipe(recipe)
    spec = table_spec(r, rise_at=rise_at, thresholds=parse_thresholds(threshold))
    episodes = results(ctx, from_export).recipe_test_episodes(r, spec.variants, spec.envs, spec.seeds)
    # the runs as well as the cells: a claim on a censored rise cell is tested on the runs (Gehan)
    runs = run_summaries(episodes, spec.rise_rules, spec.run_lengths)
    ours = build_table(cell_summaries(runs), spec, allow_partial=allow_partial)
    result = compare_tables(ours, published_cells(read_published()), runs=runs)
    typer.echo(render_comparison(result, fmt), nl=False)

"""``lqrrepro table``: Table 1 of the paper from the finished runs in the database."""

from __future__ import annotations

from typing import TYPE_CHECKING

import typer

from lqrrepro.analysis import FORMATS
from lqrrepro.commands._context import results
from lqrrepro.commands._options import (
    FromExportOption,
    RecipeOption,
    RiseAtOption,
    ThresholdOption,
    check_choice,
)
from lqrrepro.recipe import load_recipe

if TYPE_CHECKING:
    from lqrrepro.analysis.stats import BoldRule


def table(
    ctx: typer.Context,
    recipe: RecipeOption = "paper",
    fmt: str = typer.Option("latex", "--format", help=f"output format: {', '.join(FORMATS)}"),
    bold: str = typer.Option("ci", "--bold", help="bold rule: ci (inside the best row's CI) or welch"),
    allow_partial: bool = typer.Option(
        False, "--allow-partial", help="show cells with fewer seeds than the recipe asks for (with their n)"
    ),
    rise_at: RiseAtOption = None,
    threshold: ThresholdOption = [],  # noqa: B006
    from_export: FromExportOption = None,
) -> None:
    """Print Table 1 (rise time and end performance, mean +- 95 % CI over seeds) to stdout.

    Only finished runs of the recipe (same name and content) count. A cell with fewer seeds than the
    recipe asks for is refused unless --allow-partial.

    Example:

    \b
    lqrrepro table > paper/results.tex
    lqrrepro table --recipe demo --format markdown --allow-partial
    lqrrepro table --rise-at first --threshold flyer=-7
    lqrrepro table --from-export results/paper-seeds0-4 --recipe results/paper-seeds0-4/recipe.json \\
        --allow-partial
    """
    from lqrrepro.analysis.table import parse_thresholds, render_table, table_cells, table_spec

    check_choice("format", fmt, FORMATS)
    check_choice("bold rule", bold, ("ci", "welch"))
    rule: BoldRule = "ci" if bold == "ci" else "welch"
    r = load_recipe(recipe)
    spec = table_spec(r, rise_at=rise_at, thresholds=parse_thresholds(threshold))
    episodes = results(ctx, from_export).recipe_test_episodes(r, spec.variants, spec.envs, spec.seeds)
    cells = table_cells(episodes, spec, allow_partial=allow_partial, bold=rule)
    typer.echo(render_table(cells, spec, fmt, rule), nl=False)

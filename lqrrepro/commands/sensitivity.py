"""``lqrrepro sensitivity``: how each cell moves with one setting, from the runs of ``queue --grid``."""

from __future__ import annotations

import typer

from lqrrepro.commands._context import results
from lqrrepro.commands._options import (
    EnvFilter,
    FromExportOption,
    RecipeOption,
    RiseAtOption,
    SeedsFilter,
    ThresholdOption,
    VariantFilter,
    check_choice,
)
from lqrrepro.recipe import load_recipe


def sensitivity(
    ctx: typer.Context,
    recipe: RecipeOption = "paper",
    key: str = typer.Option(
        ..., "--key", help="the grid key, e.g. ddpg.actor_learning_rate (KEY1:KEY2 joint)"
    ),
    variant: VariantFilter = [],  # noqa: B006 - never mutated
    env: EnvFilter = [],  # noqa: B006
    seeds: SeedsFilter = None,
    fmt: str = typer.Option("markdown", "--format", help="output format: markdown, csv or latex"),
    rise_at: RiseAtOption = None,
    threshold: ThresholdOption = [],  # noqa: B006
    end_tests: int | None = typer.Option(
        None, "--end-tests", help="end performance over each run's last N tests (default: the last 10 %)"
    ),
    from_export: FromExportOption = None,
) -> None:
    """One row per (variant, task, value of --key): rise and end performance with the published cell.

    The rows come from the finished runs of the recipe and of its grid (``queue --grid KEY=...``) whose
    grid point varies --key only; the recipe's own runs are the row of its value. A row is consistent
    with the paper when |ours - paper| <= sqrt(ci_ours^2 + ci_paper^2), as in ``compare``.

    Example:

    \b
    lqrrepro sensitivity --recipe sensitivity-ddpg --key ddpg.actor_learning_rate
    lqrrepro sensitivity --recipe smoke --key ddpg.actor_learning_rate --format csv
    lqrrepro sensitivity --from-export results/sensitivity-ddpg \\
        --recipe results/sensitivity-ddpg/recipe.json --key ddpg.warmup_transitions
    lqrrepro sensitivity --from-export results/paper-seeds0-4 --from-export results/cartpole-gamma \\
        --variant DQN --env cartpole --seeds 0-2 --key cartpole.protocol.gamma
    """
    from lqrrepro.analysis.compare import read_published
    from lqrrepro.analysis.sensitivity import (
        SENSITIVITY_FORMATS,
        check_keys,
        grid_membership,
        render_sensitivity,
        sensitivity_table,
    )
    from lqrrepro.analysis.stats import AnalysisError, published_cells
    from lqrrepro.analysis.table import parse_thresholds
    from lqrrepro.store.sweep import canonical_envs, canonical_variants, parse_seeds

    check_choice("format", fmt, SENSITIVITY_FORMATS)
    if end_tests is not None and end_tests < 1:
        raise AnalysisError(f"--end-tests {end_tests}: must be at least 1 (a count of test episodes)")
    r = load_recipe(recipe)
    keys = check_keys(r, key)
    thresholds = parse_thresholds(threshold)
    variants = canonical_variants(r, variant) if variant else tuple(r.sweep.variants)
    envs = canonical_envs(r, env) if env else tuple(r.sweep.envs)
    source = results(ctx, from_export)
    found = source.runs_frame(recipe=r.name, variants=variants, envs=envs, states=("done",))
    episodes = source.test_episodes_frame(recipe=r.name, variants=variants, envs=envs, states=("done",))
    if seeds is not None:
        # the same seeds at every value: a point whose runs have grown (a campaign's) compares like for like
        found = found[found["seed"].isin(parse_seeds(seeds))]
    runs = grid_membership(found, r)
    table = sensitivity_table(
        runs, episodes, r, keys, published_cells(read_published()), rise_at=rise_at, thresholds=thresholds,
        end_tests=end_tests,
    )  # fmt: skip
    if table.empty:
        raise AnalysisError(
            f"no finished runs of recipe {r.name} or of its grid over {key} for the selection"
        )
    typer.echo(render_sensitivity(table, fmt), nl=False)

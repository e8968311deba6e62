"""Print the end tests of each grid point of a study (lqrrepro.analysis.reproduction.end_tests), for a page.

    python bench/end_tests_table.py pendulum.protocol.reward_scale --db sqlite:///study.db [--recipe paper] \
        [--variant DQN ...] [--env pendulum ...] [--seeds 0-2]
    python bench/end_tests_table.py pendulum.protocol.reward_scale --from-export results/paper-seeds0-4 \
        --from-export results/dqn-reward-scale --variant DQN --env pendulum --seeds 0-2

For every finished run of the recipe and of its grid over KEY (``sensitivity``'s selection,
``grid_membership``): per value of KEY, variant and task, each run's last tenth of test episodes pooled
over its seeds, their mean (the cell's end performance), median, range, the share at or above the
paper's cell mean, and the lag-1 autocorrelation of each run's late tests (``end_tests``'s
``late_lag1``). A cell whose seeds scatter because a few greedy tests fail shows a median near the paper
and a mean below it.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import pandas as pd

from lqrrepro.analysis.compare import read_published
from lqrrepro.analysis.reproduction import end_tests
from lqrrepro.analysis.sensitivity import check_keys, format_grid_value, grid_membership
from lqrrepro.analysis.stats import published_cells
from lqrrepro.recipe import get_path, load_recipe
from lqrrepro.store.frames import open_results
from lqrrepro.store.sweep import parse_seeds


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("key", help="the grid key, e.g. pendulum.protocol.reward_scale")
    where_from = ap.add_mutually_exclusive_group(required=True)
    where_from.add_argument("--db", help="the study's database, e.g. sqlite:///study.db")
    where_from.add_argument(
        "--from-export",
        action="append",
        type=Path,
        help="an export directory (repeatable: read as one, as the commands' option)",
    )
    ap.add_argument("--recipe", default="paper")
    ap.add_argument("--variant", action="append", help="only this variant (repeatable)")
    ap.add_argument("--env", action="append", help="only this task (repeatable)")
    ap.add_argument("--seeds", help="only these seeds, e.g. 0-2")
    args = ap.parse_args(argv)
    recipe = load_recipe(args.recipe)
    keys = check_keys(recipe, args.key)
    source = open_results(args.db, args.from_export)
    where = {"recipe": recipe.name, "states": ("done",), "variants": args.variant, "envs": args.env}
    runs = grid_membership(source.runs_frame(**where), recipe)
    if args.seeds:
        runs = runs[runs["seed"].isin(parse_seeds(args.seeds))]
    episodes = source.test_episodes_frame(**where)
    published = published_cells(read_published())
    rows = []
    for run_ids, value in _points(runs, recipe, keys):
        cells = end_tests(episodes[episodes["run_id"].isin(run_ids)], published)
        rows += [[value, *r] for r in cells.itertuples(index=False)]
    head = ["value", "variant", "task", "runs", "end tests", "mean", "median", "range", "paper's mean",
            "at or above the paper's mean", "late tests' lag-1 r"]  # fmt: skip
    print("| " + " | ".join(head) + " |")
    print("|---|---|---|" + "---:|" * (len(head) - 3))
    for v, variant, env, n_runs, tests, mean, median, worst, best, paper, share, lag1 in rows:
        print(f"| {v} | {variant} | {env} | {n_runs} | {tests} | {mean:.4g} | {median:.4g} | "
              f"{worst:.4g} to {best:.4g} | {paper:.4g} | {100 * share:.0f} % | "
              f"{'-' if lag1 != lag1 else f'{lag1:.2f}'} |")  # fmt: skip


def _points(runs: pd.DataFrame, recipe, keys: tuple[str, ...]) -> list[tuple[list[int], str]]:  # noqa: ANN001
    """(run ids, the value text of ``keys``) per grid point over ``keys`` only, in the order of the values."""
    base = recipe.to_dict()
    out: dict[str, list[int]] = {}
    for row in runs.itertuples(index=False):
        if not set(row.point) <= set(keys):
            continue
        text = format_grid_value(tuple(row.point.get(k, get_path(base, k)) for k in keys))
        out.setdefault(text + ("" if row.point else " (recipe)"), []).append(int(row.run_id))
    return sorted(((ids, v) for v, ids in out.items()), key=lambda p: p[1])


if __name__ == "__main__":
    main()

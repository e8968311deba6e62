"""Print the end performance of an export's runs read from their test and from their learning episodes.

    python bench/end_episodes_table.py results/end-episodes [--campaign results/paper-seeds0-4]

For each done run of the export's recipe point (``lqrrepro.analysis.learning_episodes``): the end value from
its last tenth of test episodes (Table 1's reading) and from its last tenth of learning episodes (the
returns its diagnostics keep), and per cell the seeds' mean, CI and SD under each reading beside the
paper's. With ``--campaign``: whether the export's runs that share a run key with that export have the
same test returns, bit for bit (the same run, made again).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pandas as pd

from lqrrepro.analysis.compare import read_published
from lqrrepro.analysis.learning_episodes import (
    cell_end_readings,
    identical_tests,
    latest_diagnostics,
    learning_episode_frame,
    render_both_ways,
    render_end_readings,
    run_end_readings,
    seed_effects,
    table_both_ways,
)
from lqrrepro.analysis.stats import published_cells
from lqrrepro.analysis.table import ENV_TITLES, table_spec
from lqrrepro.recipe import load_recipe
from lqrrepro.store import export_files


def _num(x: float, digits: int = 1) -> str:
    return "-" if x != x else f"{x:.{digits}f}"


def _done(export: Path) -> pd.DataFrame:
    """The export's done runs of its recipe's own point."""
    runs = pd.read_csv(export / "runs.csv", dtype={"grid_point": str})
    return runs[(runs["state"] == "done") & (runs["grid_point"].fillna("") == "")]


def _print_effects(effects: pd.DataFrame) -> None:
    print("| variant | task | reading | n | episodes per run | seed SD | episode noise | F | p |")
    print("|---|---|---|---:|---:|---:|---:|---:|---:|")
    for e in effects.itertuples(index=False):
        print(
            f"| {e.variant} | {ENV_TITLES.get(e.env, e.env)} | {e.reading} | {e.n} | {e.episodes} | "
            f"{_num(e.sd)} | {_num(e.noise)} | {_num(e.f, 2)} | {_num(e.p, 3)} |"
        )
    below = int((effects["p"] > 0.05).sum())
    print()
    print(f"{below} of {len(effects)} cells: no seed effect beyond the episodes' noise at the 5 % level.")


def _print_table_1(export: Path, runs: pd.DataFrame, tests: pd.DataFrame, diagnostics: dict) -> None:
    """The runs' Table 1 cells, rise and end, read from the tests and from the learning episodes."""
    recipe = load_recipe(str(export / "recipe.json"))
    envs = sorted(set(runs["env"]))
    control = {e: recipe.task(e).control_step for e in envs}
    full = {e: recipe.task(e).steps_per_episode for e in envs}  # only for runs that kept no lengths
    learning = learning_episode_frame(runs, diagnostics, control, full)
    both = table_both_ways(tests.assign(run_id=tests["run_key"]), learning, table_spec(recipe),
                           published_cells(read_published()))  # fmt: skip
    print(
        f"Table 1's cells of these runs ({learning['run_id'].nunique()} with their learning episodes), "
        "read from the test episodes and from the learning episodes (the same rise rule and end fraction):"
    )
    print()
    print("\n".join(render_both_ways(both)))


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("export", type=Path)
    ap.add_argument("--campaign", type=Path, help="an export the runs are compared with, run key by run key")
    args = ap.parse_args(argv)
    runs = _done(args.export)
    tests = pd.read_csv(args.export / "test_episodes.csv")
    lines = export_files.read_lines(args.export, export_files.DIAGNOSTICS)
    diagnostics = latest_diagnostics(json.loads(line) for line in lines)
    per_run = run_end_readings(tests, runs, diagnostics)
    if args.campaign is not None:
        campaign_tests = pd.read_csv(args.campaign / "test_episodes.csv")
        same = identical_tests(tests, campaign_tests)
        print(
            f"The export's runs against {args.campaign}'s (the same run keys): "
            f"{int(same['identical'].sum())} of {len(same)} have every one of their test returns the same, "
            f"bit for bit ({int(same['tests'].sum())} tests compared)."
        )
        print()
    wide = per_run.pivot_table(
        index=["variant", "env", "seed"], columns="reading", values=["end", "episodes", "noise"]
    )
    print(
        "| variant | task | seed | end, tests | of tests | noise | end, learning episodes | of episodes "
        "| noise |"
    )
    print("|---|---|---:|---:|---:|---:|---:|---:|---:|")
    for (variant, env, seed), r in wide.iterrows():
        cols = []
        for reading in ("tests", "learning"):
            e = r.get(("end", reading), float("nan"))
            k = r.get(("episodes", reading), float("nan"))
            cols += [_num(e), "-" if k != k else str(int(k)), _num(r.get(("noise", reading), float("nan")))]
        print(f"| {variant} | {ENV_TITLES.get(env, env)} | {seed} | " + " | ".join(cols) + " |")
    print()
    cells = cell_end_readings(per_run, published_cells(read_published()))
    print("\n".join(render_end_readings(cells)))
    print()
    _print_effects(seed_effects(per_run, "learning"))
    print()
    _print_table_1(args.export, runs, tests, diagnostics)


if __name__ == "__main__":
    main()

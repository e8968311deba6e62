"""Table 1 read from a run's learning episodes as well as from its greedy test episodes.

The paper: "the end performance is the mean of the cumulative episode reward over the last 10% of the
episodes of each run". decisions.md reads the test episodes (Table 1's reading, ``stats.end_performance``
of a run's tests: 10 of a pendulum run's 91); the learning episodes, with their exploration, are ten times
as many (91 of 910). Since ebfda45 the learner keeps each learning episode's return and length in its
run's diagnostics (``learning_returns``, ``learning_episode_steps``), so both readings come from one run.
(docs/end-episodes.md measured it: the paper's end cells are the tests'.)

End, per run (:func:`run_end_readings`) and reading: the end value, the number of episodes it averages,
and their noise (the within-run SD of the averaged episodes over sqrt(k): the seed SD seeds with one
policy would show). Per cell (:func:`cell_end_readings`): mean, 95 % CI and seed SD against the published
cell, its seed SD (recovered from its CI), ``compare``'s cell rule and the one-sided F test of a wider
spread. :func:`seed_effects`: whether a cell's seeds differ beyond that noise (one-way analysis of
variance). Rise and end with Table 1's own code: :func:`learning_episode_frame` gives the learning
episodes the shape of test episodes, and :func:`table_both_ways` reads a run's cells both ways.

All pure.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np
import pandas as pd
from scipy import stats as sps

from lqrrepro.analysis.compare import compare_cells
from lqrrepro.analysis.stats import (
    END_FRACTION,
    METRIC_TITLES,
    end_count,
    mean_ci,
    sd_from_half_width,
    variant_order,
    wider_spread_p,
)
from lqrrepro.analysis.table import ENV_TITLES, TableSpec, format_mean_ci, format_published, table_cells
from lqrrepro.envs.registry import env_order

READINGS = ("tests", "learning")
"test episodes (the recipe's reading) and learning episodes"

RUN_COLUMNS = ("run_key", "variant", "env", "seed", "reading", "episodes", "end", "noise")
CELL_COLUMNS = (
    "variant", "env", "reading", "n", "episodes", "mean", "ci", "sd", "noise", "paper_mean", "paper_ci",
    "paper_sd", "consistent", "spread_p",
)  # fmt: skip


def _tail(values: np.ndarray, fraction: float) -> np.ndarray:
    return values[-end_count(len(values), fraction) :]


def latest_diagnostics(rows: Iterable[Mapping[str, Any]]) -> dict[str, dict[str, Any]]:
    """run_key -> the diagnostics of its latest attempt, from an export's diagnostics rows (run_key,
    attempt, data: the object or its JSON text)."""
    latest: dict[str, tuple[int, dict[str, Any]]] = {}
    for d in rows:
        data = json.loads(d["data"]) if isinstance(d["data"], str) else dict(d["data"])
        attempt = int(d.get("attempt", 0))
        if d["run_key"] not in latest or attempt >= latest[d["run_key"]][0]:
            latest[d["run_key"]] = (attempt, data)
    return {k: v for k, (_, v) in latest.items()}


def run_end_readings(
    test_episodes: pd.DataFrame,
    runs: pd.DataFrame,
    diagnostics: Mapping[str, Mapping[str, Any]],
    fraction: float = END_FRACTION,
) -> pd.DataFrame:
    """Each run's end value under both readings (columns ``RUN_COLUMNS``; ``noise`` is the within-run SD
    of the averaged episodes over sqrt(their number)).

    ``test_episodes``: run_key, test_index, return; ``runs``: run_key, variant, env, seed (done runs);
    ``diagnostics``: run_key -> the run's diagnostics (:func:`latest_diagnostics`). A run without
    ``learning_returns`` (made before the learner kept them) or with an unknown one among its last tenth
    has no learning reading.
    """
    tests = {k: g.sort_values("test_index")["return"].to_numpy(float) for k, g in
             test_episodes.groupby("run_key", sort=False)}  # fmt: skip
    rows = []
    for r in runs.itertuples(index=False):
        kept = diagnostics.get(r.run_key, {}).get("learning_returns")
        learning = None if kept is None else np.array([np.nan if x is None else x for x in kept], float)
        for reading, values in (("tests", tests.get(r.run_key)), ("learning", learning)):
            if values is None or len(values) == 0:
                continue
            tail = _tail(values, fraction)
            if np.isnan(tail).any():
                continue
            noise = float(tail.std(ddof=1) / math.sqrt(len(tail))) if len(tail) > 1 else math.nan
            rows.append([r.run_key, r.variant, r.env, int(r.seed), reading, len(tail), float(tail.mean()),
                         noise])  # fmt: skip
    return pd.DataFrame(rows, columns=list(RUN_COLUMNS))


def cell_end_readings(per_run: pd.DataFrame, published: pd.DataFrame) -> pd.DataFrame:
    """Per (variant, env, reading): the seeds' end values against the published end cell (columns
    ``CELL_COLUMNS``; ``noise`` the rms of the runs' noise, ``spread_p`` the one-sided F test that our
    seeds scatter more widely than the paper's 20). Only the runs that have both readings enter, so the
    two readings of a cell are of the same seeds. ``published``: ``stats.published_cells``."""
    both = per_run.groupby("run_key")["reading"].nunique()
    per_run = per_run[per_run["run_key"].isin(both[both == len(READINGS)].index)]
    paper = published[published["metric"] == "end"].set_index(["variant", "env"])
    rows = []
    for (variant, env, reading), g in per_run.groupby(["variant", "env", "reading"], sort=False):
        m = mean_ci(g["end"].to_numpy(float))
        sd = float(g["end"].std(ddof=1)) if len(g) > 1 else math.nan
        pm, pc, pn = (float(paper.loc[(variant, env), c]) if (variant, env) in paper.index else math.nan
                      for c in ("mean", "ci", "n"))  # fmt: skip
        paper_sd = sd_from_half_width(pc, int(pn)) if pn == pn else math.nan
        rows.append({
            "variant": variant, "env": env, "reading": reading, "n": m.n,
            "episodes": int(g["episodes"].max()), "mean": m.mean, "ci": m.ci, "sd": sd,
            "noise": float(np.sqrt(np.mean(g["noise"] ** 2))),
            "paper_mean": pm, "paper_ci": pc, "paper_sd": paper_sd,
            "spread_p": wider_spread_p(sd, m.n, paper_sd, int(pn)) if pn == pn else math.nan,
        })  # fmt: skip
    cells = pd.DataFrame(rows, columns=[c for c in CELL_COLUMNS if c != "consistent"])
    cells["consistent"] = pd.Series(pd.NA, index=cells.index, dtype="object")
    for _, g in cells.groupby("reading", sort=False):
        ours = g.assign(metric="end", n_censored=0)
        verdict = compare_cells(ours, published).set_index(["variant", "env"])["consistent"]
        cells.loc[g.index, "consistent"] = [
            verdict.get((v, e), pd.NA) for v, e in zip(g["variant"], g["env"], strict=True)
        ]
    if cells.empty:
        return cells[list(CELL_COLUMNS)]
    key = cells.apply(
        lambda r: (env_order(r["env"]), variant_order(r["variant"]), READINGS.index(r["reading"])), axis=1
    )
    return cells.loc[key.sort_values().index, list(CELL_COLUMNS)].reset_index(drop=True)


SEED_EFFECT_COLUMNS = ("variant", "env", "reading", "n", "episodes", "sd", "noise", "f", "p")


def seed_effects(per_run: pd.DataFrame, reading: str = "tests") -> pd.DataFrame:
    """Per cell: do its seeds differ by more than the noise of the episodes each end value averages?

    One-way analysis of variance of the averaged episodes with the seed as the factor: ``f`` is the
    seeds' end-value variance over the mean of their within-run variances divided by their episode counts
    (``sd**2 / mean(noise**2)``), ``p`` its upper tail on (n - 1, sum(k - 1)) degrees of freedom. An
    ``f`` near 1 says seeds that had learnt the same policy would scatter as widely. Columns
    ``SEED_EFFECT_COLUMNS``; cells with fewer than 2 runs are left out."""
    rows = []
    for (variant, env), g in per_run[per_run["reading"] == reading].groupby(["variant", "env"], sort=False):
        if len(g) < 2 or (g["episodes"] < 2).any():
            continue
        sd = float(g["end"].std(ddof=1))
        noise2 = float(np.mean(g["noise"] ** 2))
        f = sd**2 / noise2 if noise2 > 0 else math.inf
        p = float(sps.f.sf(f, len(g) - 1, int((g["episodes"] - 1).sum())))
        rows.append([variant, env, reading, len(g), int(g["episodes"].max()), sd, math.sqrt(noise2), f, p])
    out = pd.DataFrame(rows, columns=list(SEED_EFFECT_COLUMNS))
    key = out.apply(lambda r: (env_order(r["env"]), variant_order(r["variant"])), axis=1)
    return out.loc[key.sort_values().index].reset_index(drop=True) if len(out) else out


def learning_episode_frame(
    runs: pd.DataFrame,
    diagnostics: Mapping[str, Mapping[str, Any]],
    control_step: Mapping[str, float],
    steps_per_episode: Mapping[str, int] | None = None,
) -> pd.DataFrame:
    """The runs' learning episodes in the shape of test episodes, so Table 1's code reads them as it reads
    the tests (``stats.run_summaries``, ``table.build_table``): one row per learning episode with run_id
    (the run's key), variant, env, seed, test_index (the episode's index), learning_time (at its end),
    return and steps.

    An episode's length is its ``learning_episode_steps`` entry; a run that kept only its returns (made
    before the learner kept the lengths) takes ``steps_per_episode[env]``, right only for a task whose
    episodes all run their full length. A run with an unknown return or length is left out whole.
    """
    frames = []
    for r in runs.itertuples(index=False):
        diag = diagnostics.get(r.run_key, {})
        returns = diag.get("learning_returns")
        if not returns or any(x is None for x in returns):
            continue
        steps = diag.get("learning_episode_steps")
        if steps is None and steps_per_episode is not None and r.env in steps_per_episode:
            steps = [steps_per_episode[r.env]] * len(returns)
        if steps is None or len(steps) != len(returns) or any(x is None for x in steps):
            continue
        steps_arr = np.asarray(steps, dtype=np.int64)
        frames.append(pd.DataFrame({
            "run_id": r.run_key, "variant": r.variant, "env": r.env, "seed": int(r.seed),
            "test_index": np.arange(len(returns)),
            "learning_time": np.cumsum(steps_arr) * control_step[r.env],
            "return": np.asarray(returns, dtype=float), "steps": steps_arr,
        }))  # fmt: skip
    columns = ["run_id", "variant", "env", "seed", "test_index", "learning_time", "return", "steps"]
    return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame(columns=columns)


BOTH_COLUMNS = ("variant", "env", "metric", "n", "tests_mean", "tests_ci", "tests_verdict", "learning_mean",
                "learning_ci", "learning_verdict", "paper_mean", "paper_ci")  # fmt: skip


def table_both_ways(
    tests: pd.DataFrame, learning: pd.DataFrame, spec: TableSpec, published: pd.DataFrame
) -> pd.DataFrame:
    """Table 1's cells of the runs in ``learning`` (:func:`learning_episode_frame`), read from their test
    episodes (``tests``, the same run_id) and from their learning episodes, each with ``compare``'s
    verdict against ``published`` (``stats.published_cells``). Columns ``BOTH_COLUMNS``; only cells with
    runs, in the paper's order."""
    tests = tests[tests["run_id"].isin(set(learning["run_id"]))]
    read = {
        name: compare_cells(table_cells(eps, spec, allow_partial=True), published).set_index(
            ["variant", "env", "metric"]
        )
        for name, eps in (("tests", tests), ("learning", learning))
    }
    rows = []
    for key, t in read["tests"].iterrows():
        if t["n"] == 0 or key not in read["learning"].index:
            continue
        lr = read["learning"].loc[key]
        rows.append([*key, int(t["n"]), t["mean"], t["ci"], t["verdict"], lr["mean"], lr["ci"], lr["verdict"],
                     t["paper_mean"], t["paper_ci"]])  # fmt: skip
    return pd.DataFrame(rows, columns=list(BOTH_COLUMNS))


def _num(x: float, digits: int = 1) -> str:
    return "-" if x != x else f"{x:.{digits}f}"


def render_end_readings(cells: pd.DataFrame) -> list[str]:
    """:func:`cell_end_readings` as a markdown table."""
    out = ["| variant | task | reading | n | episodes per run | ours | seed SD | of it, episode noise "
           "| paper | paper's seed SD | consistent | wider spread p |",
           "|---|---|---|---:|---:|---:|---:|---:|---:|---:|---|---:|"]  # fmt: skip
    for c in cells.itertuples(index=False):
        m, ci = format_published(c.paper_mean, c.paper_ci)
        word = "n/a" if c.consistent is pd.NA else ("yes" if bool(c.consistent) else "no")
        out.append(
            f"| {c.variant} | {ENV_TITLES.get(c.env, c.env)} | {c.reading} | {c.n} | {c.episodes} | "
            f"{_pm(c.mean, c.ci)} | {_num(c.sd)} | {_num(c.noise)} | {m} ± {ci} | {_num(c.paper_sd)} | "
            f"{word} | {_num(c.spread_p, 3)} |"
        )
    return out


def _pm(mean: float, ci: float) -> str:
    m, c = format_mean_ci(mean, ci)
    return m if c == "-" else f"{m} ± {c}"


def render_both_ways(cells: pd.DataFrame) -> list[str]:
    """:func:`table_both_ways` as a markdown table."""
    out = ["| variant | task | metric | n | from the tests | consistent | from the learning episodes | "
           "consistent | paper |", "|---|---|---|---:|---:|---|---:|---|---:|"]  # fmt: skip
    for c in cells.itertuples(index=False):
        m, ci = format_published(c.paper_mean, c.paper_ci)
        out.append(
            f"| {c.variant} | {ENV_TITLES.get(c.env, c.env)} | {METRIC_TITLES[c.metric].name} | {c.n} | "
            f"{_pm(c.tests_mean, c.tests_ci)} | {c.tests_verdict} | {_pm(c.learning_mean, c.learning_ci)} | "
            f"{c.learning_verdict} | {m} ± {ci} |"
        )
    return out


def identical_tests(ours: pd.DataFrame, reference: pd.DataFrame) -> pd.DataFrame:
    """For each run key in both frames (run_key, test_index, return): how many tests both hold and whether
    every one of them is the same float (columns run_key, tests, identical)."""
    shared = ours.merge(reference, on=["run_key", "test_index"], suffixes=("", "_ref"))
    rows = [
        [key, len(g), bool((g["return"].to_numpy() == g["return_ref"].to_numpy()).all())]
        for key, g in shared.groupby("run_key", sort=False)
    ]
    return pd.DataFrame(rows, columns=["run_key", "tests", "identical"])

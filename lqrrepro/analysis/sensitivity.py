"""Sensitivity of each published cell to one setting: the grid runs of ``queue --grid``, row by value.

A run belongs to recipe R's grid when its stored run key is the key of R varied by its stored grid
point (``runs.grid_point``; none for R's own runs). :func:`grid_membership` checks that from the keys,
so a run queued with other ``--set`` overrides under the same recipe name never mixes in. For a key (or
``:``-joined keys varied together) the rows are the runs whose grid point varies only that key, grouped
by (variant, task, value); R's own runs are the row of R's value (a variant and task with no run at
another value is left out when others have one: the key did not vary there). Each row carries rise time
and end performance (mean +- 95 % CI, n, censored runs) under the recipe's rise rule, the published cell,
and whether they are consistent (the cell rule of ``compare``: ``|ours - paper| <= sqrt(ci^2 + ci_paper^2)``).

Each row of another value than the recipe's also carries two-sample p-values against the recipe's own
row of that variant and task (``rise_p``, ``end_p``): is the distribution over seeds of the rise time, and
of the end performance, consistent with the recipe's? Both are the exact permutation test of the
Wilcoxon-Mann-Whitney rank sum (``stats.rank_permutation_p``); the rise times enter with their censoring
(runs that never rose tie above every risen run, both sides censored at the shorter run length:
Gehan's test, ``stats.censored_rise_test``). A rank test because the per-seed distributions are not
normal (failed seeds make them bimodal) and, at 10 seeds a side, the permutation null is exact where
t-tests and asymptotic approximations are not; Gehan rather than the log-rank test because every
censoring happens at one time, the run length, after all observed rises, where Gehan's statistic is the
plain rank sum and the log-rank test's proportional-hazards weighting buys nothing. The p-values are per
row, not corrected for the number of rows compared.
All pure: :mod:`lqrrepro.commands.sensitivity` reads the database.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import pandas as pd

from lqrrepro.analysis.stats import (
    METRIC_TITLES,
    AnalysisError,
    cell_summaries,
    censored_rise_test,
    rank_permutation_p,
    run_summaries,
    variant_order,
)
from lqrrepro.analysis.table import ENV_TITLES, format_mean_ci, format_published, run_length_s, table_spec
from lqrrepro.envs.registry import env_order
from lqrrepro.recipe import Recipe, RecipeError, get_path

SENSITIVITY_FORMATS = ("markdown", "csv", "latex")
SENSITIVITY_COLUMNS = (
    "variant",
    "env",
    "key",
    "value",
    "recipe_value",
    "n",
    "rise_mean",
    "rise_ci",
    "n_censored",
    "end_mean",
    "end_ci",
    "paper_rise_mean",
    "paper_rise_ci",
    "paper_end_mean",
    "paper_end_ci",
    "rise_consistent",
    "end_consistent",
    "rise_p",
    "end_p",
)


def grid_membership(runs: pd.DataFrame, recipe: Recipe) -> pd.DataFrame:
    """The runs of ``runs`` (a ``runs_frame``) that are ``recipe``'s own or its grid's, with ``point``.

    Adds a ``point`` column (dict, empty for the recipe's own runs); drops every other run.
    """
    keep, points = [], []
    varied: dict[str, Recipe | None] = {}
    for row in runs.itertuples(index=False):
        text = row.grid_point if isinstance(row.grid_point, str) and row.grid_point else "{}"
        if text not in varied:
            try:
                varied[text] = recipe.replace(json.loads(text)) if text != "{}" else recipe
            except RecipeError:
                varied[text] = None  # a point this lqrrepro cannot build (an older recipe schema)
        r = varied[text]
        ok = r is not None and r.run_key(row.variant, row.env, int(row.seed)) == row.run_key
        keep.append(ok)
        points.append(json.loads(text) if ok else None)
    out = runs[keep].copy()
    out["point"] = [p for p, k in zip(points, keep, strict=True) if k]
    return out


def sensitivity_table(
    runs: pd.DataFrame,
    episodes: pd.DataFrame,
    recipe: Recipe,
    keys: Sequence[str],
    published: pd.DataFrame,
    *,
    rise_at: str | None = None,
    thresholds: Mapping[str, float] | None = None,
    end_tests: int | None = None,
) -> pd.DataFrame:
    """One row per (variant, env, value of ``keys``): our cells under that value and the published ones.

    ``end_tests``: end performance as the mean of each run's last that many test episodes instead of
    Table 1's last 10 % (a study's own reading; the published cells stay Table 1's).

    ``runs``: the output of :func:`grid_membership` for finished runs; ``episodes``: their test episodes;
    ``published``: ``stats.published_cells`` (long). Rows in the paper's order, values ascending.
    """
    key_set = set(keys)
    name = ":".join(keys)
    base = recipe.to_dict()
    recipe_value = tuple(get_path(base, k) for k in keys)
    spec = table_spec(recipe, rise_at=rise_at, thresholds=thresholds)
    rows: list[dict[str, Any]] = []
    sel = runs[[set(p) <= key_set for p in runs["point"]]]
    groups: dict[tuple[Any, ...], list[int]] = {}
    for row in sel.itertuples(index=False):
        value = tuple(row.point.get(k, base_v) for k, base_v in zip(keys, recipe_value, strict=True))
        groups.setdefault(tuple(json.dumps(v) for v in value), []).append(int(row.run_id))
    paper = published.set_index(["variant", "env", "metric"])
    per_run: dict[tuple[str, ...], tuple[pd.DataFrame, dict[str, float]]] = {}  # by JSON of the value
    for value_key, run_ids in groups.items():
        value = tuple(json.loads(v) for v in value_key)
        varied = recipe.replace(dict(zip(keys, value, strict=True)))
        eps = episodes[episodes["run_id"].isin(run_ids)]
        if eps.empty:
            continue
        lengths = {e: run_length_s(varied, e) for e in spec.envs}
        summaries = run_summaries(eps, spec.rise_rules, lengths, end_tests=end_tests)
        per_run[value_key] = (summaries, lengths)
        cells = cell_summaries(summaries)
        for (variant, env), g in cells.groupby(["variant", "env"], sort=False):
            c = g.set_index("metric")
            row: dict[str, Any] = {
                "variant": variant,
                "env": env,
                "key": name,
                "value": format_grid_value(value),
                "recipe_value": value == recipe_value,
                "n": int(c.loc["rise", "n"]),
                "rise_mean": float(c.loc["rise", "mean"]),
                "rise_ci": float(c.loc["rise", "ci"]),
                "n_censored": int(c.loc["rise", "n_censored"]),
                "end_mean": float(c.loc["end", "mean"]),
                "end_ci": float(c.loc["end", "ci"]),
                "_sort": value,
                "_key": value_key,
            }
            for metric in ("rise", "end"):
                pm, pc = (float("nan"), float("nan"))
                if (variant, env, metric) in paper.index:
                    pm, pc = (float(x) for x in paper.loc[(variant, env, metric), ["mean", "ci"]])
                row[f"paper_{metric}_mean"], row[f"paper_{metric}_ci"] = pm, pc
                ours, ci = row[f"{metric}_mean"], row[f"{metric}_ci"]
                bound = (ci**2 + pc**2) ** 0.5
                row[f"{metric}_consistent"] = (
                    pd.NA if pd.isna(bound) or pd.isna(pm) else bool(abs(ours - pm) <= bound)
                )
            rows.append(row)
    recipe_key = tuple(json.dumps(v) for v in recipe_value)
    for row in rows:
        row["rise_p"], row["end_p"] = _against_recipe(per_run, row.pop("_key"), recipe_key, row)
    out = pd.DataFrame(rows, columns=[*SENSITIVITY_COLUMNS, "_sort"])
    if out.empty:
        return out.drop(columns="_sort")
    # A (variant, task) with only the recipe's own value says nothing about the key (a DQN row for a DDPG
    # setting) once another one was varied; it is left out then.
    values = out.groupby(["variant", "env"])["value"].transform("nunique")
    if (values > 1).any():
        out = out[values > 1]
    out["_v"] = out["variant"].map(variant_order)
    out["_e"] = out["env"].map(env_order)
    out["_s"] = out["_sort"].map(_sortable)
    out = out.sort_values(["_v", "_e", "_s"], kind="stable")
    return out.drop(columns=["_sort", "_v", "_e", "_s"]).reset_index(drop=True)


@dataclass(frozen=True)
class GridStudy:
    """One grid of a run set, as ``sensitivity --key KEYS --seeds SEEDS`` shows it (:func:`grid_studies`)."""

    keys: tuple[str, ...]
    seeds: tuple[int, ...]
    "the seeds of the grid's runs; the recipe's own row is read at the same seeds"
    table: pd.DataFrame
    ":func:`sensitivity_table` of the grid's variants and tasks at those seeds"


def grid_studies(
    runs: pd.DataFrame, episodes: pd.DataFrame, recipe: Recipe, published: pd.DataFrame
) -> list[GridStudy]:
    """Every grid among ``runs`` (a :func:`grid_membership` frame of finished runs), in the order its first
    run comes: the runs whose points vary the same keys, beside the recipe's own runs of the same variants,
    tasks and seeds (like for like, where the recipe's cells have more seeds than the grid's)."""
    studies = []
    for keys in dict.fromkeys(tuple(p) for p in runs["point"] if p):
        grid = runs[[tuple(p) == keys for p in runs["point"]]]
        seeds = tuple(sorted(int(s) for s in set(grid["seed"])))
        cells = set(zip(grid["variant"], grid["env"], strict=True))
        of_cells = pd.Series([(v, e) in cells for v, e in zip(runs["variant"], runs["env"], strict=True)],
                             index=runs.index)  # fmt: skip
        sel = runs[runs["seed"].isin(seeds) & of_cells]
        eps = episodes[episodes["run_id"].isin(sel["run_id"])]
        studies.append(GridStudy(keys, seeds, sensitivity_table(sel, eps, recipe, keys, published)))
    return studies


def _against_recipe(
    per_run: Mapping[tuple[str, ...], tuple[pd.DataFrame, dict[str, float]]],
    value: tuple[str, ...],
    recipe_value: tuple[str, ...],
    row: Mapping[str, Any],
) -> tuple[float, float]:
    """(rise p, end p) of the row's runs against the recipe value's runs of its variant and task; NaN for
    the recipe's own row and where the recipe has no runs there (module docstring: the test)."""
    if value == recipe_value or recipe_value not in per_run or value not in per_run:
        return float("nan"), float("nan")

    def runs_of(v: tuple[str, ...]) -> tuple[pd.DataFrame, float]:
        frame, lengths = per_run[v]
        sel = frame[(frame["variant"] == row["variant"]) & (frame["env"] == row["env"])]
        return sel, lengths[row["env"]]

    (ours, length), (base, base_length) = runs_of(value), runs_of(recipe_value)
    if base.empty:
        return float("nan"), float("nan")
    censor_at = min(length, base_length)
    rise_p = censored_rise_test(
        ours["rise"].to_numpy(), ours["censored"].to_numpy(),
        base["rise"].to_numpy(), base["censored"].to_numpy(), censor_at,
    ).p  # fmt: skip
    return rise_p, rank_permutation_p(ours["end"].to_numpy(), base["end"].to_numpy())


def _sortable(value: tuple[Any, ...]) -> tuple[Any, ...]:
    return tuple(
        (0, v) if isinstance(v, int | float) and not isinstance(v, bool) else (1, str(v)) for v in value
    )


def format_grid_value(value: tuple[Any, ...]) -> str:
    """A grid value as the tables print it: numbers with %g, strings and lists as JSON, joined by ":"."""

    def one(v: Any) -> str:
        return json.dumps(v) if isinstance(v, str | list) else f"{v:g}" if isinstance(v, float) else str(v)

    return ":".join(one(v) for v in value)


def check_keys(recipe: Recipe, key_spec: str) -> tuple[str, ...]:
    """``"a.b:c.d"`` -> ``("a.b", "c.d")``, each a leaf key of ``recipe`` (else a one-line error)."""
    keys = tuple(k.strip() for k in key_spec.split(":"))
    base = recipe.to_dict()
    for key in keys:
        v = get_path(base, key)
        if v is None:
            raise AnalysisError(f"bad --key {key_spec!r}: recipe {recipe.name} has no key {key!r}")
        if isinstance(v, dict):
            raise AnalysisError(
                f"bad --key {key_spec!r}: {key} is a table; name one of: {', '.join(sorted(v))}"
            )
    return keys


# --------------------------------------------------------------------------------------------
# Rendering.
# --------------------------------------------------------------------------------------------


def _word(x: object) -> str:
    return "-" if x is pd.NA or x is None or (isinstance(x, float) and pd.isna(x)) else "yes" if x else "no"


def _p(p: float) -> str:
    """A p-value to 2 significant digits ("-" where there is none: the recipe's own row)."""
    return "-" if pd.isna(p) else f"{p:.2g}"


def _pair(mean: float, ci: float, censored: int = 0, published: bool = False) -> str:
    m, c = (format_published if published else format_mean_ci)(mean, ci)
    cell = m if c == "-" else f"{m} ± {c}"
    return cell + (f" †{censored}" if censored else "")


def render_sensitivity(table: pd.DataFrame, fmt: str) -> str:
    """The table as markdown (one row per value, the recipe's own value marked), csv or latex."""
    if fmt not in SENSITIVITY_FORMATS:
        raise AnalysisError(f"unknown sensitivity format {fmt!r}; valid: {', '.join(SENSITIVITY_FORMATS)}")
    if fmt == "csv":
        return table.to_csv(index=False)
    rise, end = METRIC_TITLES["rise"].heading, METRIC_TITLES["end"].heading
    head = ["variant", "task", "value", "n", rise, "paper rise", "consistent", end, "paper end", "consistent",
            "rise p vs recipe", "end p vs recipe"]  # fmt: skip
    body = []
    for r in table.itertuples(index=False):
        value = f"{r.value} (recipe)" if r.recipe_value else r.value
        body.append([
            r.variant, ENV_TITLES.get(r.env, r.env), value, str(r.n),
            _pair(r.rise_mean, r.rise_ci, r.n_censored),
            _pair(r.paper_rise_mean, r.paper_rise_ci, published=True), _word(r.rise_consistent),
            _pair(r.end_mean, r.end_ci), _pair(r.paper_end_mean, r.paper_end_ci, published=True),
            _word(r.end_consistent), _p(r.rise_p), _p(r.end_p),
        ])  # fmt: skip
    if fmt == "markdown":
        lines = ["| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]
        lines += ["| " + " | ".join(row) + " |" for row in body]
        return "\n".join(lines) + "\n"
    from lqrrepro.analysis.compare import tex_escape  # which writes ± and † as LaTeX too

    lines = ["\\begin{tabular}{lll" + "r" * (len(head) - 3) + "}", "\\hline"]
    lines.append(" & ".join(tex_escape(h) for h in head) + " \\\\")
    lines.append("\\hline")
    lines += [" & ".join(tex_escape(c) for c in row) + " \\\\" for row in body]
    lines += ["\\hline", "\\end{tabular}"]
    return "\n".join(lines) + "\n"

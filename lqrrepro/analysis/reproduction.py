"""docs/reproduction.md: Table 1 reproduced, from the test episodes of one campaign (an export).

:func:`reproduction` computes everything the page shows from the finished runs' test episodes; every
number comes from the analysis modules the commands use, none is computed here a second way:

* progress: how many of the campaign's runs (the recipe's variants x tasks x the campaign's seeds) are in;
* Table 1 side by side with the published cells (``table.table_cells`` with ``allow_partial``, and
  ``compare.compare``'s cells: consistent when ``|ours - paper| <= sqrt(ci_ours^2 + ci_paper^2)``), with
  the bold marks of both (ours: the bold rule over the cells that are in);
* the paper's claims decided on our cells and on the published ones (``compare.compare``);
* the rank agreement (``compare.compare``'s Kendall tau-b per family, task and metric);
* the threshold study (``thresholds.threshold_study``).

:func:`render_page` writes the Markdown; the learning-curve and threshold figures are files the caller
writes (``bench/reproduction_page.py``) and passes in by their links. All pure.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import pandas as pd

from lqrrepro.analysis.compare import BOUND_UNDECIDED, Comparison, compare
from lqrrepro.analysis.stats import METRIC_TITLES, METRICS, cell_summaries, family, run_summaries
from lqrrepro.analysis.table import ENV_TITLES, TableSpec, build_table, format_mean_ci
from lqrrepro.analysis.thresholds import NEAR, Check, ThresholdFit, cells_at, threshold_study

NOT_RUN = "not yet run"


@dataclass(frozen=True)
class Reproduction:
    spec: TableSpec
    seeds: tuple[int, ...]
    "the campaign's seeds (e.g. 0-4)"
    progress: pd.DataFrame
    "variant, env, n (runs in of the campaign's seeds)"
    cells: pd.DataFrame
    "our Table 1 (``table_cells``, partial allowed)"
    published: pd.DataFrame
    "``stats.published_cells`` (with ``bold_paper``)"
    comparison: Comparison
    study: dict[str, tuple[ThresholdFit, pd.DataFrame]] = field(default_factory=dict)
    "task -> (fit, rise curves)"


def reproduction(
    episodes: pd.DataFrame,
    spec: TableSpec,
    published: pd.DataFrame,
    seeds: Sequence[int],
    *,
    resamples: int = 1000,
) -> Reproduction:
    """Everything the page shows, from ``episodes`` (the recipe's finished runs, e.g.
    ``Results.recipe_test_episodes``) restricted to the campaign's ``seeds``."""
    eps = episodes[episodes["seed"].isin(list(seeds))]
    runs = eps.drop_duplicates("run_id")
    index = pd.MultiIndex.from_product([list(spec.variants), list(spec.envs)], names=["variant", "env"])
    progress = runs.groupby(["variant", "env"]).size().reindex(index, fill_value=0).rename("n").reset_index()
    # the runs as well as the cells: compare tests a claim on a censored rise cell on the runs (Gehan)
    run_rows = run_summaries(eps, spec.rise_rules, spec.run_lengths)
    cells = build_table(cell_summaries(run_rows), spec, allow_partial=True)
    comparison = compare(cells, published, runs=run_rows)
    study = threshold_study(eps, spec, published, resamples=resamples) if len(eps) else {}
    return Reproduction(spec, tuple(seeds), progress, cells, published, comparison, study)


# --------------------------------------------------------------------------------------------
# Rendering.
# --------------------------------------------------------------------------------------------


def seeds_text(seeds: Sequence[int]) -> str:
    """``(0, 1, 2, 3, 4)`` -> ``"0-4"``; other sets listed."""
    s = sorted(seeds)
    if s and s == list(range(s[0], s[-1] + 1)) and len(s) > 2:
        return f"{s[0]}-{s[-1]}"
    return ",".join(map(str, s))


def _title(env: str) -> str:
    return ENV_TITLES.get(env, env)


def _pm(mean: float, ci: float, bold: bool = False, censored: int = 0) -> str:
    m, c = format_mean_ci(mean, ci)
    if m == "-":
        return NOT_RUN
    text = f"**{m}**" if bold else m
    if c != "-":
        text += f" ± {c}"
    return text + (f" †{censored}" if censored else "")


def _verdict(cell: pd.Series) -> str:
    """compare's verdict of one cell (``yes``, ``no``, ``n/a``, or a censored cell's, as a bound)."""
    return (
        f"{cell['verdict']}: {cell['verdict_reason']}"
        if cell["verdict"] == BOUND_UNDECIDED
        else str(cell["verdict"])
    )


def _num(x: float, digits: int = 2) -> str:
    return "-" if x != x else f"{x:.{digits}f}"


def _thr(x: float) -> str:
    return "-" if x != x else f"{x:.4g}"


def _span(pair: tuple[float, float]) -> str:
    return "-" if pair[0] != pair[0] else f"{_thr(pair[0])} to {_thr(pair[1])}"


def _table(head: Sequence[str], rows: Sequence[Sequence[str]], align: str = "") -> list[str]:
    marks = [("---:" if a == "r" else "---") for a in (align or "l" * len(head))]
    return ["| " + " | ".join(head) + " |", "|" + "|".join(marks) + "|"] + [
        "| " + " | ".join(r) + " |" for r in rows
    ]


def render_progress(rep: Reproduction) -> list[str]:
    per_cell = len(rep.seeds)
    target = per_cell * len(rep.spec.variants)
    p = rep.progress
    done = int(p["n"].clip(upper=per_cell).sum())
    total = target * len(rep.spec.envs)
    out = [
        f"**{done} of the {total} runs are in** ({len(rep.spec.variants)} variants x {len(rep.spec.envs)} "
        f"tasks x seeds {seeds_text(rep.seeds)}; {100 * done / total:.0f} %).",
        "",
    ]
    rows = []
    for env in rep.spec.envs:
        g = p[p["env"] == env]
        rows.append([
            _title(env), f"{int(g['n'].clip(upper=per_cell).sum())} of {target}",
            str(int((g["n"] >= per_cell).sum())), str(int(((g["n"] > 0) & (g["n"] < per_cell)).sum())),
            str(int((g["n"] == 0).sum())),
        ])  # fmt: skip
    head = ["task", "runs in", f"cells with all {per_cell} seeds", "cells partial", "cells not yet run"]
    out += _table(head, rows, "lrrrr")
    return out


def render_side_by_side(rep: Reproduction) -> list[str]:
    c = rep.cells.set_index(["variant", "env", "metric"])
    pub = rep.published.set_index(["variant", "env", "metric"])
    cmp = rep.comparison.cells.set_index(["variant", "env", "metric"])
    out: list[str] = []
    for env in rep.spec.envs:
        out += [f"### {_title(env)}", ""]
        head = ["variant", "n"]
        for m in METRICS:
            name = METRIC_TITLES[m].heading
            head += [f"{name}: ours", f"{name}: paper", "consistent"]
        rows = []
        for v in rep.spec.variants:
            n = int(c.loc[(v, env, "rise"), "n"])
            row = [v, str(n)]
            for m in METRICS:
                o = c.loc[(v, env, m)]
                row.append(
                    _pm(float(o["mean"]), float(o["ci"]), bool(o["bold"]) and n > 0, int(o["n_censored"]))
                )
                if (v, env, m) in pub.index:
                    pr = pub.loc[(v, env, m)]
                    row.append(_pm(float(pr["mean"]), float(pr["ci"]), bool(pr["bold_paper"])))
                else:
                    row.append("-")
                row.append(_verdict(cmp.loc[(v, env, m)]) if (v, env, m) in cmp.index else "n/a")
            rows.append(row)
        out += _table(head, rows, "lr" + "rrl" * len(METRICS)) + [""]
    judged = rep.comparison.cells[rep.comparison.cells["consistent"].notna()]
    ok = int(judged["consistent"].astype(bool).sum())
    out += [
        f"{ok} of the {len(judged)} cells that can be judged are consistent with the paper's "
        "(|ours - paper| <= sqrt(ci_ours² + ci_paper²), `lqrrepro compare`'s rule; a cell with one seed has "
        "no CI and is not judged). Mean ± 95 % CI over the seeds that are in; **bold**: the bold rule "
        "(the best mean of the family and every row inside its CI) over the cells that are in, and the "
        "paper's own bold marks in its columns. †k: k runs never rose (their rise enters at the run "
        "length, so the mean is a lower bound, compared as one: slower than published (bound), not "
        "comparable when the runs are shorter than the published rise, else undecided)."
    ]
    return out


def render_claims(rep: Reproduction) -> list[str]:
    rows = [
        [f"({mine.claim.key})", mine.claim.statement, f"**{mine.verdict}**: {mine.reason}",
         f"**{theirs.verdict}**: {theirs.reason}"]
        for mine, theirs in zip(rep.comparison.claims_ours, rep.comparison.claims_paper, strict=True)
    ]  # fmt: skip
    return _table(["claim", "statement", "on our data", "on the published table"], rows) + [
        "",
        "Each claim is a conjunction of Welch tests and CI overlaps at 95 % from mean, CI and n, and "
        "Gehan's rank test on the runs where a rise cell has runs that never rose "
        "(`lqrrepro/analysis/compare.py`); a test with a missing cell is undecided.",
    ]


def render_ranks(rep: Reproduction) -> list[str]:
    r = rep.comparison.ranks
    rows = [
        [_title(x.env), x.family, METRIC_TITLES[x.metric].name, str(x.n), str(x.n_left_out), _num(x.tau),
         _num(x.p)]
        for x in r.itertuples(index=False)
    ]  # fmt: skip
    if not rows:
        return [f"No cell is in yet ({NOT_RUN})."]
    head = ["task", "family", "metric", "variants", "left out (†)", "Kendall's tau-b", "p"]
    return _table(head, rows, "lllrrrr") + [
        "",
        "Kendall's tau-b between our cell means and the published ones over the variants of the family "
        "that are in (`lqrrepro compare`); 1 is the paper's order, -1 its reverse; no tau below 2 variants. "
        "A cell with runs that never rose (†) is left out: its mean is a bound, not a value.",
    ]


def _check_pair(a: Check, b: Check) -> tuple[str, str]:
    return (
        f"{_num(a.rms_log)} → {_num(b.rms_log)}",
        f"{a.consistent}/{a.judged} → {b.consistent}/{b.judged}",
    )


def render_thresholds(rep: Reproduction, figures: Mapping[str, str]) -> list[str]:
    if not rep.study:
        return [f"No runs are in yet ({NOT_RUN})."]
    fit_rows, check_rows = [], []
    for env, (fit, _curves) in rep.study.items():
        fit_rows.append([
            _title(env), _thr(fit.recipe_threshold), f"**{_thr(fit.best)}**",
            _span(fit.plateau), _span(fit.near), _span(fit.bootstrap), ", ".join(fit.fitted) or "-",
        ])  # fmt: skip
        check_rows.append([_title(env), *_check_pair(fit.fit_recipe, fit.fit_inferred),
                           *_check_pair(fit.held_out_recipe, fit.held_out_inferred)])  # fmt: skip
    out = _table(["task", "recipe's", "inferred", "best plateau", f"rms within {NEAR} of best",
                  "bootstrap 95 %", "fitted to"], fit_rows, "lrrrrrl")  # fmt: skip
    out += [""]
    head = ["task", "DQN rms log error (recipe's → inferred)", "DQN consistent (recipe's → inferred)",
            "DDPG rms log error, held out", "DDPG consistent, held out"]  # fmt: skip
    out += _table(head, check_rows, "lrrrr")
    out += [
        "",
        "Inferred: the threshold whose DQN rise cells best match the published ones, least squares on "
        "ln(rise) (the rms of ln(ours / paper) over the task's DQN variants that are in; the middle of the "
        "best plateau). How sharply: the thresholds within 0.05 of the best rms (about 5 % in the typical "
        "rise ratio) and the 95 % bootstrap interval of the inferred threshold over the seeds. The DDPG "
        "cells were not fitted: their agreement at the inferred threshold against the recipe's is the "
        "check. Consistent: `compare`'s cell rule. The defaults are unchanged "
        "(`lqrrepro/analysis/thresholds.py`).",
        "",
    ]
    for env, (fit, curves) in rep.study.items():
        out += [f"#### {_title(env)}: rise cells at the recipe's and the inferred threshold", ""]
        pub = rep.published
        rows = []
        for v in dict.fromkeys(curves["variant"]):
            checks = (fit.fit_recipe, fit.fit_inferred) if family(v) == "DQN" else (
                fit.held_out_recipe, fit.held_out_inferred)  # fmt: skip
            p = pub[(pub["variant"] == v) & (pub["env"] == env) & (pub["metric"] == "rise")]
            row = [v + ("" if family(v) == "DQN" else " (held out)"),
                   _pm(float(p["mean"].iloc[0]), float(p["ci"].iloc[0])) if len(p) else "-"]  # fmt: skip
            for chk in checks:
                hit = chk.cells[chk.cells["variant"] == v]
                at = cells_at(curves, chk.threshold)
                at = at[at["variant"] == v]
                if hit.empty or at.empty:
                    row += [NOT_RUN, "n/a"]
                else:
                    a = at.iloc[0]
                    row += [_pm(float(a["mean"]), float(a["ci"]), censored=int(a["n_censored"])),
                            _verdict(hit.iloc[0])]  # fmt: skip
            rows.append(row)
        out += _table(["variant", "paper", f"ours at {_thr(fit.recipe_threshold)}", "consistent",
                       f"ours at {_thr(fit.best)}", "consistent"], rows, "lrrlrl")  # fmt: skip
        if env in figures:
            out += ["", f"![{_title(env)}: mean rise time against the threshold]({figures[env]})"]
        out += [""]
    return out


def render_page(
    rep: Reproduction,
    *,
    source: str,
    curve_figures: Mapping[str, str] | None = None,
    threshold_figures: Mapping[str, str] | None = None,
) -> str:
    """The generated block of docs/reproduction.md. ``source`` names the data (export and commits);
    the figure maps give, per task, the link of its learning-curve and rise-vs-threshold PNGs."""
    curve_figures = curve_figures or {}
    out = [f"Generated from {source} alone (no database, no rerun).", "", "## Progress", ""]
    out += render_progress(rep) + ["", "## Table 1, side by side with the paper", ""]
    out += render_side_by_side(rep) + ["", "## The paper's claims", ""]
    out += render_claims(rep) + ["", "## Rank agreement", ""]
    out += render_ranks(rep) + ["", "## Learning curves (Figure 3)", ""]
    if curve_figures:
        for env, link in curve_figures.items():
            out += [f"![{_title(env)}: learning curves]({link})", ""]
        out += [
            "Mean and 95 % CI over the seeds that are in of the test return (10-episode moving average) "
            "against learning time; the dotted line is the recipe's rise threshold.",
        ]
    else:
        out += [f"No runs are in yet ({NOT_RUN})."]
    out += ["", "## The rise thresholds, inferred and checked", ""]
    out += render_thresholds(rep, threshold_figures or {})
    return "\n".join(out).rstrip() + "\n"

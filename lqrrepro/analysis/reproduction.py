"""docs/reproduction.md: Table 1 reproduced, from the test episodes of one campaign (an export).

:func:`reproduction` computes everything the page shows from the finished runs' test episodes; every
number comes from the analysis modules the commands use, none is computed here a second way:

* progress: how many of the campaign's runs (the recipe's variants x tasks x the campaign's seeds) are in;
* Table 1 side by side with the published cells (``table.table_cells`` with ``allow_partial``, and
  ``compare.compare``'s cells: consistent when ``|ours - paper| <= sqrt(ci_ours^2 + ci_paper^2)``), with
  the bold marks of both (ours: the bold rule over the cells that are in);
* the paper's claims decided on our cells and on the published ones (``compare.compare``);
* the rank agreement (``compare.compare``'s Kendall tau-b per family, task and metric);
* the threshold study (``thresholds.threshold_study``);
* the disagreements: every cell that ``compare`` finds inconsistent with the published one (or slower
  even as a bound), joined with its entry in docs/disagreements.toml (``parse_explanations``): explained,
  open (with what would settle it), or not yet examined; the table gives each one's suspect, and a record
  under it the entry's whole note, one paragraph per dated finding;
* the seed spread (:func:`seed_spread`): where our seeds scatter more widely than the paper's 20 did (its
  standard deviation recovered from its CI), which a consistent mean can hide;
* the campaign's grids (:func:`render_grids`): settings the paper does not state, measured on its own runs
  (``sensitivity.grid_studies``);
* the end tests (:func:`end_tests`): the test episodes behind each end-performance cell pooled over its
  seeds, their median beside their mean, which tells a gap carried by every test from one carried by a
  few failed ones.

:func:`render_page` writes the Markdown; the learning-curve and threshold figures are files the caller
writes (``bench/reproduction_page.py``) and passes in by their links. All pure.
"""

from __future__ import annotations

import re
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields
from typing import Literal, get_args

import numpy as np
import pandas as pd

from lqrrepro.analysis.compare import INCONSISTENT, SLOWER_BOUND, Comparison, compare
from lqrrepro.analysis.learning_episodes import run_end_readings, seed_effects
from lqrrepro.analysis.sensitivity import GridStudy, render_sensitivity
from lqrrepro.analysis.stats import (
    END_FRACTION,
    METRIC_TITLES,
    METRICS,
    AnalysisError,
    cell_summaries,
    end_count,
    family,
    holm_adjusted,
    lag1_autocorrelation,
    run_summaries,
    sd_from_half_width,
    variant_order,
    welch_p,
    wider_spread_p,
)
from lqrrepro.analysis.table import ENV_TITLES, TableSpec, build_table, format_mean_ci, format_published
from lqrrepro.analysis.thresholds import (
    NEAR,
    RISE_READINGS,
    Check,
    ThresholdFit,
    cells_at,
    reading_study,
    threshold_study,
)
from lqrrepro.envs.registry import env_order

NOT_RUN = "not yet run"
NOT_EXAMINED = "not yet examined"

Status = Literal["explained", "open"]
"explained: a measurement shows why; open: a suspect and what would settle it (docs/fidelity.md)"


@dataclass(frozen=True)
class Explanation:
    """One ``[[cell]]`` of docs/disagreements.toml: why one cell of ours disagrees with the paper's.

    Written by hand from the evidence; the page joins it to the cells ``compare`` finds inconsistent now,
    so an entry whose cell has come back into agreement shows as such, and a new disagreement with no
    entry shows as not yet examined.
    """

    variant: str
    env: str
    metric: str
    "rise or end"
    status: Status
    suspect: str
    "what the difference is put down to, in a few words"
    evidence: str
    "a link (relative to docs/) to the measurement the entry rests on"
    note: str = ""
    "the record: each dated finding, appended as the campaign grows"
    question: str = ""
    "an open entry's row in docs/fidelity.md's open questions, by its first column (what is open)"


FIDELITY_QUESTIONS = "fidelity.md#open-questions-noticed-measured-not-yet-settled"
"where, relative to docs/, the open questions' table is"


def open_questions(fidelity_md: str) -> list[str]:
    """The first column of each row of docs/fidelity.md's open-questions table: the names an open entry's
    ``question`` may take."""
    section = fidelity_md.split("## Open questions", 1)[-1].split("\n## ", 1)[0]
    rows = [line for line in section.splitlines() if line.startswith("| ")][1:]  # the header row
    return [row.split("|")[1].strip() for row in rows]


def parse_explanations(text: str, source: str = "disagreements.toml") -> list[Explanation]:
    """The ``[[cell]]`` entries of a disagreements file. A bad entry raises :class:`AnalysisError` naming
    it and what is valid; two entries for one cell are refused."""
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise AnalysisError(f"{source} is not TOML: {e}") from None
    unknown = set(doc) - {"cell"}
    if unknown:
        raise AnalysisError(f"{source}: unknown table {sorted(unknown)[0]!r}; valid: [[cell]]")
    names = [f.name for f in fields(Explanation)]
    required = [f.name for f in fields(Explanation) if f.name not in ("note", "question")]
    out: list[Explanation] = []
    seen: set[tuple[str, str, str]] = set()
    for i, entry in enumerate(doc.get("cell", []), start=1):
        where = f"{source}: cell {i}"
        extra = set(entry) - set(names)
        if extra:
            raise AnalysisError(f"{where}: unknown field {sorted(extra)[0]!r}; valid: {', '.join(names)}")
        missing = [k for k in required if k not in entry]
        if missing:
            raise AnalysisError(f"{where}: missing {missing[0]!r} (needs {', '.join(required)})")
        if entry["metric"] not in METRICS:
            raise AnalysisError(f"{where}: metric {entry['metric']!r}; valid: {', '.join(METRICS)}")
        if entry["status"] not in get_args(Status):
            raise AnalysisError(f"{where}: status {entry['status']!r}; valid: {', '.join(get_args(Status))}")
        if entry["status"] == "open" and not entry.get("question"):
            raise AnalysisError(
                f"{where}: an open entry needs 'question', its row in docs/fidelity.md's open questions"
            )
        key = (entry["variant"], entry["env"], entry["metric"])
        if key in seen:
            raise AnalysisError(f"{where}: a second entry for {' '.join(key)}")
        seen.add(key)
        out.append(Explanation(**{k: str(v) for k, v in entry.items()}))
    return out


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
    explanations: tuple[Explanation, ...] = ()
    "docs/disagreements.toml's entries"
    end: pd.DataFrame = field(default_factory=pd.DataFrame)
    ":func:`end_tests` of the campaign's runs"
    readings: dict[str, dict[str, ThresholdFit]] = field(default_factory=dict)
    "task -> reading -> the threshold fit with the rise read that way (the readings besides the recipe's)"
    seed_effects: pd.DataFrame = field(default_factory=pd.DataFrame)
    ":func:`~lqrrepro.analysis.learning_episodes.seed_effects` of the end tests (does a cell's seed matter?)"


def reproduction(
    episodes: pd.DataFrame,
    spec: TableSpec,
    published: pd.DataFrame,
    seeds: Sequence[int],
    *,
    resamples: int = 1000,
    explanations: Sequence[Explanation] = (),
) -> Reproduction:
    """Everything the page shows, from ``episodes`` (the recipe's finished runs, e.g.
    ``Results.recipe_test_episodes``) restricted to the campaign's ``seeds``, and the hand-written
    ``explanations`` of disagreements."""
    eps = episodes[episodes["seed"].isin(list(seeds))]
    runs = eps.drop_duplicates("run_id")
    index = pd.MultiIndex.from_product([list(spec.variants), list(spec.envs)], names=["variant", "env"])
    progress = runs.groupby(["variant", "env"]).size().reindex(index, fill_value=0).rename("n").reset_index()
    # the runs as well as the cells: compare tests a claim on a censored rise cell on the runs (Gehan)
    run_rows = run_summaries(eps, spec.rise_rules, spec.run_lengths)
    cells = build_table(cell_summaries(run_rows), spec, allow_partial=True)
    comparison = compare(cells, published, runs=run_rows)
    study = threshold_study(eps, spec, published, resamples=resamples) if len(eps) else {}
    end = end_tests(eps, published)
    other = [r for r in RISE_READINGS if r != "recipe"]
    readings = reading_study(eps, spec, published, readings=other, resamples=resamples) if len(eps) else {}
    tests = eps.assign(run_key=eps["run_id"].astype(str))
    effects = (
        seed_effects(run_end_readings(tests, tests.drop_duplicates("run_key"), {})) if len(eps) else None
    )
    return Reproduction(
        spec,
        tuple(seeds),
        progress,
        cells,
        published,
        comparison,
        study,
        tuple(explanations),
        end,
        readings,
        pd.DataFrame() if effects is None else effects,
    )


DISAGREES = (INCONSISTENT, SLOWER_BOUND)
"the cell verdicts that are a disagreement with the paper (an undecided bound is not)"


def cell_p_values(rep: Reproduction) -> pd.DataFrame:
    """Every measured cell's Welch p against the published one, and its Holm-adjusted p over them all.

    The family is the cells ``compare`` judges yes or no with no censored run (a bound has no Welch
    test) and n >= 2 on both sides; the published n is the paper's 20. Since ``compare``'s cell rule
    would call a few of those cells disagreements by chance alone, a disagreement whose adjusted p is
    above 0.05 is not evidence of a difference from the paper by itself.
    Columns: variant, env, metric, welch_p, holm_p.
    """
    cells = rep.comparison.cells
    paper_n = rep.published.set_index(["variant", "env", "metric"])["n"]
    judged = cells[cells["verdict"].isin(["yes", "no"]) & (cells["n_censored"] == 0)]
    p = np.array([
        welch_p(float(r.mean), float(r.ci), int(r.n), float(r.paper_mean), float(r.paper_ci),
                int(paper_n.get((r.variant, r.env, r.metric), 0)))
        for r in judged.itertuples(index=False)
    ])  # fmt: skip
    out = judged[["variant", "env", "metric"]].reset_index(drop=True)
    out["welch_p"] = p
    out["holm_p"] = holm_adjusted(p) if p.size else p
    return out


def disagreements(rep: Reproduction) -> pd.DataFrame:
    """The cells that disagree with the paper now, each with its explanation (if any) and, for a rise
    cell, ``compare``'s verdict at the inferred threshold.

    Columns: variant, env, metric, n, mean, ci, n_censored, paper_mean, paper_ci, verdict, direction
    (faster/slower, better/worse than published), at_inferred (a verdict, or "" where there is no fit or
    no rise), welch_p and holm_p (:func:`cell_p_values`; NaN for a bound), status (explained, open or
    :data:`NOT_EXAMINED`), suspect, evidence, note, question.
    """
    cells = rep.comparison.cells
    bad = cells[cells["verdict"].isin(DISAGREES)]
    pvalues = cell_p_values(rep).set_index(["variant", "env", "metric"])
    notes = {(e.variant, e.env, e.metric): e for e in rep.explanations}
    rows = []
    for r in bad.itertuples(index=False):
        key = (r.variant, r.env, r.metric)
        lower_is_better = r.metric == "rise"
        ahead = (r.mean < r.paper_mean) == lower_is_better
        direction = ("faster" if ahead else "slower") if lower_is_better else ("better" if ahead else "worse")
        e = notes.get(key)
        rows.append({
            "variant": r.variant, "env": r.env, "metric": r.metric, "n": int(r.n), "mean": float(r.mean),
            "ci": float(r.ci), "n_censored": int(r.n_censored), "paper_mean": float(r.paper_mean),
            "paper_ci": float(r.paper_ci), "verdict": r.verdict, "direction": direction,
            "at_inferred": _at_inferred(rep, r.variant, r.env) if r.metric == "rise" else "",
            "welch_p": float(pvalues["welch_p"].get(key, np.nan)),
            "holm_p": float(pvalues["holm_p"].get(key, np.nan)),
            "status": e.status if e else NOT_EXAMINED, "suspect": e.suspect if e else "",
            "evidence": e.evidence if e else "", "note": e.note if e else "",
            "question": e.question if e else "",
        })  # fmt: skip
    return pd.DataFrame(rows, columns=[
        "variant", "env", "metric", "n", "mean", "ci", "n_censored", "paper_mean", "paper_ci", "verdict",
        "direction", "at_inferred", "welch_p", "holm_p", "status", "suspect", "evidence", "note", "question",
    ])  # fmt: skip


SPREAD_ALPHA = 0.05
"the one-sided F test's level at which our seeds count as more widely spread than the paper's"


def seed_spread(rep: Reproduction) -> pd.DataFrame:
    """Per cell of ours with 2 or more seeds and no censored run, beside its published cell: the seeds'
    standard deviation, ours (from our CI) and the paper's (from its CI over its n runs,
    :func:`~lqrrepro.analysis.stats.sd_from_half_width`), their ratio and the one-sided F test's p that
    ours are no wider (:func:`~lqrrepro.analysis.stats.wider_spread_p`); ``wider`` where p < SPREAD_ALPHA.
    In the paper's order."""
    cols = ["variant", "env", "metric", "n", "sd", "sd_paper", "ratio", "p", "wider"]
    paper = rep.published.set_index(["variant", "env", "metric"])
    rows = []
    for c in rep.cells.itertuples():
        key = (c.variant, c.env, c.metric)
        if c.n < 2 or c.n_censored or key not in paper.index:
            continue
        p_cell = paper.loc[key]
        sd = sd_from_half_width(float(c.ci), int(c.n))
        sd_paper = sd_from_half_width(float(p_cell["ci"]), int(p_cell["n"]))
        p = wider_spread_p(sd, int(c.n), sd_paper, int(p_cell["n"]))
        ratio = sd / sd_paper if sd_paper > 0 else float("nan")
        rows.append([c.variant, c.env, c.metric, int(c.n), sd, sd_paper, ratio, p, bool(p < SPREAD_ALPHA)])
    rows.sort(key=lambda r: (env_order(r[1]), variant_order(r[0]), METRICS.index(r[2])))
    return pd.DataFrame(rows, columns=cols)


def render_spread(rep: Reproduction) -> list[str]:
    """The cells whose seeds scatter more widely than the paper's, and how many were tested."""
    spread = seed_spread(rep)
    if spread.empty:
        return ["No cell has 2 or more uncensored seeds yet."]
    wide = spread[spread["wider"]]
    out = []
    if len(wide):
        rows = [
            [_title(r.env), r.variant, METRIC_TITLES[r.metric].name, str(r.n), _sd(r.sd, r.metric),
             _sd(r.sd_paper, r.metric), f"{r.ratio:.1f}", f"{r.p:.2g}"]
            for r in wide.itertuples()
        ]  # fmt: skip
        effects = rep.seed_effects.set_index(["variant", "env"]) if len(rep.seed_effects) else None
        for row, r in zip(rows, wide.itertuples(), strict=True):
            e = None
            if effects is not None and r.metric == "end" and (r.variant, r.env) in effects.index:
                e = effects.loc[(r.variant, r.env)]
            row += ["-", "-"] if e is None else [_sd(float(e["noise"]), "end"), f"{float(e['p']):.2g}"]
        head = ["task", "variant", "metric", "n", "seed SD: ours", "seed SD: paper", "ratio", "p",
                "of ours, the end tests' own noise", "seed effect p"]  # fmt: skip
        out += _table(head, rows, "lll" + "r" * 7) + [""]
    out.append(
        f"{len(wide)} of the {len(spread)} cells with 2 or more uncensored seeds scatter more widely than "
        f"the paper's 20 runs did (one-sided F test on the variance ratio, p < {SPREAD_ALPHA:g}). The "
        "paper's seed SD is its CI x sqrt(20) / t_19. A cell can be consistent in its mean (our wide CI "
        "covers the paper's) while its seeds are not: some of ours end or rise where few of the paper's did."
    )
    if len(rep.seed_effects):
        e = rep.seed_effects
        out += [
            "",
            f"Is it the seeds? In {int((e['p'] > SPREAD_ALPHA).sum())} of the {len(e)} end cells with 2 or "
            "more seeds they differ by no more than the noise of the tests each end value averages (one-way "
            "analysis of variance of each run's last tenth of tests, the seed as the factor: seed effect "
            f"p > {SPREAD_ALPHA:g}; the end tests' own noise is their within-run SD over sqrt(their "
            "number), the seed SD seeds with one policy would show). A run's end value averages "
            f"{int(e['episodes'].max())} tests; docs/end-episodes.md reads the same runs' last tenth of "
            "learning episodes, ten times as many.",
        ]
    return out


END_TEST_COLUMNS = ("variant", "env", "runs", "tests", "mean", "median", "worst", "best", "paper_mean",
                    "share_at_paper", "late_lag1")  # fmt: skip
LATE_FRACTION = 0.5
"the share of a run's tests, its last, whose lag-1 autocorrelation says whether late failures come alone"


def end_tests(
    episodes: pd.DataFrame,
    published: pd.DataFrame,
    fraction: float = END_FRACTION,
    late_fraction: float = LATE_FRACTION,
) -> pd.DataFrame:
    """Per (variant, env) with runs and a published end cell: the test episodes behind its end
    performance, each run's last ``end_count`` (Table 1's reading, ``stats.end_performance``), pooled over
    its seeds. ``mean`` is the cell's end performance when every run has as many tests; ``median``,
    ``worst`` and ``best`` are of the pooled tests, ``share_at_paper`` the share of them at or above the
    paper's cell mean. ``late_lag1`` is the mean over the runs of the lag-1 autocorrelation of each run's
    last ``late_fraction`` of tests (``stats.lag1_autocorrelation``; NaN where no run has one): near 0 when
    a failed greedy test is followed by a good one, so that the network moved between two tests rather
    than settling into a failing policy. In the paper's order."""
    paper = published[published["metric"] == "end"].set_index(["variant", "env"])["mean"]
    rows = []
    if len(episodes):
        for (variant, env), g in episodes.groupby(["variant", "env"], sort=False):
            if (variant, env) not in paper.index:
                continue
            by_run = g.sort_values("test_index").groupby("run_id", sort=True)
            runs = [r["return"].to_numpy() for _, r in by_run]
            tail = [x[-end_count(x.size, fraction) :] for x in runs]
            late = [lag1_autocorrelation(x[-end_count(x.size, late_fraction) :]) for x in runs]
            pooled = pd.Series([x for t in tail for x in t], dtype=float)
            p = float(paper[(variant, env)])
            rows.append([variant, env, len(tail), len(pooled), float(pooled.mean()),
                         float(pooled.median()), float(pooled.min()), float(pooled.max()), p,
                         float((pooled >= p).mean()),
                         float(np.nanmean(late)) if np.isfinite(late).any() else float("nan")])  # fmt: skip
    rows.sort(key=lambda r: (env_order(r[1]), variant_order(r[0])))
    return pd.DataFrame(rows, columns=list(END_TEST_COLUMNS))


def render_end_tests(rep: Reproduction) -> list[str]:
    """The end tests of every cell that is in, beside the paper's cell mean."""
    if rep.end.empty:
        return [f"No runs are in yet ({NOT_RUN})."]
    rows = [
        [_title(r.env), r.variant, str(r.runs), str(r.tests), f"{r.mean:.4g}", f"{r.median:.4g}",
         f"{r.worst:.4g} to {r.best:.4g}", f"{r.paper_mean:.4g}", f"{100 * r.share_at_paper:.0f} %",
         _num(r.late_lag1)]
        for r in rep.end.itertuples()
    ]  # fmt: skip
    head = ["task", "variant", "runs", "end tests", "mean", "median", "range", "paper's mean",
            "at or above the paper's mean", "late tests' lag-1 r"]  # fmt: skip
    return _table(head, rows, "ll" + "r" * 8) + [
        "",
        "A run's end performance is the mean of its last 10 % of test episodes (10 of 91 on the pendulum and "
        "the cart-pole); here those tests are pooled over the cell's seeds. Where the median lies near the "
        "paper's mean and the mean below it, the gap is carried by a few failed greedy tests, not by every "
        "test: the seed spread above, at the level of single episodes. The last column is the lag-1 "
        f"autocorrelation of each run's last {100 * LATE_FRACTION:.0f} % of tests (its mean over the cell's "
        "runs): near 0, a failed test is followed by a good one as often as after a good one, so the late "
        "policy fails in single tests between which the network moved, not in stretches of a failing "
        "policy.",
    ]


def _render_learning_end(lines: Sequence[str]) -> list[str]:
    what = (
        "The paper's end performance is \"the mean of the cumulative episode reward over the last 10% of the "
        'episodes of each run"; Table 1 here reads the test episodes (decisions.md). Runs made since '
        "ebfda45 keep each learning episode's return, so their end reads both ways: the last tenth of their "
        "tests and of their learning episodes, of the same runs (`lqrrepro.analysis.learning_episodes`; "
        "episode noise: the rms over the runs of the averaged episodes' SD over sqrt(their number); wider "
        "spread p: the one-sided F test against the paper's seed SD). docs/end-episodes.md is a study of it."
    )
    if not lines:
        return [
            "No run in has kept its learning episodes' returns yet (they are kept since ebfda45).",
            "",
            what,
        ]
    return [*lines, "", what]


def _render_gains(gains: Sequence[str]) -> list[str]:
    if not gains:
        return ["No -LD run is in yet, or the export has no diagnostics."]
    return [*gains, "",
            "Each -LD run refits its LQR to its learned model once per episode and records the distance "
            "‖K_learned - K_known‖ of each refit (its diagnostics, `lqrrepro.analysis.learned_gains`); a "
            "distance equal to ‖K_known‖ is a zero gain. A small last distance says the learned LQR "
            "became the known one, so a gap between an -LD cell and its known-model twin does not lie in "
            "the learned model."]  # fmt: skip


def _render_capture(capture: Sequence[str]) -> list[str]:
    if not capture:
        return ["No capture run (-LQR, -LQR-LD) is in yet, or the export has no traces."]
    return [*capture, "",
            "Each capture run's last stored trace (its last greedy test episode, the one the export keeps): "
            "whether the learned policy brought the system into the capture box, where the LQR takes over, "
            "and at which control step; the mean test return of the runs whose last test did and did not; "
            "for those that did not, how far from the goal the episode ended, in capture-box half-widths "
            "(the largest over the state's dimensions; `lqrrepro.analysis.capture`). A capture cell "
            "whose policy stops short of the box ends on what the RL agent does there, not on the LQR."
            ]  # fmt: skip


def render_grids(studies: Sequence[GridStudy], export: str) -> list[str]:
    """The campaign's grid studies (:func:`~lqrrepro.analysis.sensitivity.grid_studies`), a table each."""
    if not studies:
        return ["No grid run is in yet (the grids `make campaign` queues: the README, "
                '"Table 1, reproduced: the campaign").']  # fmt: skip
    out = ["Settings the paper does not state, measured on the campaign's own runs (issue 21, item 5): each "
           "grid's runs beside the recipe's runs of the same variants, tasks and seeds. Each table is "
           f"`lqrrepro sensitivity --from-export {export} --key KEY --seeds SEEDS`; the p columns test "
           "each value's seeds against the recipe's (rank tests; analysis.sensitivity)."]  # fmt: skip
    for study in studies:
        key = ":".join(study.keys)
        out += ["", f"#### `{key}`, seeds {seeds_text(study.seeds)}", ""]
        out += render_sensitivity(study.table, "markdown").rstrip("\n").split("\n")
    return out


def _sd(x: float, metric: str) -> str:
    return f"{x:.0f} s" if metric == "rise" else f"{x:.3g}"


def _at_inferred(rep: Reproduction, variant: str, env: str) -> str:
    """``compare``'s verdict of the rise cell at the task's inferred threshold ("" without a fit)."""
    if env not in rep.study:
        return ""
    fit, _ = rep.study[env]
    chk = fit.fit_inferred if family(variant) == "DQN" else fit.held_out_inferred
    hit = chk.cells[chk.cells["variant"] == variant]
    if fit.best != fit.best or hit.empty:
        return ""
    return str(hit.iloc[0]["verdict"])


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


def _paper_pm(mean: float, ci: float, bold: bool = False) -> str:
    """A published cell as the paper prints it (its digits, from published-table1.csv: -802 ± 3.5)."""
    m, c = format_published(mean, ci)
    text = f"**{m}**" if bold else m
    return text + (f" ± {c}" if c != "-" else "")


def _num(x: float, digits: int = 2) -> str:
    return "-" if x != x else f"{x:.{digits}f}"


def _thr(x: float) -> str:
    return "-" if x != x else f"{x:.4g}"


def _span(pair: tuple[float, float]) -> str:
    return "-" if pair[0] != pair[0] else f"{_thr(pair[0])} to {_thr(pair[1])}"


SPANS_SHOWN = 4
"stretches of a threshold set listed on the page; more are counted"


def _spans(pairs: Sequence[tuple[float, float]]) -> str:
    if not pairs:
        return "-"
    text = ", ".join(_span(p) for p in pairs[:SPANS_SHOWN])
    return text + (f" (+{len(pairs) - SPANS_SHOWN} more)" if len(pairs) > SPANS_SHOWN else "")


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
                    row.append(_paper_pm(float(pr["mean"]), float(pr["ci"]), bool(pr["bold_paper"])))
                else:
                    row.append("-")
                # an undecided bound's reason (``lqrrepro compare`` prints it) is the legend's
                row.append(str(cmp.loc[(v, env, m), "verdict"]) if (v, env, m) in cmp.index else "n/a")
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
        "comparable when the runs are shorter than the published rise, else undecided: the bound lies within "
        "the combined half-width of the paper's or below it, and a run that never rose could have risen at "
        "any later time; `lqrrepro compare` gives each cell's numbers)."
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
            _span(fit.plateau), _spans(fit.near), _span(fit.bootstrap), ", ".join(fit.fitted) or "-",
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
        "best plateau, the widest stretch of thresholds at the least rms; the rises are steps, and the grid "
        "holds every one of them). How sharply: the stretches of thresholds within 0.05 of the best rms "
        "(about 5 % in the typical rise ratio; they need not join) and the 95 % bootstrap interval of the "
        "inferred threshold over the seeds. The DDPG "
        "cells were not fitted: their agreement at the inferred threshold against the recipe's is the "
        "check. Consistent: `compare`'s cell rule. The defaults are unchanged "
        "(`lqrrepro/analysis/thresholds.py`).",
        "",
    ]
    out += render_readings(rep)
    for env, (fit, curves) in rep.study.items():
        out += [f"#### {_title(env)}: rise cells at the recipe's and the inferred threshold", ""]
        pub = rep.published
        rows = []
        for v in dict.fromkeys(curves["variant"]):
            checks = (fit.fit_recipe, fit.fit_inferred) if family(v) == "DQN" else (
                fit.held_out_recipe, fit.held_out_inferred)  # fmt: skip
            p = pub[(pub["variant"] == v) & (pub["env"] == env) & (pub["metric"] == "rise")]
            paper = _paper_pm(float(p["mean"].iloc[0]), float(p["ci"].iloc[0])) if len(p) else "-"
            row = [v + ("" if family(v) == "DQN" else " (held out)"), paper]
            for chk in checks:
                hit = chk.cells[chk.cells["variant"] == v]
                at = cells_at(curves, chk.threshold)
                at = at[at["variant"] == v]
                if hit.empty or at.empty:
                    row += [NOT_RUN, "n/a"]
                else:
                    a = at.iloc[0]
                    row += [_pm(float(a["mean"]), float(a["ci"]), censored=int(a["n_censored"])),
                            str(hit.iloc[0]["verdict"])]  # fmt: skip
            rows.append(row)
        out += _table(["variant", "paper", f"ours at {_thr(fit.recipe_threshold)}", "consistent",
                       f"ours at {_thr(fit.best)}", "consistent"], rows, "lrrlrl")  # fmt: skip
        if env in figures:
            out += ["", f"![{_title(env)}: mean rise time against the threshold]({figures[env]})"]
        out += [""]
    return out


def render_readings(rep: Reproduction) -> list[str]:
    """The fit and its held-out check under each reading of the rise (``thresholds.reading_study``)."""
    if not rep.readings:
        return []
    rows = []
    for env, (fit, _curves) in rep.study.items():
        for reading, f in {"recipe": fit, **rep.readings.get(env, {})}.items():
            rows.append([
                _title(env), reading, f"**{_thr(f.best)}**", _spans(f.near),
                *_check_pair(f.fit_recipe, f.fit_inferred),
                *_check_pair(f.held_out_recipe, f.held_out_inferred),
            ])  # fmt: skip
    head = ["task", "reading", "inferred", f"rms within {NEAR} of best",
            "DQN rms log error (recipe's → inferred)", "DQN consistent (recipe's → inferred)",
            "DDPG rms log error, held out", "DDPG consistent, held out"]  # fmt: skip
    out = ["#### The rise, read three ways", ""]
    out += [
        'The paper defines the rise as the first time a run passes the threshold "consistently (3 times '
        'in a row)", and its Figure 3, a 10-episode moving average, draws "the point at which the rise '
        'time is measured" as a line. The same fit and held-out check under each reading: '
        + "; ".join(f"**{k}**, {v}" for k, v in RISE_READINGS.items())
        + ". A reading the paper used should fit both families at one threshold; the recipe's reading is "
        "unchanged (decisions.md).",
        "",
    ]
    return out + _table(head, rows, "llrrrrrr") + [""]


def render_disagreements(rep: Reproduction) -> list[str]:
    d = disagreements(rep)
    judged = rep.comparison.cells["verdict"].isin([*DISAGREES, "yes"]).sum()
    if d.empty:
        out = [f"None: every one of the {judged} cells that can be judged agrees with the paper's."]
    else:
        thresholds = {env: fit.best for env, (fit, _) in rep.study.items()}
        rows = []
        for r in d.itertuples(index=False):
            inferred = f"{r.at_inferred} (at {_thr(thresholds[r.env])})" if r.at_inferred else "-"
            links = [f"[record](#{_anchor(_record_heading(r.env, r.variant, r.metric))})"] if r.note else []
            links += [f"[evidence]({r.evidence})"] if r.evidence else []
            links += [f"[open question]({FIDELITY_QUESTIONS})"] if r.question else []
            said = f"{r.suspect} ({', '.join(links)})" if links else r.suspect
            rows.append([
                _title(r.env), r.variant, METRIC_TITLES[r.metric].name, str(r.n),
                _pm(r.mean, r.ci, censored=r.n_censored), _paper_pm(r.paper_mean, r.paper_ci),
                f"{r.direction}", inferred, _p_text(r.welch_p), _p_text(r.holm_p), f"**{r.status}**",
                said or "-",
            ])  # fmt: skip
        head = ["task", "variant", "metric", "n", "ours", "paper", "ours vs paper",
                "at the inferred threshold", "Welch p", "Holm p", "status",
                "explanation or what would settle it"]  # fmt: skip
        out = _table(head, rows, "lllrrrllrrll")
        count = d["status"].value_counts()
        family_size = int(cell_p_values(rep)["holm_p"].notna().sum())
        beyond = int((d["holm_p"] <= 0.05).sum())
        out += [
            "",
            f"{len(d)} of the {judged} cells that can be judged disagree with the paper's: "
            f"{count.get('explained', 0)} explained, {count.get('open', 0)} open, "
            f"{count.get(NOT_EXAMINED, 0)} {NOT_EXAMINED}. "
            f"{beyond} of them differ from the paper's beyond chance over the {family_size} measured cells "
            "(Holm-adjusted Welch p <= 0.05); for the others a gap of that size is not unlikely among this "
            "many cells by chance alone, and they stay listed until more seeds decide them.",
        ]
    now = set(zip(d["variant"], d["env"], d["metric"], strict=True))
    done = rep.comparison.cells
    done = done[done["n"] > 0]
    with_runs = set(zip(done["variant"], done["env"], done["metric"], strict=True))
    back = [e for e in rep.explanations if (e.variant, e.env, e.metric) not in now]
    for title, group in (
        ("no longer a disagreement with the runs in now", [e for e in back if (e.variant, e.env, e.metric)
                                                            in with_runs]),
        ("without runs in now (withdrawn or not yet redone; see the entry in docs/disagreements.toml)",
         [e for e in back if (e.variant, e.env, e.metric) not in with_runs]),
    ):  # fmt: skip
        if group:
            listed = "; ".join(
                f"{e.variant} on the {_title(e.env)} ({METRIC_TITLES[e.metric].name})" for e in group
            )
            out += ["", f"Explained or open before, and {title}: {listed}."]
    out += [
        "",
        "A disagreement: `compare`'s verdict no (|ours - paper| > sqrt(ci_ours² + ci_paper²)), or slower "
        "than published even as a bound (†). The explanations are written by hand in "
        "`docs/disagreements.toml` from the evidence they link; open ones are rows of docs/fidelity.md's "
        "open questions. At the "
        "inferred threshold: the rise cell's verdict at the threshold the task's DQN rises infer (the "
        "section below); for a DQN cell that threshold was fitted to it, so agreement there is a "
        "suspect, not a proof, until the held-out DDPG cells agree too.",
    ]
    return out + _render_records(d)


_RECORD_PART = re.compile(r"(?<=[.:;?)]) (?=\((?:Part|Session) \d)")
"where a note's next dated finding begins: the notes grow by appending one per campaign part or session"


def _record_heading(env: str, variant: str, metric: str) -> str:
    return f"{_title(env)}, {variant}, {METRIC_TITLES[metric].name}"


def _anchor(heading: str) -> str:
    """The fragment GitHub and most Markdown renderers give a heading."""
    return re.sub(r"[^\w\- ]", "", heading.lower()).replace(" ", "-")


def _render_records(d: pd.DataFrame) -> list[str]:
    """Each listed disagreement's note in full, one paragraph per dated finding, oldest first: the table
    keeps the suspect, the record keeps how it was reached."""
    noted = [r for r in d.itertuples(index=False) if r.note]
    if not noted:
        return []
    out = ["", "### The record of each disagreement", ""]
    for r in noted:
        heading = _record_heading(r.env, r.variant, r.metric)
        out += [f"#### {heading}", "", f"**{r.status}**: {r.suspect}.", ""]
        for paragraph in _RECORD_PART.split(r.note):
            out += [paragraph, ""]
        if r.evidence:
            out += [f"Evidence: [{r.evidence}]({r.evidence}).", ""]
        if r.question:
            out += [f'Open question: [docs/fidelity.md]({FIDELITY_QUESTIONS}), "{r.question}".', ""]
    return out[:-1]


def _p_text(p: float) -> str:
    if p != p:
        return "-"
    return "< 0.001" if p < 0.001 else f"{p:.2g}"


def render_page(
    rep: Reproduction,
    *,
    source: str,
    curve_figures: Mapping[str, str] | None = None,
    threshold_figures: Mapping[str, str] | None = None,
    gains: Sequence[str] = (),
    learning_end: Sequence[str] = (),
    grids: Sequence[str] = (),
    capture: Sequence[str] = (),
) -> str:
    """The generated block of docs/reproduction.md. ``source`` names the data (export and commits);
    the figure maps give, per task, the link of its learning-curve and rise-vs-threshold PNGs; ``gains``
    is the -LD runs' learned-gain table (``learned_gains.render_cell_gains``, from their diagnostics);
    ``learning_end`` the end cells read from the learning episodes too
    (``learning_episodes.render_end_readings``); ``grids`` the campaign's grid studies
    (:func:`render_grids`); ``capture`` where the capture runs' last tests went
    (``capture.render_cell_capture``, from their traces)."""
    curve_figures = curve_figures or {}
    out = [f"Generated from {source} alone (no database, no rerun).", "", "## Progress", ""]
    out += render_progress(rep) + ["", "## Table 1, side by side with the paper", ""]
    out += render_side_by_side(rep) + ["", "## The paper's claims", ""]
    out += render_claims(rep) + ["", "## Rank agreement", ""]
    out += render_ranks(rep) + ["", "## Disagreements, explained or open", ""]
    out += render_disagreements(rep) + ["", "## The campaign's grids", ""]
    out += (list(grids) if grids else render_grids((), "")) + ["", "## Seed spread", ""]  # none: says so
    out += render_spread(rep) + ["", "## End tests", ""]
    out += render_end_tests(rep) + ["", "## The end from the learning episodes", ""]
    out += _render_learning_end(learning_end) + ["", "## The learned LQR gains", ""]
    out += _render_gains(gains) + ["", "## The capture box in the last test", ""]
    out += _render_capture(capture) + ["", "## Learning curves (Figure 3)", ""]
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

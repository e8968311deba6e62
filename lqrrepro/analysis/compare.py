"""Our Table 1 against the published one: cell by cell, rank by rank, and claim by claim.

Every function here works on *summary statistics*, long cell frames with columns ``variant, env, metric,
mean, ci, n`` and, where rise times were censored, ``n_censored, run_length`` (``table.build_table``,
``stats.published_cells``), so exactly the same procedure runs on our data and on the paper's table (mean
+- 95 % half-width, n = 20 runs per cell). The one exception is a claim test on a censored rise cell, which
needs the runs themselves (``stats.run_summaries``; see Claims).

Censoring
    A run that never rose enters its cell's rise time at its run length (``stats``), so the mean of a cell
    with censored runs (``n_censored > 0``, marked ``†k`` like the table) is a *lower bound* of the mean
    rise time, and its half-width is not a confidence interval of it. Such a cell is compared as a bound
    everywhere below, and every output says so.

Cells
    A measured cell is *consistent* with the paper when ``|ours - paper| <= sqrt(ci_ours^2 + ci_paper^2)``,
    the combined half-widths (verdict ``yes`` or ``no``). A cell with an undefined half-width (fewer than
    two seeds) is not judged (``n/a``). A cell with censored runs gets one of
    :data:`SLOWER_BOUND` when even its lower bound exceeds the paper's mean by more than the combined
    half-width (the rule above, on a difference that can only be larger); else :data:`RUNS_SHORTER` when
    the run length is below the paper's mean (the runs could not have shown the published rise); else
    :data:`BOUND_UNDECIDED`, with the reason.

Ranks
    Within each family (DQN, DDPG), task and metric, Kendall's tau-b (``scipy.stats.kendalltau``) between
    our means and the paper's over the variants present in both (needs at least two). Cells with censored
    runs are left out (a bound has no rank among values) and counted (``n_left_out``).

Claims
    Each claim of the paper is data (:data:`CLAIMS`): the sentence it tests and a conjunction of pairwise
    tests. Every test is decided at the 95 % level (alpha = 0.05). Two cells without censored runs are
    compared from (mean, ci, n), with the standard deviation recovered as ``s = ci * sqrt(n) / t_{0.975,
    n-1}`` and Welch's two-sided t-test (``scipy.stats.ttest_ind_from_stats``, ``equal_var=False``). A pair
    in which a rise cell has censored runs is compared on the runs by Gehan's rank test
    (``stats.censored_rise_test``, the test ``sensitivity`` uses: the never-risen runs tie above every risen
    one), its direction from the mean ranks; without the runs at hand such a pair has no valid test and is
    undecided (the reason says so).

    ``Better(a, b)``: *a* is better than *b* (lower rise time, higher end performance).
        holds if p < 0.05 and the difference goes the claimed way; does not hold if p < 0.05 the other way;
        undecided otherwise.
    ``Equivalent(a, b)``: in the paper's sense of "statistically equivalent" (the bold rule: a mean inside
        the other row's confidence interval).
        holds if each mean lies inside the other's 95 % CI, ``|a - b| <= min(ci_a, ci_b)``; does not hold if
        p < 0.05; undecided otherwise. (The two outcomes cannot both occur: a significant Welch test
        needs ``|a - b|`` of about ``sqrt(ci_a^2 + ci_b^2)`` or more.) With a censored cell it never holds
        (a bound shows no equivalence): it does not hold if p < 0.05, else it is undecided.
    ``BestOrEquivalent(a)``: *a* is the best of its family or equivalent to the best (the bold rule).
        holds if *a* has the best mean or its mean lies inside the best row's CI; does not hold if the best
        row is better than *a* with p < 0.05; undecided otherwise. When *a* or the best row is censored:
        holds if *a* is measured and has the best mean (a censored row is slower than its bound); does not
        hold if any row is better than *a* with p < 0.05; undecided otherwise.
    ``Best(a)``: *a* is the best of its family.
        holds if *a* is better than every other row of its family with p < 0.05; does not hold if some row
        is better than *a* with p < 0.05; undecided otherwise.

    A claim holds when all its tests hold, does not hold when any of them does not hold, and is undecided
    otherwise. A test whose cells are missing, or have fewer than two seeds, is undecided ("no data").
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from importlib import resources
from typing import Any, Literal

import pandas as pd
from scipy import stats as sps

from lqrrepro.analysis.stats import (
    METRIC_TITLES,
    METRICS,
    PAPER_ENVS,
    PAPER_VARIANTS,
    AnalysisError,
    censored_rise_test,
    family,
    higher_is_better,
    variant_order,
    welch_p,
)
from lqrrepro.analysis.table import ENV_TITLES, format_mean_ci, format_published, tex_minus
from lqrrepro.envs.registry import env_order

ALPHA = 0.05
"the significance level of every claim test (95 %)"

Verdict = Literal["holds", "does not hold", "undecided"]
HOLDS: Verdict = "holds"
FAILS: Verdict = "does not hold"
UNDECIDED: Verdict = "undecided"


def read_published() -> pd.DataFrame:
    """The paper's Table 1 (``lqrrepro/data/published-table1.csv``, package data; the wide form that
    :func:`lqrrepro.analysis.stats.published_cells` reads)."""
    with resources.files("lqrrepro").joinpath("data/published-table1.csv").open() as f:
        return pd.read_csv(f)


# --------------------------------------------------------------------------------------------
# Cells.
# --------------------------------------------------------------------------------------------


COMPARE_FORMATS: tuple[str, ...] = ("markdown", "latex", "csv")
"the formats of ``lqrrepro compare`` (csv: the cells alone, one row per cell)"

CellVerdict = Literal[
    "yes",
    "no",
    "n/a",
    "slower than published (bound)",
    "not comparable: runs shorter than the published rise",
    "undecided",
]
CONSISTENT: CellVerdict = "yes"
INCONSISTENT: CellVerdict = "no"
NOT_JUDGED: CellVerdict = "n/a"
"fewer than two seeds: no half-width"
SLOWER_BOUND: CellVerdict = "slower than published (bound)"
"censored runs, and even the lower bound lies above the paper's value by more than the combined half-width"
RUNS_SHORTER: CellVerdict = "not comparable: runs shorter than the published rise"
"censored runs that were given less learning time than the paper's mean rise time"
BOUND_UNDECIDED: CellVerdict = "undecided"
"censored runs, a bound that neither lies above the paper's value nor is cut short by the run length"


def censoring(frame: pd.DataFrame) -> pd.DataFrame:
    """``n_censored`` and ``run_length`` of each cell of ``frame`` (0 and NaN where it has no such column).

    Raises :class:`AnalysisError` for a cell with censored runs and no run length: its mean is a bound at
    an unknown time, which nothing below can compare.
    """
    n_censored = frame["n_censored"] if "n_censored" in frame.columns else pd.Series(0, index=frame.index)
    run_length = frame["run_length"] if "run_length" in frame.columns else pd.Series(math.nan, frame.index)
    out = pd.DataFrame(
        {"n_censored": n_censored.fillna(0).astype(int), "run_length": run_length.astype(float)}
    )
    unknown = (out["n_censored"] > 0) & out["run_length"].isna()
    if unknown.any():
        r = frame[unknown].iloc[0]
        raise AnalysisError(
            f"cell {r['variant']} on {r['env']} ({r['metric']}) has censored runs but no run_length: "
            "its mean is a bound at an unknown time"
        )
    return out


def compare_cells(ours: pd.DataFrame, paper: pd.DataFrame) -> pd.DataFrame:
    """Every cell of ours: ours, paper, difference, combined half-width, verdict.

    Columns: variant, env, metric, mean, ci, n, n_censored, run_length, paper_mean, paper_ci, diff, bound,
    consistent (True or False for a measured cell; NA when our half-width is undefined, the cell has
    censored runs, or the paper has no such cell: a plug-in task's cells are shown, not compared),
    verdict (a :data:`CellVerdict`, module docstring: Cells) and verdict_reason (why, in words; empty
    for a measured cell). Rows in the paper's order.
    """
    keys = ["variant", "env", "metric"]
    o = pd.concat([ours[[*keys, "mean", "ci", "n"]], censoring(ours)], axis=1)
    p = paper[[*keys, "mean", "ci"]].rename(columns={"mean": "paper_mean", "ci": "paper_ci"})
    m = o.merge(p, on=keys, how="left")
    m = m[m["mean"].notna()].copy()
    m["diff"] = m["mean"] - m["paper_mean"]
    m["bound"] = (m["ci"] ** 2 + m["paper_ci"] ** 2) ** 0.5
    measured = m["ci"].notna() & (m["n_censored"] == 0)
    consistent = m["diff"].abs() <= m["bound"]
    published = m["paper_mean"].notna()
    m["consistent"] = consistent.astype("boolean").where(measured & published, pd.NA)
    judged = [_cell_verdict(r) if has else (NOT_JUDGED, "no published value") for r, has in
              zip(m.itertuples(index=False), published, strict=True)]  # fmt: skip
    m["verdict"] = [v for v, _ in judged]
    m["verdict_reason"] = [why for _, why in judged]
    return _paper_order(m).reset_index(drop=True)


def _cell_verdict(r: Any) -> tuple[CellVerdict, str]:
    """The verdict of one row of :func:`compare_cells` (module docstring: Cells) and its reason."""
    mean, ci, paper_mean = float(r.mean), float(r.ci), float(r.paper_mean)
    diff, bound = float(r.diff), float(r.bound)
    k, n, length = int(r.n_censored), int(r.n), float(r.run_length)
    if ci != ci:
        return NOT_JUDGED, "one seed: no confidence interval"
    if k == 0:
        return (CONSISTENT if abs(diff) <= bound else INCONSISTENT), ""
    # The k runs that never rose would have risen after the run length, so the true mean is at least
    # ``mean``, and the true difference at least ``diff``: only "slower" can be decided from it.
    never = f"{k} of {n} runs never rose within {length:g} s"
    ours, paper = format_mean_ci(mean, ci)[0], format_published(paper_mean, float(r.paper_ci))[0]
    gap, width = format_mean_ci(abs(diff), bound)
    if diff > bound:
        return (
            SLOWER_BOUND,
            f"{never}; even the lower bound {ours} is {gap} above the paper's {paper}, beyond {width}",
        )
    if length < paper_mean:
        return RUNS_SHORTER, f"{never}, less than the published rise of {paper} s"
    where = f"within {width} of" if abs(diff) <= bound else f"{gap} below"
    return BOUND_UNDECIDED, (
        f"{never}, so {ours} is a lower bound; it lies {where} the paper's {paper}, and the runs that never "
        "rose could have risen at any later time"
    )


def _paper_order(frame: pd.DataFrame) -> pd.DataFrame:
    mo = {m: i for i, m in enumerate(METRICS)}
    key = [
        (env_order(e), variant_order(v), mo.get(m, len(mo)))
        for e, v, m in zip(frame["env"], frame["variant"], frame["metric"], strict=True)
    ]
    order = sorted(range(len(key)), key=key.__getitem__)  # stable: ties keep the frame's order
    return frame.iloc[order]


# --------------------------------------------------------------------------------------------
# Ranks.
# --------------------------------------------------------------------------------------------


def rank_agreement(ours: pd.DataFrame, paper: pd.DataFrame) -> pd.DataFrame:
    """Kendall's tau-b of the variant means, ours vs the paper's, per family, env and metric.

    A cell with censored runs on either side is left out: its mean is a lower bound, and ranking it as a
    value (or as a tie at the run length, which a partly censored cell is not) would make up an order.
    Columns: family, env, metric, n (variants compared), n_left_out (variants left out for their censored
    runs), tau, p (NaN when n < 2 or a side is constant).
    """
    keys = ["variant", "env", "metric"]
    o = pd.concat([ours[[*keys, "mean"]], censoring(ours)[["n_censored"]]], axis=1)
    q = pd.concat([paper[[*keys, "mean"]], censoring(paper)[["n_censored"]]], axis=1)
    m = o.merge(
        q.rename(columns={"mean": "paper_mean", "n_censored": "paper_censored"}), on=keys, how="inner"
    )
    m = m[m["mean"].notna() & m["paper_mean"].notna()]
    bounded = (m["n_censored"] > 0) | (m["paper_censored"] > 0)
    rows: list[dict[str, object]] = []
    for fam in dict.fromkeys(family(v) for v in PAPER_VARIANTS):
        for env in PAPER_ENVS:
            for metric in METRICS:
                here = (m["variant"].map(family) == fam) & (m["env"] == env) & (m["metric"] == metric)
                if not here.any():
                    continue
                g = m[here & ~bounded]
                tau, p = math.nan, math.nan
                if len(g) >= 2:
                    res = sps.kendalltau(g["mean"].to_numpy(), g["paper_mean"].to_numpy())
                    tau, p = float(res.statistic), float(res.pvalue)
                rows.append({
                    "family": fam, "env": env, "metric": metric, "n": len(g),
                    "n_left_out": int((here & bounded).sum()), "tau": tau, "p": p,
                })  # fmt: skip
    return pd.DataFrame(rows, columns=["family", "env", "metric", "n", "n_left_out", "tau", "p"])


# --------------------------------------------------------------------------------------------
# Claims.
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Cell:
    mean: float
    ci: float
    n: int
    n_censored: int = 0
    "runs that never rose (a rise cell only); their rise times entered at ``run_length``"
    run_length: float = math.nan

    @property
    def censored(self) -> bool:
        "the mean is a lower bound, not a value"
        return self.n_censored > 0


@dataclass(frozen=True)
class Contrast:
    """Whether one cell differs from another, by the test that is valid for the two (module docstring)."""

    p: float
    "two-sided p; NaN where no valid test exists (censored runs, the runs not at hand)"
    direction: int
    "+1 when the first cell is the better, -1 when the second is, 0 when neither"
    text: str
    "the test and its p, for a claim's reason: ``p=0.03``, ``Gehan p=0.1, censored at 450 s``"

    @property
    def significant(self) -> bool:
        return self.p < ALPHA  # NaN -> False


class _Cells:
    """Lookup of (variant, env, metric) -> Cell in a long cell frame, and of (variant, env) -> its runs."""

    def __init__(self, frame: pd.DataFrame, runs: pd.DataFrame | None = None) -> None:
        self._d: dict[tuple[str, str, str], Cell] = {}
        cens = censoring(frame)
        for r, k, length in zip(
            frame.itertuples(index=False), cens["n_censored"], cens["run_length"], strict=True
        ):
            if r.mean == r.mean:
                self._d[(str(r.variant), str(r.env), str(r.metric))] = Cell(
                    float(r.mean), float(r.ci), int(r.n), int(k), float(length)
                )
        self._runs: dict[tuple[str, str], pd.DataFrame] = {}
        if runs is not None:
            for (variant, env), g in runs.groupby(["variant", "env"], sort=False):
                self._runs[(str(variant), str(env))] = g

    def get(self, variant: str, env: str, metric: str) -> Cell | None:
        c = self._d.get((variant, env, metric))
        return c if c is not None and c.n >= 2 and c.ci == c.ci else None

    def family_rows(self, fam: str, env: str, metric: str) -> dict[str, Cell]:
        return {
            v: c for v in PAPER_VARIANTS if family(v) == fam and (c := self.get(v, env, metric)) is not None
        }

    def contrast(self, first: str, second: str, env: str, metric: str) -> Contrast:
        """``first`` against ``second`` (both present): Welch from the summaries, or Gehan on the runs
        where either is a censored rise cell."""
        a, b = self._d[(first, env, metric)], self._d[(second, env, metric)]
        if not (a.censored or b.censored):
            p = welch_p(a.mean, a.ci, a.n, b.mean, b.ci, b.n)
            return Contrast(p, _direction(a.mean, b.mean, metric), f"p={p:.2g}")
        x, y = self._runs.get((first, env)), self._runs.get((second, env))
        if x is None or y is None:
            return Contrast(
                math.nan, 0, "no test: a mean with runs that never rose is a bound (the runs are needed)"
            )
        censor_at = min(a.run_length, b.run_length)  # a later rise is unknown for the shorter runs
        test = censored_rise_test(
            x["rise"].to_numpy(), x["censored"].to_numpy(), y["rise"].to_numpy(), y["censored"].to_numpy(),
            censor_at,
        )  # fmt: skip
        # A lower mean rank is an earlier rise, which is better (rise is the only censored metric).
        direction = 0 if test.mean_rank_difference == 0 else (1 if test.mean_rank_difference < 0 else -1)
        return Contrast(test.p, direction, f"Gehan p={test.p:.2g}, censored at {censor_at:g} s")


def _direction(a: float, b: float, metric: str) -> int:
    """+1 when value ``a`` is better than ``b`` in ``metric``, -1 when worse, 0 when equal."""
    if a == b:
        return 0
    return 1 if (a > b) == higher_is_better(metric) else -1


@dataclass(frozen=True)
class TestResult:
    __test__ = False  # not a pytest class

    verdict: Verdict
    detail: str
    "what was compared, with the numbers"


def _p(a: Cell, b: Cell) -> float:
    return welch_p(a.mean, a.ci, a.n, b.mean, b.ci, b.n)


def _better(a: Cell, b: Cell, metric: str) -> bool:
    """a's mean is better than b's (strictly)."""
    return _direction(a.mean, b.mean, metric) > 0


def _ci_or_none(ci: float) -> float:
    """A half-width for ordering: NaN (a one-seed cell) below every real one."""
    return -math.inf if ci != ci else ci


def _fmt(c: Cell) -> str:
    m, ci = format_mean_ci(c.mean, c.ci)
    return f"{m}±{ci}" + (f"†{c.n_censored}" if c.censored else "")


def _no_data(*names: str) -> TestResult:
    return TestResult(UNDECIDED, "no data for " + ", ".join(names))


def _equivalence(close: bool, p: float, detail: str) -> TestResult:
    """HOLDS when the means are ``close``; else FAILS when the difference is significant, UNDECIDED if not."""
    if close:
        return TestResult(HOLDS, detail)
    if p < ALPHA:
        return TestResult(FAILS, detail)
    return TestResult(UNDECIDED, detail)


_BOUND_NOTE = "; †: runs that never rose, so the mean is a bound"


@dataclass(frozen=True)
class Better:
    """``variant`` is better than ``other`` in ``metric`` on ``env`` (Welch, or Gehan if censored)."""

    variant: str
    other: str
    env: str
    metric: str

    def evaluate(self, cells: _Cells) -> TestResult:
        a, b = cells.get(self.variant, self.env, self.metric), cells.get(self.other, self.env, self.metric)
        if a is None or b is None:
            return _no_data(f"{self.variant if a is None else self.other} {self.env} {self.metric}")
        c = cells.contrast(self.variant, self.other, self.env, self.metric)
        detail = f"{self.env} {self.metric}: {self.variant} {_fmt(a)} vs {self.other} {_fmt(b)}, {c.text}"
        if c.significant:
            return TestResult(HOLDS if c.direction > 0 else FAILS, detail)
        return TestResult(UNDECIDED, detail)


@dataclass(frozen=True)
class Equivalent:
    """``variant`` and ``other`` are statistically equivalent (each mean inside the other's CI)."""

    variant: str
    other: str
    env: str
    metric: str

    def evaluate(self, cells: _Cells) -> TestResult:
        a, b = cells.get(self.variant, self.env, self.metric), cells.get(self.other, self.env, self.metric)
        if a is None or b is None:
            return _no_data(f"{self.variant if a is None else self.other} {self.env} {self.metric}")
        c = cells.contrast(self.variant, self.other, self.env, self.metric)
        detail = f"{self.env} {self.metric}: {self.variant} {_fmt(a)} vs {self.other} {_fmt(b)}, {c.text}"
        if a.censored or b.censored:
            # Close bounds say nothing of the values: only a significant difference decides.
            return TestResult(FAILS if c.significant else UNDECIDED, detail + _BOUND_NOTE)
        return _equivalence(abs(a.mean - b.mean) <= min(a.ci, b.ci), c.p, detail)


@dataclass(frozen=True)
class BestOrEquivalent:
    """``variant`` has the best mean of its family, or its mean lies inside the best row's CI."""

    variant: str
    env: str
    metric: str

    def evaluate(self, cells: _Cells) -> TestResult:
        rows = cells.family_rows(family(self.variant), self.env, self.metric)
        a = rows.get(self.variant)
        if a is None:
            return _no_data(f"{self.variant} {self.env} {self.metric}")
        sign = 1.0 if higher_is_better(self.metric) else -1.0
        # of rows tied at the best mean, the widest CI: equivalent to it is equivalent to one of them, as
        # stats.bold_cells reads a tie, whatever the rows' order
        best_name = max(rows, key=lambda v: (sign * rows[v].mean, _ci_or_none(rows[v].ci)))
        best = rows[best_name]
        where = f"{self.env} {self.metric}: {self.variant} {_fmt(a)}"
        if not a.censored and (best_name == self.variant or not _better(best, a, self.metric)):
            # A censored row would rise later than its bound, so it is no better than this either.
            return TestResult(HOLDS, f"{where} is the best mean")
        if not (a.censored or best.censored):
            # Every censored row has a bound at or above the best mean: the CI rule is unaffected.
            p = _p(a, best)
            detail = f"{where} vs best {best_name} {_fmt(best)}, p={p:.2g}"
            return _equivalence(abs(a.mean - best.mean) <= best.ci, p, detail)
        # A bound is involved: equivalence cannot be shown, but any row significantly better refutes it.
        for v in rows:
            c = cells.contrast(v, self.variant, self.env, self.metric) if v != self.variant else None
            if c is not None and c.significant and c.direction > 0:
                return TestResult(FAILS, f"{where} vs {v} {_fmt(rows[v])}, {c.text}")
        c = (
            cells.contrast(best_name, self.variant, self.env, self.metric)
            if best_name != self.variant
            else None
        )
        versus = f" vs best {best_name} {_fmt(best)}, {c.text}" if c else " is the best mean"
        return TestResult(UNDECIDED, where + versus + _BOUND_NOTE)


@dataclass(frozen=True)
class Best:
    """``variant`` is better than every other row of its family (Welch, or Gehan if censored)."""

    variant: str
    env: str
    metric: str

    def evaluate(self, cells: _Cells) -> TestResult:
        rows = cells.family_rows(family(self.variant), self.env, self.metric)
        a = rows.get(self.variant)
        if a is None:
            return _no_data(f"{self.variant} {self.env} {self.metric}")
        others = {v: c for v, c in rows.items() if v != self.variant}
        if not others:
            return _no_data(f"other {family(self.variant)} variants on {self.env} {self.metric}")
        vs = {v: cells.contrast(self.variant, v, self.env, self.metric) for v in others}
        beaten_by = [v for v in others if vs[v].significant and vs[v].direction < 0]
        not_beaten = [v for v in others if not (vs[v].significant and vs[v].direction > 0)]
        where = f"{self.env} {self.metric}: {self.variant} {_fmt(a)}"
        if beaten_by:
            worst = beaten_by[0]
            return TestResult(FAILS, f"{self.env} {self.metric}: {worst} {_fmt(others[worst])} beats "
                                     f"{self.variant} {_fmt(a)}, {vs[worst].text}")  # fmt: skip
        if not not_beaten:
            pmax = max(c.p for c in vs.values())
            return TestResult(HOLDS, f"{where} beats all, max p={pmax:.2g}")
        v = not_beaten[0]
        bound = _BOUND_NOTE if a.censored or others[v].censored else ""
        return TestResult(UNDECIDED, f"{where} vs {v} {_fmt(others[v])}, {vs[v].text}{bound}")


Test = Better | Equivalent | BestOrEquivalent | Best


@dataclass(frozen=True)
class Claim:
    key: str
    statement: str
    "the claim as tested, in one line"
    sentence: str
    "the sentence of the paper it tests (Results or Conclusion)"
    tests: tuple[Test, ...]
    "all must hold for the claim to hold"


_DQN_LQR = tuple(v for v in PAPER_VARIANTS if family(v) == "DQN" and v != "DQN")
_LD_TWINS = tuple((v, v.removesuffix("-LD")) for v in PAPER_VARIANTS if v.endswith("-LD"))

CLAIMS: tuple[Claim, ...] = (
    Claim(
        "a",
        "With DQN, every LQR variant beats plain DQN in end performance, on every task.",
        "All LQR-based algorithms outperform baseline DQN due to reduced chattering while maintaining the "
        "goal state, see Figure 1.",
        tuple(Better(v, "DQN", e, "end") for e in PAPER_ENVS for v in _DQN_LQR),
    ),
    Claim(
        "b",
        "DQN-LQR-IA has the best or an equivalent end performance among the DQN variants, on every task.",
        "In the DQN case, the LQR integrated action algorithm (DQN-LQR-IA) consistently presented the best "
        "end performance, although it did not learn significantly faster than using an abstract action "
        "(DQN-LQR-A).",
        tuple(BestOrEquivalent("DQN-LQR-IA", e, "end") for e in PAPER_ENVS),
    ),
    Claim(
        "c",
        "Each -LD variant is equivalent to its known-dynamics twin in rise time and end performance.",
        "Using learned dynamics (*-LD) did not have a large effect on either rise time or end performance, "
        "indicating that the dynamics around the goal state are learned sufficiently quickly such as not "
        "to impede the learning process.",
        tuple(Equivalent(ld, twin, e, m) for ld, twin in _LD_TWINS for e in PAPER_ENVS for m in METRICS),
    ),
    Claim(
        "d",
        "For the 2d flyer, DDPG-LQR-IA has the best rise time and end performance among the DDPG variants.",
        "However, LQR capture (DDPG-LQR(-LD)) shows significantly improved rise time and end performance "
        "for the cart-pole swing-up problem, while LQR integrated action (DDPG-LQR-IA(-LD)) has the best "
        "rise time and end performance for the 2d flyer.",
        tuple(Best("DDPG-LQR-IA", "flyer", m) for m in METRICS),
    ),
    Claim(
        "e",
        "For the cart-pole, LQR capture (DDPG-LQR and DDPG-LQR-LD) improves DDPG's rise time and end "
        "performance.",
        "However, LQR capture (DDPG-LQR(-LD)) shows significantly improved rise time and end performance "
        "for the cart-pole swing-up problem, while LQR integrated action (DDPG-LQR-IA(-LD)) has the best "
        "rise time and end performance for the 2d flyer.",
        tuple(Better(v, "DDPG", "cartpole", m) for v in ("DDPG-LQR", "DDPG-LQR-LD") for m in METRICS),
    ),
)
"the paper's claims, each with the sentence it tests; add one here and it is checked everywhere"


@dataclass(frozen=True)
class ClaimResult:
    claim: Claim
    verdict: Verdict
    results: tuple[TestResult, ...]

    @property
    def reason(self) -> str:
        """The deciding test(s): the first failing one, else the first undecided one, else a count."""
        for v in (FAILS, UNDECIDED):
            hit = [r for r in self.results if r.verdict == v]
            if hit:
                more = f" (+{len(hit) - 1} more {v})" if len(hit) > 1 else ""
                return hit[0].detail + more
        return f"all {len(self.results)} tests hold"


def combine(verdicts: Sequence[Verdict]) -> Verdict:
    """All hold -> holds; any does not hold -> does not hold; otherwise undecided."""
    if any(v == FAILS for v in verdicts):
        return FAILS
    if verdicts and all(v == HOLDS for v in verdicts):
        return HOLDS
    return UNDECIDED


def evaluate_claim(claim: Claim, cells: pd.DataFrame, runs: pd.DataFrame | None = None) -> ClaimResult:
    """Decide one claim on a long cell frame (variant, env, metric, mean, ci, n; n_censored, run_length
    where rise times were censored). ``runs`` (``stats.run_summaries``: variant, env, rise, censored) are
    the runs behind the cells, which a test on a censored rise cell needs (else it is undecided)."""
    lookup = _Cells(cells, runs)
    results = tuple(t.evaluate(lookup) for t in claim.tests)
    return ClaimResult(claim, combine([r.verdict for r in results]), results)


def evaluate_claims(
    cells: pd.DataFrame, claims: Sequence[Claim] = CLAIMS, runs: pd.DataFrame | None = None
) -> list[ClaimResult]:
    """Every claim of ``claims`` decided on ``cells`` (and ``runs``, see :func:`evaluate_claim`)."""
    return [evaluate_claim(c, cells, runs) for c in claims]


@dataclass(frozen=True)
class Comparison:
    cells: pd.DataFrame
    ranks: pd.DataFrame
    claims_ours: list[ClaimResult]
    claims_paper: list[ClaimResult]


def compare(
    ours: pd.DataFrame,
    paper: pd.DataFrame,
    claims: Sequence[Claim] = CLAIMS,
    *,
    runs: pd.DataFrame | None = None,
) -> Comparison:
    """The whole comparison: cells, ranks, and each claim decided on our cells and on the paper's.

    ``runs``: our runs behind ``ours`` (``stats.run_summaries``), for the claim tests on censored rise
    cells; the published table has none (and no censored cell).
    """
    return Comparison(
        cells=compare_cells(ours, paper),
        ranks=rank_agreement(ours, paper),
        claims_ours=evaluate_claims(ours, claims, runs),
        claims_paper=evaluate_claims(paper, claims),
    )


# --------------------------------------------------------------------------------------------
# Rendering.
# --------------------------------------------------------------------------------------------


_RULE = "|ours - paper| <= sqrt(ci_ours^2 + ci_paper^2)"


def _summary(c: Comparison) -> tuple[str, str]:
    """(the measured cells' count, the bounds' count or ""), in words without the rule."""
    cells = c.cells
    judged = cells[cells["consistent"].notna()]
    ok = int(judged["consistent"].astype(bool).sum())
    measured = f"{ok} of {len(judged)} cells consistent with the paper"
    bounds = cells[(cells["n_censored"] > 0) & cells["verdict"].ne(NOT_JUDGED)]
    if bounds.empty:
        return measured, ""
    count = bounds["verdict"].value_counts()
    parts = [f"{int(count.get(v, 0))} {w}" for v, w in (
        (SLOWER_BOUND, "slower than published"),
        (RUNS_SHORTER, "not comparable (runs shorter than the published rise)"),
        (BOUND_UNDECIDED, "undecided"),
    )]  # fmt: skip
    return measured, (
        f"{len(bounds)} cells with runs that never rose (†k) compared as lower bounds: " + ", ".join(parts)
    )


def _ours(r: Any, dagger: str) -> tuple[str, str]:
    """Our mean and half-width as text, the half-width followed by the censoring mark (``†3``)."""
    mean, ci = format_mean_ci(float(r.mean), float(r.ci))
    k = int(r.n_censored)
    return mean, ci + (dagger.format(k=k) if k else "")


def render_markdown(c: Comparison) -> str:
    measured, bounds = _summary(c)
    head = f"{measured} ({_RULE})" + (f"; {bounds}" if bounds else "")
    out = ["## Cells: ours vs published", "", head + ".", ""]
    if bounds:
        out += [
            "†k: k runs of the cell never rose within the run length; they enter at the run length, so the "
            "mean (and the difference) is a lower bound: ≥ in the diff column.",
            "",
        ]
    out += [
        "| task | variant | metric | ours | paper | diff | bound | consistent |",
        "|---|---|---|---:|---:|---:|---:|---|",
    ]
    for r in c.cells.itertuples(index=False):
        om, oc = _ours(r, " †{k}")
        pm, pc = format_published(r.paper_mean, r.paper_ci)
        d, b = format_mean_ci(r.diff, r.bound)
        verdict = f"{r.verdict}: {r.verdict_reason}" if r.verdict == BOUND_UNDECIDED else r.verdict
        out.append(
            f"| {ENV_TITLES.get(r.env, r.env)} | {r.variant} | {METRIC_TITLES[r.metric].name} | {om} ± {oc} "
            f"(n={r.n}) | {pm} ± {pc} | {'≥ ' if r.n_censored else ''}{d} | {b} | {verdict} |"
        )
    out += [
        "",
        "## Rank agreement (Kendall's tau-b of the variant means; cells with runs that never rose are left "
        "out)",
        "",
    ]
    out += [
        "| family | task | metric | variants | left out (†) | tau | p |",
        "|---|---|---|---:|---:|---:|---:|",
    ]
    for r in c.ranks.itertuples(index=False):
        out.append(
            f"| {r.family} | {ENV_TITLES.get(r.env, r.env)} | {METRIC_TITLES[r.metric].name} | {r.n} | "
            f"{r.n_left_out} | {_num(r.tau)} | {_num(r.p)} |"
        )
    out += [
        "",
        "## The paper's claims (95 %: Welch tests and CI overlap from mean, CI, n; Gehan's rank test on the "
        "runs where a rise cell has runs that never rose)",
        "",
    ]
    out += ["| claim | statement | on our data | on the published table |", "|---|---|---|---|"]
    for mine, theirs in zip(c.claims_ours, c.claims_paper, strict=True):
        out.append(
            f'| ({mine.claim.key}) | {mine.claim.statement} <br> *Paper:* "{mine.claim.sentence}" | '
            f"**{mine.verdict}** ({mine.reason}) | **{theirs.verdict}** ({theirs.reason}) |"
        )
    return "\n".join(out) + "\n"


def _num(x: float, digits: int = 2) -> str:
    return "-" if x != x else f"{x:.{digits}f}"


_TEX_ESCAPES = {"\\": r"\textbackslash{}", "&": r"\&", "%": r"\%", "$": r"\$", "#": r"\#", "_": r"\_",
                "{": r"\{", "}": r"\}", "~": r"\textasciitilde{}", "^": r"\textasciicircum{}"}  # fmt: skip


def tex_escape(text: str) -> str:
    """Escape LaTeX's special characters; ``±`` becomes ``$\\pm$``, ``†`` ``$^\\dagger$``."""
    s = "".join(_TEX_ESCAPES.get(ch, ch) for ch in text)
    return s.replace("±", r"$\pm$").replace("†", r"$^\dagger$")


_LATEX_VERDICTS: dict[str, str] = {
    CONSISTENT: "yes",
    INCONSISTENT: "\\textbf{no}",
    NOT_JUDGED: "n/a",
    SLOWER_BOUND: "\\textbf{slower} (bound)",
    RUNS_SHORTER: "runs shorter",
    BOUND_UNDECIDED: "undecided",
}
"the cell verdicts in the narrow LaTeX column; the caption spells them out"


def _latex_summary(c: Comparison) -> str:
    measured, bounds = _summary(c)
    if not bounds:
        return tex_escape(measured) + "."
    return (
        f"{tex_escape(measured)}; {tex_escape(bounds)}. A cell marked $^{{\\dagger k}}$ has k runs that "
        "never rose within the run length; they enter at the run length, so its mean is a lower bound: "
        "\\emph{slower (bound)} when even that lies above the paper's mean by more than the combined "
        "half-width, \\emph{runs shorter} when the runs were given less time than the published rise, "
        "\\emph{undecided} otherwise."
    )


def render_latex(c: Comparison) -> str:
    """Three ``table`` environments (cells, ranks, claims) for ``\\input`` into an ``article`` (booktabs)."""
    lines = ["% Generated by `lqrrepro compare`; needs \\usepackage{booktabs}."]
    # cells: one block of rows per task, columns rise (ours, paper, ok) and end (ours, paper, ok)
    lines += [
        "\\begin{table}[tbp]",
        "\\centering",
        "\\scriptsize",
        "\\setlength{\\tabcolsep}{3pt}",
        "\\caption{Our cells against the published Table~1 (mean $\\pm$ 95\\% half-width). A cell is "
        "consistent when $|\\mathrm{ours} - \\mathrm{paper}| \\leq \\sqrt{\\mathrm{ci}_\\mathrm{ours}^2 + "
        "\\mathrm{ci}_\\mathrm{paper}^2}$. " + _latex_summary(c) + "}",
        "\\label{tab:compare-cells}",
        "\\makebox[\\linewidth][c]{%",
        "\\begin{tabular}{llrrcrrc}",
        "\\toprule",
        " & & "
        + " & ".join(f"\\multicolumn{{3}}{{c}}{{{METRIC_TITLES[m].heading}}}" for m in METRICS)
        + " \\\\",
        "\\cmidrule(lr){3-5} \\cmidrule(lr){6-8}",
        "task & variant & ours & paper & consistent & ours & paper & consistent \\\\",
        "\\midrule",
    ]
    cells = c.cells
    first = True
    for env in dict.fromkeys(cells["env"]):  # the paper's tasks first (_paper_order), a plug-in's after
        g = cells[cells["env"] == env]
        if g.empty:
            continue
        if not first:
            lines.append("\\midrule")
        first = False
        for v in PAPER_VARIANTS:
            parts = [ENV_TITLES.get(env, env) if v == g["variant"].iloc[0] else "", v]
            row = g[g["variant"] == v]
            if row.empty:
                continue
            for metric in METRICS:
                r = row[row["metric"] == metric]
                if r.empty:
                    parts += ["--", "--", ""]
                    continue
                r0 = next(r.itertuples(index=False))
                om, oc = _ours(r0, "$^{{\\dagger{k}}}$")
                pm, pc = format_published(r0.paper_mean, r0.paper_ci)
                parts += [
                    f"{tex_minus(om)} $\\pm$ {oc}",
                    f"{tex_minus(pm)} $\\pm$ {pc}",
                    _LATEX_VERDICTS[r0.verdict],
                ]
            lines.append(" & ".join(parts) + " \\\\")
    lines += ["\\bottomrule", "\\end{tabular}}", "\\end{table}", ""]
    # ranks
    envs = [e for e in PAPER_ENVS if e in set(c.ranks["env"])]
    lines += [
        "\\begin{table}[tbp]",
        "\\centering",
        "\\small",
        "\\caption{Rank agreement with the paper: Kendall's $\\tau_b$ between our variant means and the "
        "published ones within each family, task and metric (number of variants compared in brackets, "
        "then the number left out for runs that never rose: their means are bounds, not values).}",
        "\\label{tab:compare-ranks}",
        "\\makebox[\\linewidth][c]{%",
        f"\\begin{{tabular}}{{ll{'r' * len(envs)}}}",
        "\\toprule",
        "family & metric & " + " & ".join(ENV_TITLES.get(e, e) for e in envs) + " \\\\",
        "\\midrule",
    ]
    for fam in dict.fromkeys(c.ranks["family"]):
        for metric in METRICS:
            parts = [fam, METRIC_TITLES[metric].name]
            for e in envs:
                r = c.ranks[
                    (c.ranks["family"] == fam) & (c.ranks["env"] == e) & (c.ranks["metric"] == metric)
                ]
                if r.empty:
                    parts.append("--")
                    continue
                left_out = int(r["n_left_out"].iloc[0])
                counts = f"{r['n'].iloc[0]}" + (f"; {left_out}$^\\dagger$" if left_out else "")
                parts.append(f"{tex_minus(_num(r['tau'].iloc[0]))} ({counts})")
            lines.append(" & ".join(parts) + " \\\\")
    lines += ["\\bottomrule", "\\end{tabular}}", "\\end{table}", ""]
    # claims
    lines += [
        "\\begin{table}[tbp]",
        "\\centering",
        "\\scriptsize",
        "\\caption{The paper's claims, decided at 95\\% (Welch t-tests and CI overlap from mean, CI and n; "
        "Gehan's rank test on the runs where a rise cell has runs that never rose, $^\\dagger$; "
        "the procedure is in \\texttt{lqrrepro/analysis/compare.py}) on our data and on the published "
        "table (n = 20).}",
        "\\label{tab:compare-claims}",
        "\\makebox[\\linewidth][c]{%",
        "\\begin{tabular}{lp{0.46\\linewidth}p{0.25\\linewidth}p{0.25\\linewidth}}",
        "\\toprule",
        " & claim (and the paper's sentence) & our data & published table \\\\",
        "\\midrule",
    ]
    for mine, theirs in zip(c.claims_ours, c.claims_paper, strict=True):
        claim = mine.claim
        lines.append(
            f"({claim.key}) & \\raggedright {tex_escape(claim.statement)}"
            f" \\newline \\emph{{``{tex_escape(claim.sentence)}''}}"
            f" & \\raggedright \\textbf{{{mine.verdict}}}: {tex_escape(mine.reason)}"
            f" & \\raggedright \\textbf{{{theirs.verdict}}}: {tex_escape(theirs.reason)} \\tabularnewline"
        )
    lines += ["\\bottomrule", "\\end{tabular}}", "\\end{table}"]
    return "\n".join(lines) + "\n"


def render_csv(c: Comparison) -> str:
    """The cells of the comparison (:func:`compare_cells`' columns, full precision), one row per cell."""
    return c.cells.to_csv(index=False)


def render_comparison(c: Comparison, fmt: str) -> str:
    """Dispatch on ``fmt`` (one of :data:`COMPARE_FORMATS`)."""
    if fmt == "markdown":
        return render_markdown(c)
    if fmt == "latex":
        return render_latex(c)
    if fmt == "csv":
        return render_csv(c)
    raise AnalysisError(f"unknown comparison format {fmt!r}; valid: {', '.join(COMPARE_FORMATS)}")

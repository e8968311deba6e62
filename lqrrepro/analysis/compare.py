"""Our Table 1 against the published one: cell by cell, rank by rank, and claim by claim.

Every function here works on *summary statistics* only, long cell frames with columns ``variant, env,
metric, mean, ci, n`` (``stats.cell_summaries``, ``stats.published_cells``), so exactly the same procedure
runs on our data and on the paper's table (mean +- 95 % half-width, n = 20 runs per cell).

Cells
    A cell is *consistent* with the paper when ``|ours - paper| <= sqrt(ci_ours^2 + ci_paper^2)``, the
    combined half-widths. A cell with an undefined half-width (fewer than two seeds) is not judged.

Ranks
    Within each family (DQN, DDPG), task and metric, Kendall's tau-b (``scipy.stats.kendalltau``) between
    our means and the paper's over the variants present in both (needs at least two).

Claims
    Each claim of the paper is data (:data:`CLAIMS`): the sentence it tests and a conjunction of pairwise
    tests. Every test is decided at the 95 % level (alpha = 0.05) from (mean, ci, n) of the cells involved,
    with the standard deviation recovered as ``s = ci * sqrt(n) / t_{0.975, n-1}`` and Welch's two-sided
    t-test (``scipy.stats.ttest_ind_from_stats``, ``equal_var=False``):

    ``Better(a, b)``: *a* is better than *b* (lower rise time, higher end performance).
        holds if Welch p < 0.05 and the difference goes the claimed way; does not hold if p < 0.05 the
        other way; undecided otherwise.
    ``Equivalent(a, b)``: in the paper's sense of "statistically equivalent" (the bold rule: a mean inside
        the other row's confidence interval).
        holds if each mean lies inside the other's 95 % CI, ``|a - b| <= min(ci_a, ci_b)``; does not hold if
        Welch p < 0.05; undecided otherwise. (The two outcomes cannot both occur: a significant Welch test
        needs ``|a - b|`` of about ``sqrt(ci_a^2 + ci_b^2)`` or more.)
    ``BestOrEquivalent(a)``: *a* is the best of its family or equivalent to the best (the bold rule).
        holds if *a* has the best mean or its mean lies inside the best row's CI; does not hold if the best
        row is better than *a* with Welch p < 0.05; undecided otherwise.
    ``Best(a)``: *a* is the best of its family.
        holds if *a* has the best mean and is better than every other row of its family with Welch
        p < 0.05; does not hold if some row is better than *a* with p < 0.05; undecided otherwise.

    A claim holds when all its tests hold, does not hold when any of them does not hold, and is undecided
    otherwise. A test whose cells are missing, or have fewer than two seeds, is undecided ("no data").
    Rise times of censored runs enter at the run length, so a Welch test on rise times containing censored
    runs is approximate (it treats lower bounds as values); the table marks such cells.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from importlib import resources
from typing import Literal

import pandas as pd
from scipy import stats as sps

from lqrrepro.analysis.stats import (
    METRIC_TITLES,
    METRICS,
    PAPER_ENVS,
    PAPER_VARIANTS,
    AnalysisError,
    family,
    higher_is_better,
    welch_p,
)
from lqrrepro.analysis.table import ENV_TITLES, format_mean_ci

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


def compare_cells(ours: pd.DataFrame, paper: pd.DataFrame) -> pd.DataFrame:
    """Every cell of ours: ours, paper, difference, combined half-width, consistent.

    Columns: variant, env, metric, mean, ci, n, paper_mean, paper_ci, diff, bound, consistent (True,
    False, or NA when our half-width is undefined or the paper has no such cell: a plug-in task's cells
    are shown, not compared). Rows in the paper's order.
    """
    keys = ["variant", "env", "metric"]
    o = ours[[*keys, "mean", "ci", "n"]]
    p = paper[[*keys, "mean", "ci"]].rename(columns={"mean": "paper_mean", "ci": "paper_ci"})
    m = o.merge(p, on=keys, how="left")
    m = m[m["mean"].notna()].copy()
    m["diff"] = m["mean"] - m["paper_mean"]
    m["bound"] = (m["ci"] ** 2 + m["paper_ci"] ** 2) ** 0.5
    consistent = m["diff"].abs() <= m["bound"]
    m["consistent"] = consistent.astype("boolean").where(m["ci"].notna() & m["paper_mean"].notna(), pd.NA)
    return _paper_order(m).reset_index(drop=True)


def _paper_order(frame: pd.DataFrame) -> pd.DataFrame:
    vo = {v: i for i, v in enumerate(PAPER_VARIANTS)}
    eo = {e: i for i, e in enumerate(PAPER_ENVS)}
    mo = {m: i for i, m in enumerate(METRICS)}
    key = (
        frame["env"].map(eo).fillna(99) * 10_000
        + frame["variant"].map(vo).fillna(99) * 10
        + frame["metric"].map(mo).fillna(9)
    )
    return frame.assign(_k=key).sort_values("_k", kind="stable").drop(columns="_k")


# --------------------------------------------------------------------------------------------
# Ranks.
# --------------------------------------------------------------------------------------------


def rank_agreement(ours: pd.DataFrame, paper: pd.DataFrame) -> pd.DataFrame:
    """Kendall's tau-b of the variant means, ours vs the paper's, per family, env and metric.

    Columns: family, env, metric, n (variants compared), tau, p (NaN when n < 2 or a side is constant).
    """
    keys = ["variant", "env", "metric"]
    m = ours[[*keys, "mean"]].merge(
        paper[[*keys, "mean"]].rename(columns={"mean": "paper_mean"}), on=keys, how="inner"
    )
    m = m[m["mean"].notna() & m["paper_mean"].notna()]
    rows: list[dict[str, object]] = []
    for fam in dict.fromkeys(family(v) for v in PAPER_VARIANTS):
        for env in PAPER_ENVS:
            for metric in METRICS:
                g = m[(m["variant"].map(family) == fam) & (m["env"] == env) & (m["metric"] == metric)]
                if g.empty:
                    continue
                tau, p = math.nan, math.nan
                if len(g) >= 2:
                    res = sps.kendalltau(g["mean"].to_numpy(), g["paper_mean"].to_numpy())
                    tau, p = float(res.statistic), float(res.pvalue)
                rows.append({"family": fam, "env": env, "metric": metric, "n": len(g), "tau": tau, "p": p})
    return pd.DataFrame(rows, columns=["family", "env", "metric", "n", "tau", "p"])


# --------------------------------------------------------------------------------------------
# Claims.
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Cell:
    mean: float
    ci: float
    n: int


class _Cells:
    """Lookup of (variant, env, metric) -> Cell in a long cell frame."""

    def __init__(self, frame: pd.DataFrame) -> None:
        self._d: dict[tuple[str, str, str], Cell] = {}
        for r in frame.itertuples(index=False):
            if r.mean == r.mean:
                self._d[(str(r.variant), str(r.env), str(r.metric))] = Cell(
                    float(r.mean), float(r.ci), int(r.n)
                )

    def get(self, variant: str, env: str, metric: str) -> Cell | None:
        c = self._d.get((variant, env, metric))
        return c if c is not None and c.n >= 2 and c.ci == c.ci else None

    def family_rows(self, fam: str, env: str, metric: str) -> dict[str, Cell]:
        return {
            v: c for v in PAPER_VARIANTS if family(v) == fam and (c := self.get(v, env, metric)) is not None
        }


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
    return a.mean > b.mean if higher_is_better(metric) else a.mean < b.mean


def _fmt(c: Cell) -> str:
    m, ci = format_mean_ci(c.mean, c.ci)
    return f"{m}±{ci}"


def _no_data(*names: str) -> TestResult:
    return TestResult(UNDECIDED, "no data for " + ", ".join(names))


def _equivalence(close: bool, p: float, detail: str) -> TestResult:
    """HOLDS when the means are ``close``; else FAILS when the difference is significant, UNDECIDED if not."""
    if close:
        return TestResult(HOLDS, detail)
    if p < ALPHA:
        return TestResult(FAILS, detail)
    return TestResult(UNDECIDED, detail)


@dataclass(frozen=True)
class Better:
    """``variant`` is better than ``other`` in ``metric`` on ``env`` (Welch, alpha)."""

    variant: str
    other: str
    env: str
    metric: str

    def evaluate(self, cells: _Cells) -> TestResult:
        a, b = cells.get(self.variant, self.env, self.metric), cells.get(self.other, self.env, self.metric)
        if a is None or b is None:
            return _no_data(f"{self.variant if a is None else self.other} {self.env} {self.metric}")
        p = _p(a, b)
        detail = f"{self.env} {self.metric}: {self.variant} {_fmt(a)} vs {self.other} {_fmt(b)}, p={p:.2g}"
        if p < ALPHA:
            return TestResult(HOLDS if _better(a, b, self.metric) else FAILS, detail)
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
        p = _p(a, b)
        detail = f"{self.env} {self.metric}: {self.variant} {_fmt(a)} vs {self.other} {_fmt(b)}, p={p:.2g}"
        return _equivalence(abs(a.mean - b.mean) <= min(a.ci, b.ci), p, detail)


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
        best_name = max(rows, key=lambda v: rows[v].mean if higher_is_better(self.metric) else -rows[v].mean)
        best = rows[best_name]
        if best_name == self.variant or not _better(best, a, self.metric):
            return TestResult(HOLDS, f"{self.env} {self.metric}: {self.variant} {_fmt(a)} is the best mean")
        p = _p(a, best)
        detail = (
            f"{self.env} {self.metric}: {self.variant} {_fmt(a)} vs best {best_name} {_fmt(best)}, p={p:.2g}"
        )
        return _equivalence(abs(a.mean - best.mean) <= best.ci, p, detail)


@dataclass(frozen=True)
class Best:
    """``variant`` is better than every other row of its family (Welch, alpha)."""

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
        ps = {v: _p(a, c) for v, c in others.items()}
        beaten_by = [v for v, c in others.items() if ps[v] < ALPHA and _better(c, a, self.metric)]
        not_beaten = [v for v, c in others.items() if not (ps[v] < ALPHA and _better(a, c, self.metric))]
        if beaten_by:
            worst = beaten_by[0]
            return TestResult(
                FAILS,
                f"{self.env} {self.metric}: {worst} {_fmt(others[worst])} beats {self.variant} {_fmt(a)}, "
                f"p={ps[worst]:.2g}",
            )
        if not not_beaten:
            pmax = max(ps.values())
            return TestResult(
                HOLDS, f"{self.env} {self.metric}: {self.variant} {_fmt(a)} beats all, max p={pmax:.2g}"
            )
        v = not_beaten[0]
        return TestResult(
            UNDECIDED,
            f"{self.env} {self.metric}: {self.variant} {_fmt(a)} vs {v} {_fmt(others[v])}, p={ps[v]:.2g}",
        )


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


def evaluate_claim(claim: Claim, cells: pd.DataFrame) -> ClaimResult:
    """Decide one claim on a long cell frame (variant, env, metric, mean, ci, n)."""
    lookup = _Cells(cells)
    results = tuple(t.evaluate(lookup) for t in claim.tests)
    return ClaimResult(claim, combine([r.verdict for r in results]), results)


def evaluate_claims(cells: pd.DataFrame, claims: Sequence[Claim] = CLAIMS) -> list[ClaimResult]:
    return [evaluate_claim(c, cells) for c in claims]


@dataclass(frozen=True)
class Comparison:
    cells: pd.DataFrame
    ranks: pd.DataFrame
    claims_ours: list[ClaimResult]
    claims_paper: list[ClaimResult]


def compare(ours: pd.DataFrame, paper: pd.DataFrame, claims: Sequence[Claim] = CLAIMS) -> Comparison:
    """The whole comparison: cells, ranks, and each claim decided on our cells and on the paper's."""
    return Comparison(
        cells=compare_cells(ours, paper),
        ranks=rank_agreement(ours, paper),
        claims_ours=evaluate_claims(ours, claims),
        claims_paper=evaluate_claims(paper, claims),
    )


# --------------------------------------------------------------------------------------------
# Rendering.
# --------------------------------------------------------------------------------------------


def _consistent_word(x: object) -> str:
    if x is pd.NA or x is None or (isinstance(x, float) and x != x):
        return "n/a"
    return "yes" if bool(x) else "no"


def _summary(c: Comparison) -> str:
    judged = c.cells[c.cells["consistent"].notna()]
    ok = int(judged["consistent"].astype(bool).sum())
    rule = "|ours - paper| <= sqrt(ci_ours^2 + ci_paper^2)"
    return f"{ok} of {len(judged)} cells consistent with the paper ({rule})"


def render_markdown(c: Comparison) -> str:
    out = ["## Cells: ours vs published", "", _summary(c) + ".", ""]
    out += [
        "| task | variant | metric | ours | paper | diff | bound | consistent |",
        "|---|---|---|---:|---:|---:|---:|---|",
    ]
    for r in c.cells.itertuples(index=False):
        om, oc = format_mean_ci(r.mean, r.ci)
        pm, pc = format_mean_ci(r.paper_mean, r.paper_ci)
        d, b = format_mean_ci(r.diff, r.bound)
        out.append(
            f"| {ENV_TITLES.get(r.env, r.env)} | {r.variant} | {METRIC_TITLES[r.metric].name} | {om} ± {oc} "
            f"(n={r.n}) | {pm} ± {pc} | {d} | {b} | {_consistent_word(r.consistent)} |"
        )
    out += ["", "## Rank agreement (Kendall's tau-b of the variant means)", ""]
    out += ["| family | task | metric | variants | tau | p |", "|---|---|---|---:|---:|---:|"]
    for r in c.ranks.itertuples(index=False):
        out.append(
            f"| {r.family} | {ENV_TITLES.get(r.env, r.env)} | {METRIC_TITLES[r.metric].name} | {r.n} | "
            f"{_num(r.tau)} | {_num(r.p)} |"
        )
    out += ["", "## The paper's claims (95 %: Welch tests and CI overlap from mean, CI, n)", ""]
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
    """Escape LaTeX's special characters; ``±`` becomes ``$\\pm$``."""
    s = "".join(_TEX_ESCAPES.get(ch, ch) for ch in text)
    return s.replace("±", r"$\pm$")


def _tex_minus(s: str) -> str:
    return ("$-$" + s[1:]) if s.startswith("-") and s != "-" else s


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
        "\\mathrm{ci}_\\mathrm{paper}^2}$. " + tex_escape(_summary(c).split(" (")[0]) + ".}",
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
                r0 = r.iloc[0]
                om, oc = format_mean_ci(r0["mean"], r0["ci"])
                pm, pc = format_mean_ci(r0["paper_mean"], r0["paper_ci"])
                word = _consistent_word(r0["consistent"])
                parts += [
                    f"{_tex_minus(om)} $\\pm$ {oc}",
                    f"{_tex_minus(pm)} $\\pm$ {pc}",
                    "\\textbf{no}" if word == "no" else word,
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
        "published ones within each family, task and metric (number of variants compared in brackets).}",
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
                parts.append("--" if r.empty else f"{_tex_minus(_num(r['tau'].iloc[0]))} ({r['n'].iloc[0]})")
            lines.append(" & ".join(parts) + " \\\\")
    lines += ["\\bottomrule", "\\end{tabular}}", "\\end{table}", ""]
    # claims
    lines += [
        "\\begin{table}[tbp]",
        "\\centering",
        "\\scriptsize",
        "\\caption{The paper's claims, decided at 95\\% (Welch t-tests and CI overlap from mean, CI and n; "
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


def render_comparison(c: Comparison, fmt: str) -> str:
    if fmt == "markdown":
        return render_markdown(c)
    if fmt == "latex":
        return render_latex(c)
    raise AnalysisError(f"unknown comparison format {fmt!r}; valid: latex, markdown")

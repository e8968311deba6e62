"""Table 1 of the paper from our runs: layout, censoring marks, partial cells, LaTeX / Markdown / CSV.

:func:`build_table` turns the per-cell statistics (``stats.cell_summaries``) into the table's cells in the
paper's order and decides bold; the ``render_*`` functions print it. All pure: the command reads the
database and the recipe, these functions only compute and format.

Formatting: the half-width is printed with two significant digits (no decimals from 10 up), and the mean
with the same number of decimals, as the paper does for most cells (``350 +- 46``, ``-802 +- 3.5``).
A cell that contains censored runs (runs that never rose) carries a dagger with their count,
``1590 +- 600 (dagger 3)``: those runs enter the mean at their run length, so the mean is a lower bound.
A cell with fewer seeds than the recipe asks for is refused unless ``allow_partial``; then it shows its n.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping
from dataclasses import dataclass

import pandas as pd

from lqrrepro.analysis import FORMATS
from lqrrepro.analysis.stats import (
    CONSECUTIVE,
    END_FRACTION,
    METRIC_TITLES,
    AnalysisError,
    BoldRule,
    RiseRule,
    bold_cells,
    cell_summaries,
    family,
    rise_rule,
    run_summaries,
    variant_order,
)
from lqrrepro.envs.registry import order_envs, task_classes, task_names
from lqrrepro.recipe import Recipe, run_length


class _EnvTitles(Mapping[str, str]):
    """Task name -> ``Task.title`` of every registered task, read from the registry when first asked."""

    def _titles(self) -> dict[str, str]:
        return {name: cls.title for name, cls in task_classes().items()}

    def __getitem__(self, env: str) -> str:
        return self._titles()[env]

    def __iter__(self) -> Iterator[str]:
        return iter(self._titles())

    def __len__(self) -> int:
        return len(self._titles())


ENV_TITLES: Mapping[str, str] = _EnvTitles()
"what the table and the figures call each task (``Task.title``)"


class PartialCellError(AnalysisError):
    """A table cell has fewer seeds than the recipe asks for."""


@dataclass(frozen=True)
class TableSpec:
    """What the table is about, from the recipe: its rows, columns, thresholds and seeds."""

    variants: tuple[str, ...]
    "rows, in the paper's order"
    envs: tuple[str, ...]
    "column groups, in the paper's order"
    rise_rules: Mapping[str, RiseRule]
    "how the rise time is read, per env (threshold, first or last test, full-length episodes)"
    run_lengths: Mapping[str, float]
    "learning seconds a run is given, per env (the rise time of a censored run)"
    seeds: int
    "seeds per cell the recipe asks for"
    recipe_name: str = ""

    @property
    def thresholds(self) -> dict[str, float]:
        "rise threshold on the test return, per env"
        return {e: r.threshold for e, r in self.rise_rules.items()}


def run_length_s(recipe: Recipe, env: str) -> float:
    """Learning seconds of one run of ``env``: learning episodes x steps x dt, or learning steps x dt."""
    task = recipe.task(env)
    return run_length(task).learning_time


def parse_thresholds(items: list[str] | tuple[str, ...]) -> dict[str, float]:
    """``["flyer=-7", "pendulum=-900"]`` -> ``{"flyer": -7.0, "pendulum": -900.0}`` (``--threshold``)."""
    out: dict[str, float] = {}
    for item in items:
        env, sep, text = item.partition("=")
        env = env.strip().lower()
        if not sep or env not in task_names():
            raise AnalysisError(
                f"bad --threshold {item!r}: expected ENV=VALUE with ENV one of {', '.join(task_names())}"
            )
        try:
            out[env] = float(text)
        except ValueError:
            raise AnalysisError(f"bad --threshold {item!r}: {text.strip()!r} is not a number") from None
    return out


def table_spec(
    recipe: Recipe, *, rise_at: str | None = None, thresholds: Mapping[str, float] | None = None
) -> TableSpec:
    """The table of a recipe: its variants and envs (in the paper's order), rise rules, run lengths, seeds.

    ``rise_at`` and ``thresholds`` (per env) are analysis-only overrides of the recipe's rise rule.
    """
    variants = tuple(sorted(recipe.sweep.variants, key=variant_order))
    envs = order_envs(recipe.sweep.envs)
    thresholds = thresholds or {}
    for e in thresholds:
        if e not in envs:
            raise AnalysisError(
                f"--threshold for {e!r}, which recipe {recipe.name} has not; valid: {', '.join(envs)}"
            )
    return TableSpec(
        variants=variants,
        envs=envs,
        rise_rules={e: rise_rule(recipe, e, at=rise_at, threshold=thresholds.get(e)) for e in envs},
        run_lengths={e: run_length_s(recipe, e) for e in envs},
        seeds=recipe.sweep.seeds,
        recipe_name=recipe.name,
    )


def table_cells(
    episodes: pd.DataFrame,
    spec: TableSpec,
    *,
    allow_partial: bool = False,
    bold: BoldRule = "ci",
) -> pd.DataFrame:
    """Test episodes -> the table's cells (see :func:`build_table`)."""
    runs = run_summaries(episodes, spec.rise_rules, spec.run_lengths)
    return build_table(cell_summaries(runs), spec, allow_partial=allow_partial, bold=bold)


def build_table(
    cells: pd.DataFrame,
    spec: TableSpec,
    *,
    allow_partial: bool = False,
    bold: BoldRule = "ci",
) -> pd.DataFrame:
    """The table's cells: one row per (variant, env, metric) of ``spec``, in the paper's order.

    Columns: variant, env, metric, mean, ci, n, n_censored, run_length (the learning seconds a run of
    the env was given: the rise time a censored run enters at), bold, partial. A cell with no runs has
    n = 0 and NaN mean. Raises :class:`PartialCellError` naming the first cell with fewer than ``spec.seeds``
    seeds, unless ``allow_partial``.
    """
    index = pd.MultiIndex.from_product(
        [list(spec.variants), list(spec.envs), ["rise", "end"]], names=["variant", "env", "metric"]
    )
    got = cells.set_index(["variant", "env", "metric"])
    out = got.reindex(index)[["mean", "ci", "n", "n_censored"]].reset_index()
    out["n"] = out["n"].fillna(0).astype(int)
    out["n_censored"] = out["n_censored"].fillna(0).astype(int)
    out["run_length"] = out["env"].map(dict(spec.run_lengths)).astype(float)
    out["partial"] = out["n"] < spec.seeds
    if not allow_partial and out["partial"].any():
        short = out[out["partial"]].drop_duplicates(["variant", "env"])
        recipe = f"recipe {spec.recipe_name}" if spec.recipe_name else "the recipe"
        fix = "finish the runs (lqrrepro work) or pass --allow-partial to show n in each short cell"
        if len(short) == 1:
            r = short.iloc[0]
            raise PartialCellError(
                f"cell {r['variant']} on {r['env']} has {r['n']} of the {spec.seeds} seeds {recipe} asks "
                f"for; {fix}"
            )
        names = [f"{r.variant} on {r.env} ({r.n})" for r in short.itertuples()]
        more = f" and {len(names) - 3} more" if len(names) > 3 else ""
        raise PartialCellError(
            f"{len(names)} cells have fewer than the {spec.seeds} seeds {recipe} asks for: "
            f"{', '.join(names[:3])}{more}; {fix}"
        )
    out["bold"] = bold_cells(out, bold).astype(bool)
    return out


# --------------------------------------------------------------------------------------------
# Number formatting.
# --------------------------------------------------------------------------------------------


def decimals_for(ci: float, mean: float = math.nan) -> int:
    """Decimals that print ``ci`` with two significant digits (0 from 10 up); from the mean when ci is NaN/0.

    >>> [decimals_for(x) for x in (1493, 46, 10, 9.1, 0.8, 0.04)]
    [0, 0, 0, 1, 2, 3]
    """
    ref = ci if (ci == ci and ci > 0) else abs(mean)
    if not (ref == ref) or ref == 0 or math.isinf(ref):
        return 0
    return max(0, 1 - math.floor(math.log10(ref)))


def format_mean_ci(mean: float, ci: float) -> tuple[str, str]:
    """``(mean, ci)`` as strings with matching decimals; NaN prints as ``-`` (no data / one seed)."""
    if mean != mean:
        return "-", "-"
    d = decimals_for(ci, mean)
    m = f"{mean:.{d}f}"
    if m.lstrip("-").strip("0.") == "":  # avoid "-0"
        m = m.lstrip("-")
    return m, ("-" if ci != ci else f"{ci:.{d}f}")


def format_published(mean: float, ci: float) -> tuple[str, str]:
    """A published cell as the paper prints it: its own digits (published-table1.csv keeps them: -802 and
    3.5, not -802.0), where ``format_mean_ci`` would pad the mean to the half-width's decimals."""
    return ("-" if mean != mean else f"{mean:g}"), ("-" if ci != ci else f"{ci:g}")


# --------------------------------------------------------------------------------------------
# Captions.
# --------------------------------------------------------------------------------------------


def _fmt_threshold(x: float) -> str:
    return f"{x:g}"


def caption_text(spec: TableSpec, cells: pd.DataFrame, bold: BoldRule, latex: bool) -> str:
    """The caption: what the numbers are, the thresholds, the seeds, the bold rule and the marks."""
    minus = TEX_MINUS if latex else "-"
    pm = "$\\pm$" if latex else "±"
    dagger = "$^\\dagger$" if latex else "†"
    pct = "\\%" if latex else "%"
    thr = ", ".join(
        f"{ENV_TITLES.get(e, e)} {_fmt_threshold(spec.thresholds[e]).replace('-', minus)}" for e in spec.envs
    )
    rules = list(spec.rise_rules.values())
    which = (
        "third"
        if all(r.at == "last" for r in rules)
        else "first"
        if all(r.at == "first" for r in rules)
        else "first or third (per task)"
    )
    full = [ENV_TITLES.get(e, e) for e, r in spec.rise_rules.items() if r.full_episode_steps]
    full_txt = (
        f" For the {', '.join(full)}, the episodes must also run their full length: leaving the area ends an "
        "episode early at a small cost, so a crash can score above the threshold and never counts."
        if full
        else ""
    )
    n_txt = f"{spec.seeds} seeds" if spec.seeds != 1 else "1 seed"
    if bool(cells["partial"].any()):
        n_txt += " (cells marked n=k have only k)"
    geq = "$\\geq$" if latex else ">="
    bold_txt = "the best mean within the algorithm family (DQN or DDPG) and every row " + (
        f"whose mean lies inside the best row's 95{pct} confidence interval"
        if bold == "ci"
        else f"not significantly different from it (two-sided Welch t-test, p {geq} 0.05)"
    )
    censored = int(cells.loc[cells["metric"] == "rise", "n_censored"].sum())
    cens_txt = (
        f"{dagger}k: k runs of the cell never rose; they enter the mean at their run length, which makes "
        "it a lower bound "
        + (f"({censored} such runs in all)." if censored else "(none here: every run rose).")
    )
    return (
        f"Mean {pm} 95{pct} confidence half-width (Student t, n{minus}1 degrees of freedom) over {n_txt} "
        f"of the rise time and the end performance. Rise time: the learning time of the {which} of the first "
        f"{CONSECUTIVE} consecutive test episodes whose returns all exceed the threshold ({thr}; these "
        f"thresholds are this reproduction's choice, the paper gives none).{full_txt} End performance: "
        f"the mean test return over the last {round(END_FRACTION * 100)}{pct} of a run's test episodes "
        "(rounded up). "
        f"Bold: {bold_txt}. {cens_txt}"
    )


# --------------------------------------------------------------------------------------------
# Renderers.
# --------------------------------------------------------------------------------------------


def _cell(cells: pd.DataFrame, variant: str, env: str, metric: str) -> pd.Series:
    hit = cells[(cells["variant"] == variant) & (cells["env"] == env) & (cells["metric"] == metric)]
    return hit.iloc[0]


TEX_MINUS = "$-$"
"a minus sign in LaTeX text, where a bare hyphen would print as a hyphen"


def tex_minus(s: str) -> str:
    """A formatted number for LaTeX text: its leading minus as :data:`TEX_MINUS` (``"-"`` alone, an empty
    cell, stays as it is)."""
    return s.replace("-", TEX_MINUS, 1) if s.startswith("-") and s != "-" else s


def _latex_cell(c: pd.Series) -> tuple[str, str]:
    mean, ci = format_mean_ci(float(c["mean"]), float(c["ci"]))
    if mean == "-":
        return "--", ""
    m = tex_minus(mean)
    if bool(c["bold"]):
        m = f"\\textbf{{{m}}}"
    marks = ""
    if int(c["n_censored"]):
        marks += f"$^{{\\dagger{int(c['n_censored'])}}}$"
    if bool(c["partial"]):
        marks += f"\\,{{\\scriptsize(n={int(c['n'])})}}"
    return m, (ci if ci != "-" else "--") + marks


def render_latex(cells: pd.DataFrame, spec: TableSpec, bold: BoldRule = "ci") -> str:
    """A ``table`` environment (booktabs rules, plain tabular) for ``\\input`` into an ``article``."""
    col = "r@{\\,$\\pm$\\,}l"
    lines = [
        "% Generated by `lqrrepro table`; needs \\usepackage{booktabs}.",
        "\\begin{table}[tbp]",
        "\\centering",
        "\\scriptsize",
        "\\setlength{\\tabcolsep}{3.5pt}",
        f"\\caption{{{caption_text(spec, cells, bold, latex=True)}}}",
        "\\label{tab:results}",
        # \makebox lets the table use the margins of a one-column article instead of overflowing
        "\\makebox[\\linewidth][c]{%",
        f"\\begin{{tabular}}{{l{col * (2 * len(spec.envs))}}}",
        "\\toprule",
        " & " + " & ".join(f"\\multicolumn{{4}}{{c}}{{{ENV_TITLES.get(e, e)}}}" for e in spec.envs) + " \\\\",
        " ".join(f"\\cmidrule(lr){{{2 + 4 * i}-{5 + 4 * i}}}" for i in range(len(spec.envs))),
        " & "
        + " & ".join(
            f"\\multicolumn{{2}}{{c}}{{{METRIC_TITLES[m].heading}}}"
            for _ in spec.envs
            for m in ("rise", "end")
        )
        + " \\\\",
        "\\midrule",
    ]
    previous = None
    for v in spec.variants:
        if previous is not None and family(v) != family(previous):
            lines.append("\\midrule")
        previous = v
        parts = [v]
        for e in spec.envs:
            for m in ("rise", "end"):
                parts.extend(_latex_cell(_cell(cells, v, e, m)))
        lines.append(" & ".join(parts) + " \\\\")
    lines += ["\\bottomrule", "\\end{tabular}}", "\\end{table}"]
    return "\n".join(lines) + "\n"


def _md_cell(c: pd.Series) -> str:
    mean, ci = format_mean_ci(float(c["mean"]), float(c["ci"]))
    if mean == "-":
        return "–"
    text = f"**{mean}**" if bool(c["bold"]) else mean
    if ci != "-":
        text += f" ± {ci}"
    if int(c["n_censored"]):
        text += f" †{int(c['n_censored'])}"
    if bool(c["partial"]):
        text += f" (n={int(c['n'])})"
    return text


def render_markdown(cells: pd.DataFrame, spec: TableSpec, bold: BoldRule = "ci") -> str:
    """A Markdown table (one column per env and metric) followed by its caption."""
    header = ["variant"] + [
        f"{ENV_TITLES.get(e, e)} {METRIC_TITLES[m].heading}" for e in spec.envs for m in ("rise", "end")
    ]
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join(["---"] + ["---:"] * (len(header) - 1)) + "|"]
    for v in spec.variants:
        parts = [v] + [_md_cell(_cell(cells, v, e, m)) for e in spec.envs for m in ("rise", "end")]
        lines.append("| " + " | ".join(parts) + " |")
    return "\n".join(lines) + "\n\n" + caption_text(spec, cells, bold, latex=False) + "\n"


CSV_COLUMNS = (
    "variant",
    "env",
    "rise_mean_s",
    "rise_ci_s",
    "end_mean",
    "end_ci",
    "rise_bold",
    "end_bold",
    "n",
    "rise_censored",
)


def table_wide(cells: pd.DataFrame, spec: TableSpec) -> pd.DataFrame:
    """The cells in the wide layout of ``published-table1.csv`` (unrounded), plus n and censored counts."""
    rows: list[dict[str, object]] = []
    for e in spec.envs:
        for v in spec.variants:
            r, d = _cell(cells, v, e, "rise"), _cell(cells, v, e, "end")
            rows.append(
                {
                    "variant": v,
                    "env": e,
                    "rise_mean_s": r["mean"],
                    "rise_ci_s": r["ci"],
                    "end_mean": d["mean"],
                    "end_ci": d["ci"],
                    "rise_bold": int(bool(r["bold"])),
                    "end_bold": int(bool(d["bold"])),
                    "n": int(r["n"]),
                    "rise_censored": int(r["n_censored"]),
                }
            )
    return pd.DataFrame(rows, columns=list(CSV_COLUMNS))


def render_csv(cells: pd.DataFrame, spec: TableSpec) -> str:
    """CSV in the layout of ``published-table1.csv`` (full precision), so ``compare`` can read it back."""
    return table_wide(cells, spec).to_csv(index=False)


def render_table(cells: pd.DataFrame, spec: TableSpec, fmt: str, bold: BoldRule = "ci") -> str:
    """Dispatch on ``fmt`` (one of ``FORMATS``)."""
    if fmt == "latex":
        return render_latex(cells, spec, bold)
    if fmt == "markdown":
        return render_markdown(cells, spec, bold)
    if fmt == "csv":
        return render_csv(cells, spec)
    raise AnalysisError(f"unknown table format {fmt!r}; valid: {', '.join(FORMATS)}")

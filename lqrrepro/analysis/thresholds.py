"""The rise thresholds, inferred from the published rises and checked on cells they were not fitted to.

The paper never states its rise thresholds (docs/fidelity.md: -1000, -400 and -10 are this project's
choices), yet every rise cell depends on them. The rise is re-read from the stored test returns, so the
threshold can be measured without a rerun. Per task:

Curves
    :func:`rise_curves`: each cell's mean rise time (and 95 % CI, n, censored runs) at every threshold
    of a grid, read with the task's own rise rule (:func:`lqrrepro.analysis.stats.rise_rule`, only the
    threshold replaced). The default grid (:func:`threshold_grid`) spans the task's data: from its lowest
    test return (below it every run rises at its third test) to the highest threshold at which some run
    still rises (above it every run is censored), plus the recipe's threshold. A run's rise changes only
    where the threshold crosses the lowest return of one of its windows of consecutive tests, so beside
    evenly spaced points the grid holds the quantiles of those window minima: where the rises change,
    the grid is dense. (Even spacing alone left one point between -400 and -179 on the cart-pole, whose
    lowest test return is near -73 000, and so a plateau and bootstrap of a single point.)

Fit (on the DQN cells)
    The inferred threshold minimises the root-mean-square log error of the task's DQN cells,
    ``rms(t) = sqrt(mean_i (ln rise_i(t) - ln paper_i)^2)`` over the DQN variants with a rise cell in
    both tables (rises floored at 1 s before the log). Log, because the published rises of one task
    span up to a factor of ten, and a ratio off by 20 % weighs the same on a 100 s and a 1 000 s cell.
    ``rms`` is piecewise constant in t; where several grid points share the minimum, the inferred
    threshold is the middle one and ``plateau`` their range. A run that never rises at t enters its
    cell's mean at the run length, a lower bound of its rise, as in Table 1; the check's tables mark
    such cells (a bound is compared as one, never judged consistent).

How sharply it is determined
    ``near``: the range of grid thresholds whose rms lies within :data:`NEAR` (0.05, i.e. about 5 % in the
    typical rise ratio) of the best; ``bootstrap``: the 2.5 and 97.5 % points of the inferred threshold
    over :data:`BOOTSTRAP` resamples of each cell's seeds with replacement (the published means held
    fixed; a fixed generator, so the numbers are reproducible).

Check (on the DDPG cells, held out)
    At the recipe's and at the inferred threshold, the DDPG rise cells against the published ones: how
    many are consistent (``compare``'s cell rule, :func:`lqrrepro.analysis.compare.compare_cells`) and
    their rms log error. A threshold that fits DQN only by chance has no reason to improve DDPG.

All pure; nothing here changes a default threshold.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd

from lqrrepro.analysis.compare import compare_cells
from lqrrepro.analysis.stats import AnalysisError, family, mean_ci, rise_time
from lqrrepro.analysis.table import TableSpec

FIT_FAMILY = "DQN"
"the cells the threshold is fitted to"
CHECK_FAMILY = "DDPG"
"the cells it is checked on (held out)"
NEAR = 0.05
"a threshold is near the best when its rms log error is within this of the best one's"
BOOTSTRAP = 1000
"resamples of the seeds for the bootstrap interval"
GRID_POINTS = 201
"thresholds in the default grid (before the recipe's own is added)"
RISE_FLOOR_S = 1.0
"rises are floored at this before the log (a rise at learning time 0 would be -inf)"

CURVE_COLUMNS = ("variant", "env", "threshold", "mean", "ci", "n", "n_censored", "run_length")


@dataclass(frozen=True)
class RunRises:
    """The rise time of each run of one task at each threshold of a grid."""

    env: str
    grid: np.ndarray
    "(G,) thresholds, ascending"
    variants: tuple[str, ...]
    "(R,) the variant of each run"
    rise: np.ndarray
    "(R, G) rise time of each run at each threshold (the run length where censored)"
    censored: np.ndarray
    "(R, G) bool"
    run_length: float = math.nan
    "the task's run length (s): where a censored rise lies, so that compare can read a cell as a bound"


def _runs(episodes: pd.DataFrame, env: str) -> list[tuple[str, pd.DataFrame]]:
    g = episodes[episodes["env"] == env]
    return [
        (str(r["variant"].iloc[0]), r.sort_values("test_index")) for _, r in g.groupby("run_id", sort=True)
    ]


def threshold_grid(
    episodes: pd.DataFrame, spec: TableSpec, env: str, points: int = GRID_POINTS
) -> np.ndarray:
    """The default grid of :func:`rise_curves` for ``env`` (module docstring), ascending."""
    rule = spec.rise_rules[env]
    lows, minima = [], []
    for _, r in _runs(episodes, env):
        ret = r["return"].to_numpy(float)
        if rule.full_episode_steps:
            ret = np.where(r["steps"].to_numpy() >= rule.full_episode_steps, ret, -np.inf)
        if ret.size >= rule.consecutive:
            minima.append(np.lib.stride_tricks.sliding_window_view(ret, rule.consecutive).min(axis=1))
        finite = ret[np.isfinite(ret)]
        if finite.size:
            lows.append(finite.min())
    grid = [rule.threshold]
    breaks = np.concatenate(minima) if minima else np.empty(0)
    breaks = breaks[np.isfinite(breaks)]
    if lows and breaks.size:
        lo, hi = min(lows), float(breaks.max())
        if hi > lo:  # a return must be strictly above: one step below each end, and below each break
            grid += list(np.linspace(np.nextafter(lo, -np.inf), np.nextafter(hi, -np.inf), points))
            at = np.quantile(breaks, np.linspace(0.0, 1.0, points), method="inverted_cdf")
            grid += list(np.nextafter(at, -np.inf))
    return np.unique(np.asarray(grid, dtype=float))


def run_rises(episodes: pd.DataFrame, spec: TableSpec, env: str, grid: Sequence[float]) -> RunRises:
    """Each run's rise time at each threshold of ``grid`` (the task's rise rule, threshold replaced)."""
    if env not in spec.rise_rules:
        raise AnalysisError(f"no rise rule for task {env!r}; the recipe has {', '.join(spec.envs)}")
    rule, length = spec.rise_rules[env], spec.run_lengths[env]
    thresholds = np.asarray(grid, dtype=float)
    runs = _runs(episodes, env)
    rise = np.empty((len(runs), thresholds.size))
    censored = np.empty((len(runs), thresholds.size), dtype=bool)
    for i, (_, r) in enumerate(runs):
        times, returns = r["learning_time"].to_numpy(float), r["return"].to_numpy(float)
        steps = r["steps"].to_numpy() if "steps" in r.columns else None
        for j, t in enumerate(thresholds):
            rt = rise_time(times, returns, float(t), length, rule.consecutive, at=rule.at, steps=steps,
                           full_episode_steps=rule.full_episode_steps)  # fmt: skip
            rise[i, j], censored[i, j] = rt.time, rt.censored
    return RunRises(env, thresholds, tuple(v for v, _ in runs), rise, censored, float(length))


def rise_curves(rises: RunRises) -> pd.DataFrame:
    """Per variant and threshold: mean rise, 95 % CI, n and censored runs (columns ``CURVE_COLUMNS``)."""
    rows: list[dict[str, object]] = []
    names = np.asarray(rises.variants)
    for v in dict.fromkeys(rises.variants):
        sel = names == v
        for j, t in enumerate(rises.grid):
            m = mean_ci(rises.rise[sel, j])
            rows.append({"variant": v, "env": rises.env, "threshold": float(t), "mean": m.mean, "ci": m.ci,
                         "n": m.n, "n_censored": int(rises.censored[sel, j].sum()),
                         "run_length": rises.run_length})  # fmt: skip
    return pd.DataFrame(rows, columns=list(CURVE_COLUMNS))


def _rms_log(ours: np.ndarray, paper: np.ndarray) -> np.ndarray:
    """rms over the last axis of ln(ours) - ln(paper), both floored at RISE_FLOOR_S."""
    d = np.log(np.maximum(ours, RISE_FLOOR_S)) - np.log(np.maximum(paper, RISE_FLOOR_S))
    return np.sqrt(np.mean(d**2, axis=-1))


@dataclass(frozen=True)
class Check:
    """The rise cells of one family at one threshold against the published ones."""

    threshold: float
    cells: pd.DataFrame
    "compare_cells' frame for the family's rise cells (ours, paper, consistent)"
    rms_log: float
    "rms log error of those cells (NaN without any)"

    @property
    def consistent(self) -> int:
        return int(self.cells["consistent"].fillna(False).astype(bool).sum())

    @property
    def judged(self) -> int:
        "the measured cells (a cell with censored runs is a bound, compared as one, never consistent)"
        return int(self.cells["consistent"].notna().sum())


@dataclass(frozen=True)
class ThresholdFit:
    """The inferred threshold of one task and its check (module docstring)."""

    env: str
    recipe_threshold: float
    fitted: tuple[str, ...]
    "the DQN variants with a rise cell in both tables (what the fit saw)"
    best: float
    "the inferred threshold (NaN when fewer than two DQN cells have data)"
    plateau: tuple[float, float]
    "the range of grid thresholds sharing the minimal rms"
    near: tuple[float, float]
    "the range of grid thresholds within NEAR of the minimal rms"
    bootstrap: tuple[float, float]
    "2.5 and 97.5 % points of the inferred threshold over seed resamples"
    rms: pd.DataFrame
    "threshold, rms (the fit's loss over the grid)"
    fit_recipe: Check
    fit_inferred: Check
    held_out_recipe: Check
    held_out_inferred: Check


def cells_at(curves: pd.DataFrame, threshold: float) -> pd.DataFrame:
    """The rise cells (compare's long frame) of ``curves`` at the grid threshold nearest ``threshold``."""
    grid = curves["threshold"].unique()
    t = grid[np.argmin(np.abs(grid - threshold))]
    c = curves[curves["threshold"] == t]
    return c.assign(metric="rise")[
        ["variant", "env", "metric", "mean", "ci", "n", "n_censored", "run_length"]
    ]


def check(curves: pd.DataFrame, published: pd.DataFrame, fam: str, threshold: float) -> Check:
    """``fam``'s rise cells of ``curves`` at ``threshold`` against ``published`` (compare's cell rule)."""
    ours = cells_at(curves, threshold)
    ours = ours[ours["variant"].map(family) == fam]
    paper = published[published["metric"] == "rise"]
    cells = compare_cells(ours, paper)
    rms = (
        float(_rms_log(cells["mean"].to_numpy(), cells["paper_mean"].to_numpy())) if len(cells) else math.nan
    )
    return Check(float(threshold), cells, rms)


def fit_threshold(
    rises: RunRises,
    published: pd.DataFrame,
    recipe_threshold: float,
    *,
    resamples: int = BOOTSTRAP,
    seed: int = 0,
) -> ThresholdFit:
    """Infer the task's threshold from its DQN cells and check it on its DDPG cells (module docstring).

    ``published`` is ``stats.published_cells`` (long); ``rises`` from :func:`run_rises` on a grid that
    contains ``recipe_threshold``.
    """
    env, grid = rises.env, rises.grid
    curves = rise_curves(rises)
    paper = published[(published["env"] == env) & (published["metric"] == "rise")].set_index("variant")[
        "mean"
    ]
    names = np.asarray(rises.variants)
    fitted = tuple(v for v in dict.fromkeys(rises.variants) if family(v) == FIT_FAMILY and v in paper.index)
    target = np.array([paper[v] for v in fitted], dtype=float)

    def loss(rise: np.ndarray, groups: Sequence[np.ndarray]) -> np.ndarray:
        """(G,) rms log error of the fitted cells, each cell the mean over ``groups[k]``'s runs."""
        means = np.stack([rise[g].mean(axis=0) for g in groups], axis=-1)  # (G, cells)
        return _rms_log(means, target)

    def best_of(rms: np.ndarray) -> tuple[float, float, float]:
        at = np.flatnonzero(rms <= rms.min() + 1e-12)
        return float(grid[at[len(at) // 2]]), float(grid[at[0]]), float(grid[at[-1]])

    nan2 = (math.nan, math.nan)
    if len(fitted) < 2:
        rms = np.full(grid.shape, np.nan)
        best, plateau, near, boot = math.nan, nan2, nan2, nan2
    else:
        groups = [np.flatnonzero(names == v) for v in fitted]
        rms = loss(rises.rise, groups)
        best, lo, hi = best_of(rms)
        plateau = (lo, hi)
        close = grid[rms <= rms.min() + NEAR]
        near = (float(close.min()), float(close.max()))
        rng = np.random.default_rng(seed)
        picks = []
        for _ in range(resamples):
            resampled = [rng.choice(g, size=g.size, replace=True) for g in groups]
            picks.append(best_of(loss(rises.rise, resampled))[0])
        boot = (float(np.percentile(picks, 2.5)), float(np.percentile(picks, 97.5)))
    inferred = best if best == best else recipe_threshold
    return ThresholdFit(
        env=env, recipe_threshold=float(recipe_threshold), fitted=fitted, best=best, plateau=plateau,
        near=near, bootstrap=boot, rms=pd.DataFrame({"threshold": grid, "rms": rms}),
        fit_recipe=check(curves, published, FIT_FAMILY, recipe_threshold),
        fit_inferred=check(curves, published, FIT_FAMILY, inferred),
        held_out_recipe=check(curves, published, CHECK_FAMILY, recipe_threshold),
        held_out_inferred=check(curves, published, CHECK_FAMILY, inferred),
    )  # fmt: skip


def threshold_study(
    episodes: pd.DataFrame, spec: TableSpec, published: pd.DataFrame, *, resamples: int = BOOTSTRAP
) -> dict[str, tuple[ThresholdFit, pd.DataFrame]]:
    """Per task of ``spec`` with runs in ``episodes``: its fit and its rise curves (grid of
    :func:`threshold_grid`)."""
    out: dict[str, tuple[ThresholdFit, pd.DataFrame]] = {}
    for env in spec.envs:
        if not (episodes["env"] == env).any():
            continue
        rises = run_rises(episodes, spec, env, threshold_grid(episodes, spec, env))
        fit = fit_threshold(rises, published, spec.thresholds[env], resamples=resamples)
        out[env] = (fit, rise_curves(rises))
    return out

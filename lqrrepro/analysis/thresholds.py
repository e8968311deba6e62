"""The rise thresholds, inferred from the published rises and checked on cells they were not fitted to.

The paper never states its rise thresholds (docs/fidelity.md: -1000, -400 and -10 are this project's
choices), yet every rise cell depends on them. The rise is re-read from the stored test returns, so the
threshold can be measured without a rerun. Per task:

Curves
    :func:`rise_curves`: each cell's mean rise time (and 95 % CI, n, censored runs) at every threshold
    of a grid, read with the task's own rise rule (:func:`lqrrepro.analysis.stats.rise_rule`, only the
    threshold replaced). A run's rise changes only where the threshold crosses the lowest return of one
    of its windows of consecutive tests (:func:`lqrrepro.analysis.stats.window_minima`), so the curves are
    steps, constant from one such break up to the next. The default grid (:func:`threshold_grid`) holds
    every break of the task's runs: each grid point stands for the stretch from it up to the next point,
    and so every value the curves take is on the grid, once per stretch. It spans the task's data: from
    one step below its lowest break (below it every run rises at its third test) to the highest threshold
    at which some run still rises (above it every run is censored), plus the recipe's threshold. (An evenly
    spaced grid, used before, left one point between -400 and -179 on the cart-pole, whose lowest test
    return is near -73 000.)

Fit (on the DQN cells)
    The inferred threshold minimises the root-mean-square log error of the task's DQN cells,
    ``rms(t) = sqrt(mean_i (ln rise_i(t) - ln paper_i)^2)`` over the DQN variants with a rise cell in
    both tables (rises floored at 1 s before the log). Log, because the published rises of one task
    span up to a factor of ten, and a ratio off by 20 % weighs the same on a 100 s and a 1 000 s cell.
    ``rms`` is piecewise constant in t: on the default grid each point's rms holds over its stretch. The
    ``plateau`` is the widest stretch of neighbouring points sharing the minimal rms, from its first point
    up to the next point after it, and the inferred threshold is its middle. A run that never rises at t
    enters its cell's mean at the run length, a lower bound of its rise, as in Table 1; the check's tables
    mark such cells (a bound is compared as one, never judged consistent).

How sharply it is determined
    ``near``: the stretches of thresholds whose rms lies within :data:`NEAR` (0.05, i.e. about 5 % in the
    typical rise ratio) of the best, as intervals (they need not join); ``bootstrap``: the 2.5 and 97.5 %
    points of the inferred threshold over :data:`BOOTSTRAP` resamples of each cell's seeds with
    replacement (the published means held fixed; a fixed generator, so the numbers are reproducible).

Check (on the DDPG cells, held out)
    At the recipe's and at the inferred threshold, the DDPG rise cells against the published ones: how
    many are consistent (``compare``'s cell rule, :func:`lqrrepro.analysis.compare.compare_cells`) and
    their rms log error. A threshold that fits DQN only by chance has no reason to improve DDPG.

Readings (:func:`reading_study`)
    The paper defines the rise as "the first time the agent passes a system-defined cumulative episode
    reward consistently (3 times in a row)", and its Figure 3, a 10-episode moving average, draws "the
    point at which the rise time is measured" as a line. So the same fit and check run under three
    readings of the rise (:data:`RISE_READINGS`): the recipe's (the third of the 3 raw test returns),
    the first of the 3, and the recipe's rule on each run's moving average (Figure 3's curve). A reading
    the paper used should fit the DQN cells and the held-out DDPG cells at one threshold.

All pure; nothing here changes a default threshold or the recipe's reading.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
import pandas as pd

from lqrrepro.analysis.compare import compare_cells
from lqrrepro.analysis.stats import (
    AnalysisError,
    family,
    mean_ci,
    moving_average,
    rise_times,
    window_minima,
)
from lqrrepro.analysis.table import TableSpec

FIT_FAMILY = "DQN"
"the cells the threshold is fitted to"
CHECK_FAMILY = "DDPG"
"the cells it is checked on (held out)"
NEAR = 0.05
"a threshold is near the best when its rms log error is within this of the best one's"
BOOTSTRAP = 1000
"resamples of the seeds for the bootstrap interval"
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


def threshold_grid(episodes: pd.DataFrame, spec: TableSpec, env: str) -> np.ndarray:
    """The default grid of :func:`rise_curves` for ``env`` (module docstring), ascending: every break of
    the task's runs' rises, i.e. each finite value the running maximum of a run's window minima takes
    (a run rises at the first window whose minimum is above the threshold), with one step below the
    lowest (below it every run rises at its first counting window) and one step below the highest (where
    some run still rises) in place of it, and the recipe's threshold."""
    rule = spec.rise_rules[env]
    breaks = []
    for _, r in _runs(episodes, env):
        steps = r["steps"].to_numpy() if rule.full_episode_steps else None
        w = window_minima(r["return"].to_numpy(float), rule.consecutive, steps=steps,
                          full_episode_steps=rule.full_episode_steps)  # fmt: skip
        breaks.append(np.maximum.accumulate(w) if w.size else w)
    grid = [rule.threshold]
    b = np.concatenate(breaks) if breaks else np.empty(0)
    b = np.unique(b[np.isfinite(b)])
    if b.size:
        # a return must be strictly above: at a break its window no longer counts, one step below it does
        grid += [np.nextafter(b[0], -np.inf), *b[1:-1], np.nextafter(b[-1], -np.inf)]
        if b.size > 1:
            grid.append(b[0])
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
        rise[i], censored[i] = rise_times(
            r["learning_time"].to_numpy(float), r["return"].to_numpy(float), thresholds, length,
            rule.consecutive, at=rule.at, steps=r["steps"].to_numpy() if "steps" in r.columns else None,
            full_episode_steps=rule.full_episode_steps,
        )  # fmt: skip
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
    "the widest stretch of neighbouring grid points sharing the minimal rms: its first point, the next after"
    near: tuple[tuple[float, float], ...]
    "the stretches of grid points within NEAR of the minimal rms, each as (first point, the next after)"
    bootstrap: tuple[float, float]
    "2.5 and 97.5 % points of the inferred threshold over seed resamples"
    rms: pd.DataFrame
    "threshold, rms (the fit's loss over the grid)"
    fit_recipe: Check
    fit_inferred: Check
    held_out_recipe: Check
    held_out_inferred: Check


def stretches(grid: np.ndarray, keep: np.ndarray) -> list[tuple[float, float]]:
    """The runs of neighbouring ``grid`` points (ascending) where ``keep`` holds, each as (its first point,
    the grid point after its last): the stretch its values hold over. After the grid's last point the
    stretch ends one step above it.

    >>> stretches(np.array([0.0, 1.0, 2.0, 3.0]), np.array([True, True, False, True]))
    [(0.0, 2.0), (3.0, 3.0000000000000004)]
    """
    ends = np.append(grid[1:], np.nextafter(grid[-1], np.inf)) if grid.size else grid
    out, i = [], 0
    while i < grid.size:
        if not keep[i]:
            i += 1
            continue
        j = i
        while j + 1 < grid.size and keep[j + 1]:
            j += 1
        out.append((float(grid[i]), float(ends[j])))
        i = j + 1
    return out


def cells_at(curves: pd.DataFrame, threshold: float) -> pd.DataFrame:
    """The rise cells (compare's long frame) of ``curves`` at ``threshold``: at the grid point whose
    stretch holds it (the highest point at or below it; the lowest point below the grid)."""
    grid = np.sort(curves["threshold"].unique())
    t = grid[max(0, int(np.searchsorted(grid, threshold, side="right")) - 1)]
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
        """The middle of the widest stretch at the minimal rms (the lowest of equally wide ones), and its
        ends."""
        lo, hi = max(stretches(grid, rms <= rms.min() + 1e-12), key=lambda se: (se[1] - se[0], -se[0]))
        return 0.5 * (lo + hi), lo, hi

    nan2 = (math.nan, math.nan)
    near: tuple[tuple[float, float], ...] = ()
    if len(fitted) < 2:
        rms = np.full(grid.shape, np.nan)
        best, plateau, boot = math.nan, nan2, nan2
    else:
        groups = [np.flatnonzero(names == v) for v in fitted]
        rms = loss(rises.rise, groups)
        best, lo, hi = best_of(rms)
        plateau = (lo, hi)
        near = tuple(stretches(grid, rms <= rms.min() + NEAR))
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


RISE_READINGS: dict[str, str] = {
    "recipe": "the recipe's: the third of the first 3 raw test returns in a row over the threshold",
    "first": "the first of those 3 (`--rise-at first`)",
    "smoothed": "the recipe's rule on each run's 10-test moving average (Figure 3's curve)",
}
"the readings of the rise that :func:`reading_study` fits and checks, and what each reads"


def read_as(episodes: pd.DataFrame, spec: TableSpec, reading: str) -> tuple[pd.DataFrame, TableSpec]:
    """``episodes`` and ``spec`` such that the task's rise rule reads the rise as ``reading``.

    "smoothed" replaces each run's returns, in test order, by their trailing moving average (the
    flyer's full-length condition still applies to each raw episode)."""
    if reading not in RISE_READINGS:
        raise AnalysisError(f"unknown rise reading {reading!r}; valid: {', '.join(RISE_READINGS)}")
    if reading == "first":
        rules = {e: r._replace(at="first") for e, r in spec.rise_rules.items()}
        return episodes, replace(spec, rise_rules=rules)
    if reading == "smoothed":
        eps = episodes.sort_values(["run_id", "test_index"]).copy()
        eps["return"] = eps.groupby("run_id", sort=False)["return"].transform(
            lambda r: moving_average(r.to_numpy(float))
        )
        return eps, spec
    return episodes, spec


def reading_study(
    episodes: pd.DataFrame,
    spec: TableSpec,
    published: pd.DataFrame,
    *,
    readings: Sequence[str] = tuple(RISE_READINGS),
    resamples: int = BOOTSTRAP,
) -> dict[str, dict[str, ThresholdFit]]:
    """Per task with runs, per reading (of :data:`RISE_READINGS`): the threshold fit and its held-out
    check (:func:`threshold_study`) with the rise read that way."""
    out: dict[str, dict[str, ThresholdFit]] = {}
    for reading in readings:
        eps, read_spec = read_as(episodes, spec, reading)
        for env, (fit, _curves) in threshold_study(eps, read_spec, published, resamples=resamples).items():
            out.setdefault(env, {})[reading] = fit
    return out

"""The statistics of Table 1: rise time, end performance, mean +- 95 % CI over seeds, and the bold rule.

Everything here is a pure function over numpy arrays or pandas frames; nothing reads the database.
The paper defines the two metrics in one sentence (section 4: "the first time the agent passes a
system-defined cumulative episode reward consistently (3 times in a row)", "the mean of the cumulative
episode reward over the last 10% of the episodes of each run"); what it leaves open is settled as follows,
and the rise-time choices are rows of docs/fidelity.md ("Recipe-wide"):

Rise time of a run
    The learning time at which ``consecutive = 3`` consecutive test episodes have returns that all
    *strictly* exceed the task's threshold (a return equal to the threshold does not count): by default
    the *third* of them (``rise_at = "last"``, when "consistently, 3 times in a row" is established),
    or the first (``"first"``). Where the task's protocol sets ``rise_requires_full_episode`` (the flyer),
    an episode that ended early (by leaving the area) never counts, whatever its return: crashing out is
    cheap there (docs/fidelity.md, "the flyer's rise rule"). A run that never rises is *censored*: its
    rise time is its run length (the learning time the run was given), and it is flagged, so that a cell
    mean containing censored runs is a lower bound and the table can say so. :class:`RiseRule` holds
    these settings; :func:`rise_rule` reads them from a recipe, the one place every command gets them.

End performance of a run
    The mean return over the last 10 % of its test episodes. When the count is not a multiple of 10 the
    number of episodes used is ``ceil(0.1 * count)`` (at least one): 91 test episodes use the last 10,
    95 use the last 10, 9 use the last 1. Rounding up never averages over fewer than 10 % of them.

Cell value
    Mean and 95 % confidence half-width over the seeds of one (variant, env), Student t with n - 1
    degrees of freedom: ``t.ppf(0.975, n - 1) * s / sqrt(n)``, with ``s`` the sample standard deviation
    (``ddof = 1``). With one seed the half-width is NaN (undefined).

Bold
    Within each algorithm family (the DQN rows, the DDPG rows) and each (env, metric): the row with the best
    mean (lowest rise time, highest end performance) and every row whose mean lies inside the best row's
    95 % confidence interval, ``|mean - best_mean| <= best_ci`` (rule ``"ci"``, the paper's). The
    alternative rule ``"welch"`` bolds the best row and every row whose two-sided Welch t-test against it
    gives p >= 0.05. Bold is decided on unrounded values.
"""

from __future__ import annotations

import math
import typing
from collections.abc import Mapping
from typing import TYPE_CHECKING, Literal, NamedTuple

import numpy as np
import pandas as pd
from scipy import stats as sps

from lqrrepro.errors import LqrreproError
from lqrrepro.learn.variants import VARIANTS
from lqrrepro.recipe import PAPER_TASKS

if TYPE_CHECKING:
    from lqrrepro.recipe import Recipe

PAPER_VARIANTS: tuple[str, ...] = tuple(VARIANTS)
"the twelve variants in the order of the paper's Table 1 (the variant registry's order)"

PAPER_ENVS: tuple[str, ...] = PAPER_TASKS
"the paper's tasks in the order of its Table 1 columns (a registered plug-in task comes after them)"

METRICS: tuple[str, ...] = ("rise", "end")
"rise: rise time in learning seconds (lower is better); end: end performance (higher is better)"


class MetricTitle(NamedTuple):
    """What the outputs call a metric, written once for table, compare and sensitivity."""

    name: str
    "in sentences and row labels (compare's cells and ranks): ``rise time``"
    heading: str
    "as a column heading in the narrow tables (Table 1, compare's and sensitivity's): ``rise (s)``"


METRIC_TITLES: dict[str, MetricTitle] = {
    "rise": MetricTitle(name="rise time", heading="rise (s)"),
    "end": MetricTitle(name="end performance", heading="end perf"),
}
"metric -> its :class:`MetricTitle`"

CONFIDENCE = 0.95
END_FRACTION = 0.1
CONSECUTIVE = 3

BoldRule = Literal["ci", "welch"]


class AnalysisError(LqrreproError):
    """The data cannot give the statistic asked for (missing runs, too few seeds, bad columns)."""


def variant_order(variant: str) -> tuple[int, str]:
    """Sort key of a variant name: Table 1's row order, any other after them by name."""
    return (_VARIANT_ROW.get(variant, len(_VARIANT_ROW)), variant)


_VARIANT_ROW = {v: i for i, v in enumerate(PAPER_VARIANTS)}


def family(variant: str) -> str:
    """The algorithm family of a variant name: ``"DQN-LQR-IA"`` -> ``"DQN"``."""
    return variant.split("-", 1)[0]


def higher_is_better(metric: str) -> bool:
    """End performance is a return (higher is better); rise time is a time (lower is better)."""
    if metric not in METRICS:
        raise AnalysisError(f"unknown metric {metric!r}; valid: {', '.join(METRICS)}")
    return metric == "end"


# --------------------------------------------------------------------------------------------
# Per run.
# --------------------------------------------------------------------------------------------


RiseAt = Literal["first", "last"]
RISE_AT: tuple[str, ...] = ("first", "last")
"which of the consecutive test episodes above the threshold dates the rise"


class RiseTime(NamedTuple):
    time: float
    "learning time (s) of the first or last of the consecutive episodes above, or the run length"
    censored: bool
    "True when the run never rose (time is then the run length, a lower bound)"


class RiseRule(NamedTuple):
    """How a task's rise time is read from its test episodes."""

    threshold: float
    "a return must be strictly greater than this to count"
    at: RiseAt = "last"
    "date the rise at the first or the last of the consecutive episodes"
    full_episode_steps: int = 0
    "when > 0, an episode counts only if it ran this many steps (the flyer: 400)"
    consecutive: int = CONSECUTIVE

    def rise(
        self,
        learning_time: np.ndarray,
        returns: np.ndarray,
        run_length: float,
        steps: np.ndarray | None = None,
    ) -> RiseTime:
        """The rise time of one run under this rule (see :func:`rise_time`)."""
        return rise_time(
            learning_time, returns, self.threshold, run_length, self.consecutive, at=self.at, steps=steps,
            full_episode_steps=self.full_episode_steps,
        )  # fmt: skip


def rise_rule(recipe: Recipe, env: str, *, at: str | None = None, threshold: float | None = None) -> RiseRule:
    """The rise rule of ``env`` in ``recipe`` (its protocol), with analysis-only overrides.

    ``at`` and ``threshold`` replace the recipe's ``protocol.rise_at`` and the task's threshold without
    touching the runs (``table --rise-at first --threshold flyer=-7``).
    """
    if at is not None and at not in RISE_AT:
        raise AnalysisError(f"unknown --rise-at {at!r}; valid: {', '.join(RISE_AT)}")
    task = recipe.task(env)
    p = task.protocol
    return RiseRule(
        threshold=float(p.threshold if threshold is None else threshold),
        at=typing.cast(RiseAt, at or recipe.protocol.rise_at),
        full_episode_steps=task.steps_per_episode if p.rise_requires_full_episode else 0,
    )


def rise_time(
    learning_time: np.ndarray,
    returns: np.ndarray,
    threshold: float,
    run_length: float,
    consecutive: int = CONSECUTIVE,
    *,
    at: str = "last",
    steps: np.ndarray | None = None,
    full_episode_steps: int = 0,
) -> RiseTime:
    """Rise time of one run from its test episodes, in test order.

    Parameters
    ----------
    learning_time : (T,) array_like
        learning time (s) at each test episode, in test order
    returns : (T,) array_like
        the test returns, same order
    threshold : float
        a return must be strictly greater than this to count
    run_length : float
        the rise time reported for a run that never rises (censored)
    consecutive : int
        how many test episodes in a row must exceed the threshold
    at : "first" or "last"
        the rise is the learning time of the first or of the last of those episodes
    steps : (T,) array_like, optional
        each test episode's length in steps; needed when ``full_episode_steps`` > 0
    full_episode_steps : int
        when > 0, an episode shorter than this never counts, whatever its return

    >>> rise_time([0, 10, 20, 30, 40], [-5, 1, 2, -1, 3], 0.0, 50.0)
    RiseTime(time=50.0, censored=True)
    >>> rise_time([0, 10, 20, 30], [1, 1, 1, 1], 0.0, 50.0)
    RiseTime(time=20.0, censored=False)
    >>> rise_time([0, 10, 20, 30], [1, 1, 1, 1], 0.0, 50.0, at="first")
    RiseTime(time=0.0, censored=False)
    >>> rise_time([0, 10, 20, 30], [1, 1, 1, 1], 0.0, 50.0, steps=[400, 9, 400, 400], full_episode_steps=400)
    RiseTime(time=50.0, censored=True)
    """
    times, censored = rise_times(
        learning_time, returns, [threshold], run_length, consecutive, at=at, steps=steps,
        full_episode_steps=full_episode_steps,
    )  # fmt: skip
    return RiseTime(float(times[0]), bool(censored[0]))


def window_minima(
    returns: np.ndarray,
    consecutive: int = CONSECUTIVE,
    *,
    steps: np.ndarray | None = None,
    full_episode_steps: int = 0,
) -> np.ndarray:
    """(T - consecutive + 1,) the lowest return of each window of ``consecutive`` test episodes in a row,
    -inf where the window holds an episode shorter than ``full_episode_steps`` (when > 0) or a NaN return:
    a window counts towards a rise at threshold t exactly when its minimum is above t. Empty for fewer
    than ``consecutive`` episodes.

    >>> window_minima([-5, 1, 2, -1, 3], 2).tolist()
    [-5.0, 1.0, -1.0, -1.0]
    """
    r = np.asarray(returns, dtype=float)
    if r.ndim != 1:
        raise AnalysisError(f"returns must be 1-d, found shape {r.shape}")
    if consecutive < 1:
        raise AnalysisError(f"consecutive must be >= 1, found {consecutive}")
    if full_episode_steps > 0:
        if steps is None:
            raise AnalysisError("a full-episode rise rule needs each test episode's steps")
        lengths = np.asarray(steps)
        if lengths.shape != r.shape:
            raise AnalysisError(f"steps must match returns, found {lengths.shape} and {r.shape}")
        r = np.where(lengths >= full_episode_steps, r, -np.inf)
    if r.size < consecutive:
        return np.empty(0)
    w = np.lib.stride_tricks.sliding_window_view(r, consecutive).min(axis=1)
    return np.where(np.isnan(w), -np.inf, w)


def rise_times(
    learning_time: np.ndarray,
    returns: np.ndarray,
    thresholds: np.ndarray,
    run_length: float,
    consecutive: int = CONSECUTIVE,
    *,
    at: str = "last",
    steps: np.ndarray | None = None,
    full_episode_steps: int = 0,
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`rise_time` of one run at each of ``thresholds`` (G,) at once: ``(times (G,), censored (G,))``.

    The rise at t is dated by the first window of :func:`window_minima` above t, which is the first
    index where their running maximum exceeds t: one search per threshold.

    >>> rise_times([0, 10, 20, 30, 40], [-5, 1, 2, -1, 3], [-6.0, 0.0, 5.0], 50.0, 2)
    (array([10., 20., 50.]), array([False, False,  True]))
    """
    times = np.asarray(learning_time, dtype=float)
    r = np.asarray(returns, dtype=float)
    if times.shape != r.shape or times.ndim != 1:
        raise AnalysisError(
            f"learning_time and returns must be 1-d of equal length, found {times.shape} and {r.shape}"
        )
    if at not in RISE_AT:
        raise AnalysisError(f"unknown rise_at {at!r}; valid: {', '.join(RISE_AT)}")
    w = window_minima(r, consecutive, steps=steps, full_episode_steps=full_episode_steps)
    t = np.asarray(thresholds, dtype=float)
    if w.size == 0:
        return np.full(t.shape, float(run_length)), np.ones(t.shape, dtype=bool)
    first = np.searchsorted(np.maximum.accumulate(w), t, side="right")  # first window above each t
    censored = first >= w.size
    at_test = np.minimum(first, w.size - 1) + (consecutive - 1 if at == "last" else 0)
    return np.where(censored, float(run_length), times[at_test]), censored


MOVING_AVERAGE = 10
"test episodes in the moving-average window of the learning curves (the paper's Figure 3)"


def moving_average(values: np.ndarray, window: int = MOVING_AVERAGE) -> np.ndarray:
    """Trailing mean over the last ``window`` values (fewer at the start).

    >>> moving_average(np.array([0.0, 2.0, 4.0, 6.0]), 2).tolist()
    [0.0, 1.0, 3.0, 5.0]
    """
    v = np.asarray(values, dtype=float)
    if window < 1:
        raise AnalysisError(f"moving-average window must be >= 1, found {window}")
    c = np.cumsum(np.insert(v, 0, 0.0))
    i = np.arange(1, v.size + 1)
    lo = np.maximum(0, i - window)
    return (c[i] - c[lo]) / (i - lo)


def end_count(n_tests: int, fraction: float = END_FRACTION) -> int:
    """How many of ``n_tests`` test episodes make up "the last 10 %": ``ceil(fraction * n)``, at least 1.

    >>> [end_count(n) for n in (1, 9, 10, 11, 91, 100)]
    [1, 1, 1, 2, 10, 10]
    """
    if n_tests < 1:
        raise AnalysisError("end performance needs at least one test episode, found none")
    # round() first so that 0.1 * 100 = 10.000000000000002 does not become 11
    return max(1, math.ceil(round(fraction * n_tests, 9)))


def end_performance(returns: np.ndarray, fraction: float = END_FRACTION, last: int | None = None) -> float:
    """Mean of the last ``end_count(len(returns))`` test returns (in test order), or of the last ``last``
    of them when given (all of them if there are fewer: a study's own reading, not Table 1's).

    >>> end_performance([0.0] * 9 + [1.0, 2.0])  # 11 episodes: the last 2
    1.5
    >>> end_performance([0.0] * 9 + [1.0, 2.0], last=3)
    1.0
    """
    r = np.asarray(returns, dtype=float)
    return float(r[-(end_count(r.size, fraction) if last is None else last) :].mean())


def lag1_autocorrelation(values: np.ndarray) -> float:
    """Pearson's r of consecutive values, x[t] against x[t + 1]: near 0 when each value is a fresh draw
    (a greedy test that fails once and not again), near 1 when they drift slowly (a policy that fails for
    a stretch of tests). NaN with fewer than 3 values or with no variation on either side.

    >>> lag1_autocorrelation(np.array([0.0, 1.0, 2.0, 3.0, 4.0]))
    1.0
    >>> lag1_autocorrelation(np.array([0.0, 1.0, 0.0, 1.0, 0.0]))
    -1.0
    """
    x = np.asarray(values, dtype=float)
    if x.size < 3:
        return math.nan
    a, b = x[:-1], x[1:]
    if np.ptp(a) == 0.0 or np.ptp(b) == 0.0:
        return math.nan
    return float(np.corrcoef(a, b)[0, 1])


# --------------------------------------------------------------------------------------------
# Over seeds.
# --------------------------------------------------------------------------------------------


class MeanCi(NamedTuple):
    mean: float
    ci: float
    "95 % Student-t half-width (NaN for n < 2)"
    n: int


def t_quantile(n: int, confidence: float = CONFIDENCE) -> float:
    """The two-sided Student-t quantile for a ``confidence`` interval of a mean of ``n`` values."""
    if n < 2:
        return math.nan
    return float(sps.t.ppf(0.5 + confidence / 2, n - 1))


def t_half_width(sd: float, n: int, confidence: float = CONFIDENCE) -> float:
    """The Student-t half-width ``t_{n-1} * sd / sqrt(n)`` of the mean of ``n`` values whose sample
    standard deviation (ddof 1) is ``sd``; NaN for ``n < 2`` (undefined). Every interval here is this."""
    if n < 2:
        return math.nan
    return t_quantile(n, confidence) * sd / math.sqrt(n)


def sd_from_half_width(ci: float, n: int, confidence: float = CONFIDENCE) -> float:
    """The sample standard deviation whose :func:`t_half_width` over ``n`` values is ``ci`` (how a
    published mean +- CI gives its seeds' spread); NaN for ``n < 2``."""
    if n < 2:
        return math.nan
    return ci * math.sqrt(n) / t_quantile(n, confidence)


def wider_spread_p(sd: float, n: int, sd_ref: float, n_ref: int) -> float:
    """One-sided F test: the p-value that ``n`` values of sample SD ``sd`` come from a distribution no
    wider than the one ``n_ref`` values of SD ``sd_ref`` came from (variance ratio, ``(n - 1, n_ref - 1)``
    degrees of freedom). NaN where undefined (fewer than 2 values, or ``sd_ref`` 0)."""
    if n < 2 or n_ref < 2 or not sd_ref > 0 or math.isnan(sd):
        return math.nan
    return float(sps.f.sf((sd / sd_ref) ** 2, n - 1, n_ref - 1))


def mean_ci(values: np.ndarray, confidence: float = CONFIDENCE) -> MeanCi:
    """Mean and Student-t half-width ``t_{n-1} * s / sqrt(n)`` (``s`` with ddof 1) of ``values``."""
    v = np.asarray(values, dtype=float)
    n = int(v.size)
    if n == 0:
        return MeanCi(math.nan, math.nan, 0)
    mean = float(v.mean())
    if n < 2:
        return MeanCi(mean, math.nan, n)
    return MeanCi(mean, t_half_width(float(v.std(ddof=1)), n, confidence), n)


class ColumnMeanCi(NamedTuple):
    mean: np.ndarray
    "(T,) mean of each column over its values (0 where it has none)"
    ci: np.ndarray
    "(T,) Student-t half-width (NaN where a column has fewer than 2 values)"
    n: np.ndarray
    "(T,) int: values in each column"


def column_mean_ci(values: np.ndarray, confidence: float = CONFIDENCE) -> ColumnMeanCi:
    """:func:`mean_ci` of each column of ``values`` (K, T) at once, NaN marking a missing value: the
    learning curves' band, where seeds (rows) cover different stretches of the time grid (columns)."""
    missing = np.isnan(values)
    n = np.sum(~missing, axis=0)
    mean = np.where(missing, 0.0, values).sum(axis=0) / np.maximum(n, 1)
    dev2 = np.where(missing, 0.0, (values - mean) ** 2).sum(axis=0)
    sd = np.sqrt(dev2 / np.maximum(n - 1, 1))
    ci = np.array([t_half_width(float(s), int(k), confidence) for s, k in zip(sd, n, strict=True)])
    return ColumnMeanCi(mean, ci, n)


def welch_p(mean1: float, ci1: float, n1: int, mean2: float, ci2: float, n2: int) -> float:
    """Two-sided Welch t-test p-value from summary statistics (mean, 95 % half-width, n) of two cells.

    The standard deviations are recovered from the half-widths (:func:`sd_from_half_width`), so this is
    exactly ``scipy.stats.ttest_ind(a, b, equal_var=False)`` on the raw values, and it works on a
    published table that only gives mean +- CI. Two zero-variance cells give p = 1 when their means are
    equal and p = 0 otherwise; a cell with n < 2 gives NaN.
    """
    if n1 < 2 or n2 < 2 or any(map(math.isnan, (mean1, ci1, mean2, ci2))):
        return math.nan
    s1, s2 = sd_from_half_width(ci1, n1), sd_from_half_width(ci2, n2)
    if s1 == 0 and s2 == 0:
        return 1.0 if mean1 == mean2 else 0.0
    res = sps.ttest_ind_from_stats(mean1, s1, n1, mean2, s2, n2, equal_var=False)
    return float(res.pvalue)


def holm_adjusted(p: np.ndarray) -> np.ndarray:
    """Holm-Bonferroni adjusted p-values of a family of tests (NaN entries are not in the family).

    The k-th smallest of m p-values is multiplied by m - k + 1, then made non-decreasing in that order
    and capped at 1; a test is rejected at level alpha when its adjusted p is at most alpha, which holds
    the chance of any false rejection in the family at alpha.

    >>> holm_adjusted(np.array([0.01, 0.04, np.nan, 0.03])).round(3).tolist()
    [0.03, 0.06, nan, 0.06]
    """
    p = np.asarray(p, dtype=float)
    out = np.full(p.shape, np.nan)
    inside = np.flatnonzero(~np.isnan(p))
    order = inside[np.argsort(p[inside], kind="stable")]
    m = order.size
    scaled = p[order] * (m - np.arange(m))
    out[order] = np.minimum(np.maximum.accumulate(scaled), 1.0)
    return out


PERMUTATION_EXACT_LIMIT = 200_000
"two samples with at most this many ways to split the pooled runs get an exact permutation p-value"
PERMUTATION_RESAMPLES = 20_000
"random relabellings above that limit (a fixed generator, so the p-value is reproducible)"


def rank_permutation_p(x: np.ndarray, y: np.ndarray, *, seed: int = 0) -> float:
    """Two-sided p-value that samples ``x`` and ``y`` (one value per run) come from one distribution.

    The Wilcoxon-Mann-Whitney rank-sum statistic (midranks for ties) with its permutation distribution:
    under the null every split of the pooled runs into groups of len(x) and len(y) is equally likely, so
    p is the share of splits whose rank sum lies at least as far from its mean as the observed one. Exact
    (every split enumerated) up to :data:`PERMUTATION_EXACT_LIMIT` splits (10 + 10 seeds: 184 756),
    Monte Carlo with :data:`PERMUTATION_RESAMPLES` relabellings beyond (``(k + 1) / (R + 1)``).

    Why this test: a rank statistic assumes no shape (end performances of a cell are often bimodal, some
    seeds never learn), the permutation null gives the exact level at 10 seeds with ties, where the
    normal approximation of ``mannwhitneyu`` is rough, and a censored rise time can be ranked exactly
    (:func:`censored_rise_values`). NaN with fewer than 2 runs on a side; 1.0 when all values tie.
    """
    x, y = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
    n1, n2 = len(x), len(y)
    if n1 < 2 or n2 < 2:
        return math.nan
    ranks = sps.rankdata(np.concatenate([x, y]))  # midranks
    n = n1 + n2
    center = n1 * (n + 1) / 2.0
    observed = abs(ranks[:n1].sum() - center)
    if math.comb(n, n1) <= PERMUTATION_EXACT_LIMIT:
        import itertools

        index = np.fromiter(
            itertools.chain.from_iterable(itertools.combinations(range(n), n1)), dtype=np.int64
        ).reshape(-1, n1)
        sums = ranks[index].sum(axis=1)
        extreme = np.abs(sums - center) >= observed - 1e-9 * n * n
        return float(extreme.mean())
    rng = np.random.default_rng(seed)
    sums = np.array([ranks[rng.permutation(n)[:n1]].sum() for _ in range(PERMUTATION_RESAMPLES)])
    k = int((np.abs(sums - center) >= observed - 1e-9 * n * n).sum())
    return (k + 1) / (PERMUTATION_RESAMPLES + 1)


def censored_rise_values(rise: np.ndarray, censored: np.ndarray, censor_at: float) -> np.ndarray:
    """Rise times made comparable for :func:`rank_permutation_p`: every run censored at ``censor_at``.

    A run that never rose is censored at its run length, after every rise time that was observed, so in
    a rank test it ties with the other censored runs above all risen ones: with one censoring time for
    both samples that *is* Gehan's generalised Wilcoxon test for censored data, and its permutation null
    is exact. Two samples with different run lengths are both censored at the shorter one (pass it as
    ``censor_at``): a rise later than that is then unknown for one sample and counts as censored in both.
    """
    rise = np.asarray(rise, dtype=np.float64)
    out = np.minimum(rise, censor_at)
    out[np.asarray(censored, dtype=bool)] = censor_at
    return out


class CensoredRiseTest(NamedTuple):
    """Gehan's test of two samples of rise times (:func:`censored_rise_test`)."""

    p: float
    "two-sided exact permutation p of the rank sum (NaN with fewer than 2 runs on a side)"
    mean_rank_difference: float
    "mean rank of the first sample minus that of the second: negative when the first rises earlier"


def censored_rise_test(
    rise_x: np.ndarray,
    censored_x: np.ndarray,
    rise_y: np.ndarray,
    censored_y: np.ndarray,
    censor_at: float,
) -> CensoredRiseTest:
    """Gehan's test that two samples of rise times, some censored, come from one distribution.

    Each sample is its runs' rise times and censored flags (:func:`run_summaries`); both are censored at
    ``censor_at`` (the shorter run length, :func:`censored_rise_values`) and compared with
    :func:`rank_permutation_p`. The mean-rank difference gives the direction, which the p-value does not.
    """
    x = censored_rise_values(rise_x, censored_x, censor_at)
    y = censored_rise_values(rise_y, censored_y, censor_at)
    ranks = sps.rankdata(np.concatenate([x, y]))  # midranks, as rank_permutation_p's
    shift = float(ranks[: len(x)].mean() - ranks[len(x) :].mean()) if len(x) and len(y) else math.nan
    return CensoredRiseTest(rank_permutation_p(x, y), shift)


# --------------------------------------------------------------------------------------------
# Frames.
# --------------------------------------------------------------------------------------------

SUMMARY_INPUT_COLUMNS = ("run_id", "variant", "env", "seed", "test_index", "learning_time", "return")
"what :func:`run_summaries` needs of each test episode (a subset of frames' ``EPISODE_FRAME_COLUMNS``)"
RUN_SUMMARY_COLUMNS = (
    "run_id",
    "variant",
    "env",
    "seed",
    "n_tests",
    "rise",
    "censored",
    "end",
    "final_learning_time",
)
"the columns of :func:`run_summaries`' result, one row per run"
CELL_SUMMARY_COLUMNS = ("variant", "env", "metric", "mean", "ci", "n", "n_censored")


def _require(frame: pd.DataFrame, columns: tuple[str, ...], what: str) -> None:
    missing = [c for c in columns if c not in frame.columns]
    if missing:
        raise AnalysisError(
            f"{what} frame lacks column(s) {', '.join(missing)}; has {', '.join(frame.columns)}"
        )


def run_summaries(
    episodes: pd.DataFrame,
    rules: Mapping[str, RiseRule | float],
    run_lengths: Mapping[str, float],
    fraction: float = END_FRACTION,
    end_tests: int | None = None,
) -> pd.DataFrame:
    """One row per run: its rise time (censored or not) and end performance.

    End performance is the mean of the last ``fraction`` of a run's test episodes (Table 1's reading), or
    of its last ``end_tests`` test episodes (all of them if it has fewer) when that is given.

    ``episodes`` has one row per test episode (columns ``SUMMARY_INPUT_COLUMNS``, and ``steps`` where a rule
    needs full-length episodes); ``rules`` maps each env to its :class:`RiseRule` (a bare number is a
    threshold with the default rule) and ``run_lengths`` to its run length in learning seconds. Returns a
    frame with columns ``RUN_SUMMARY_COLUMNS`` sorted by variant, env and seed.
    """
    _require(episodes, SUMMARY_INPUT_COLUMNS, "test-episode")
    rows: list[dict[str, object]] = []
    for run_id, g in episodes.groupby("run_id", sort=True):
        g = g.sort_values("test_index")
        env = str(g["env"].iloc[0])
        if env not in rules or env not in run_lengths:
            raise AnalysisError(f"no rise rule or run length for env {env!r} (run {run_id})")
        rule = rules[env]
        if not isinstance(rule, RiseRule):
            rule = RiseRule(float(rule))
        if rule.full_episode_steps:
            _require(g, ("steps",), "test-episode")
        rt = rule.rise(
            g["learning_time"].to_numpy(),
            g["return"].to_numpy(),
            run_lengths[env],
            steps=g["steps"].to_numpy() if "steps" in g.columns else None,
        )
        rows.append(
            {
                "run_id": run_id,
                "variant": str(g["variant"].iloc[0]),
                "env": env,
                "seed": int(g["seed"].iloc[0]),
                "n_tests": len(g),
                "rise": rt.time,
                "censored": rt.censored,
                "end": end_performance(g["return"].to_numpy(), fraction, last=end_tests),
                "final_learning_time": float(g["learning_time"].iloc[-1]),
            }
        )
    out = pd.DataFrame(rows, columns=list(RUN_SUMMARY_COLUMNS))
    return out.sort_values(["variant", "env", "seed"], kind="stable").reset_index(drop=True)


def cell_summaries(runs: pd.DataFrame, confidence: float = CONFIDENCE) -> pd.DataFrame:
    """One row per (variant, env, metric): mean, 95 % half-width, n seeds, and how many runs were censored.

    ``runs`` is the output of :func:`run_summaries`. ``n_censored`` counts censored rise times (always 0
    for the ``end`` metric).
    """
    _require(runs, ("variant", "env", "rise", "censored", "end"), "run")
    rows: list[dict[str, object]] = []
    for (variant, env), g in runs.groupby(["variant", "env"], sort=True):
        for metric in METRICS:
            m = mean_ci(g[metric].to_numpy(), confidence)
            rows.append(
                {
                    "variant": variant,
                    "env": env,
                    "metric": metric,
                    "mean": m.mean,
                    "ci": m.ci,
                    "n": m.n,
                    "n_censored": int(g["censored"].sum()) if metric == "rise" else 0,
                }
            )
    return pd.DataFrame(rows, columns=list(CELL_SUMMARY_COLUMNS))


def bold_cells(cells: pd.DataFrame, rule: BoldRule = "ci") -> pd.Series:
    """Which cells are bold: a boolean Series aligned with ``cells`` (variant, env, metric, mean, ci, n).

    Within each (family, env, metric) the best mean is bold, and so is every row that is equivalent to
    it: rule ``"ci"``, ``|mean - best| <= best_ci``; rule ``"welch"``, Welch p >= 0.05 against the best
    row (from the summary statistics, see :func:`welch_p`). A row with NaN mean is never bold. Where
    several rows share the best mean (rises come in steps of the test interval, so ties happen), each of
    them is a best row and a row is bold if it is equivalent to any of them: the marks never depend on
    the rows' order.
    """
    if rule not in ("ci", "welch"):
        raise AnalysisError(f"unknown bold rule {rule!r}; valid: ci, welch")
    _require(cells, ("variant", "env", "metric", "mean", "ci"), "cell")
    bold = pd.Series(False, index=cells.index)
    fam = cells["variant"].map(family)
    for (_f, _env, metric), g in cells.groupby([fam, cells["env"], cells["metric"]], sort=False):
        g = g[g["mean"].notna()]
        if g.empty:
            continue
        top = g["mean"].max() if higher_is_better(str(metric)) else g["mean"].min()
        best = g[g["mean"] == top]
        if rule == "welch" and "n" not in cells.columns:
            raise AnalysisError("the welch bold rule needs an n column (seeds per cell)")
        for idx, row in g.iterrows():
            bold[idx] = idx in best.index or any(_equivalent(row, b, rule) for _, b in best.iterrows())
    return bold


def _equivalent(row: pd.Series, best: pd.Series, rule: BoldRule) -> bool:
    """``row`` is equivalent to the best row ``best`` under the bold ``rule`` (NaN CI or p: not)."""
    if rule == "ci":
        return bool(abs(row["mean"] - best["mean"]) <= best["ci"])
    return bool(
        welch_p(row["mean"], row["ci"], int(row["n"]), best["mean"], best["ci"], int(best["n"])) >= 0.05
    )


def published_cells(published: pd.DataFrame, n: int = 20) -> pd.DataFrame:
    """The paper's table (``published-table1.csv``, wide) as a long cell frame like :func:`cell_summaries`.

    Adds ``bold_paper`` (the paper's own bold marks). ``n`` is the paper's number of runs per cell.
    """
    _require(published, ("variant", "env", "rise_mean_s", "rise_ci_s", "end_mean", "end_ci"), "published")
    rows: list[dict[str, object]] = []
    for _, r in published.iterrows():
        for metric, mean, ci, bold in (
            ("rise", "rise_mean_s", "rise_ci_s", "rise_bold"),
            ("end", "end_mean", "end_ci", "end_bold"),
        ):
            rows.append(
                {
                    "variant": r["variant"],
                    "env": r["env"],
                    "metric": metric,
                    "mean": float(r[mean]),
                    "ci": float(r[ci]),
                    "n": n,
                    "n_censored": 0,
                    "bold_paper": bool(r[bold]) if bold in published.columns else False,
                }
            )
    return pd.DataFrame(rows)

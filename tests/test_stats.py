"""Statistics of Table 1 against hand-computed values and scipy.stats."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
from analysis_helpers import PUBLISHED_CSV
from scipy import stats as sps

from lqrrepro.analysis.stats import (
    AnalysisError,
    RiseRule,
    bold_cells,
    cell_summaries,
    censored_rise_test,
    censored_rise_values,
    end_count,
    end_performance,
    lag1_autocorrelation,
    mean_ci,
    published_cells,
    rank_permutation_p,
    rise_rule,
    rise_time,
    run_summaries,
    sd_from_half_width,
    welch_p,
)

T = [0.0, 30.0, 60.0, 90.0, 120.0, 150.0, 180.0]


# ---------------------------------------------------------------------------------------------
# Rise time.


def test_rise_at_the_first_test_episode() -> None:
    assert rise_time(T, [-1, -1, -1, -9, -9, -9, -9], threshold=-5, run_length=210, at="first") == (
        0.0,
        False,
    )


def test_dip_below_after_two_above_restarts_the_count() -> None:
    # above, above, dip, then three above from t=90: rise at 90, not at 0
    r = rise_time(T, [-1, -1, -9, -1, -1, -1, -9], threshold=-5, run_length=210, at="first")
    assert r.time == 90.0 and not r.censored


def test_never_rises_is_censored_at_the_run_length() -> None:
    r = rise_time(T, [-9, -1, -1, -9, -1, -1, -9], threshold=-5, run_length=210, at="first")
    assert r.time == 210.0 and r.censored


def test_a_tie_at_the_threshold_does_not_count() -> None:
    # strictly greater: -5 equals the threshold, so the first run of three above starts at t=30
    r = rise_time(T, [-5, -4, -4, -4, -9, -9, -9], threshold=-5, run_length=210, at="first")
    assert r.time == 30.0
    assert rise_time(T[:3], [-5, -5, -5], threshold=-5, run_length=210, at="first").censored


def test_rise_needs_three_in_a_row_even_at_the_end() -> None:
    assert rise_time(T, [-9, -9, -9, -9, -9, -1, -1], threshold=-5, run_length=210, at="first").censored
    assert rise_time(T, [-9, -9, -9, -9, -1, -1, -1], threshold=-5, run_length=210, at="first").time == 120.0


def test_rise_at_last_is_the_third_of_the_three() -> None:
    # the default reading: the rise is dated when "3 times in a row" is established
    assert rise_time(T, [-1, -1, -1, -9, -9, -9, -9], threshold=-5, run_length=210) == (60.0, False)
    r = rise_time(T, [-1, -1, -9, -1, -1, -1, -9], threshold=-5, run_length=210)
    assert r == (150.0, False)
    assert rise_time(T, [-9, -9, -9, -9, -1, -1, -1], threshold=-5, run_length=210) == (180.0, False)
    assert rise_time(T, [-9, -1, -1, -9, -1, -1, -9], threshold=-5, run_length=210) == (210.0, True)


@pytest.mark.parametrize("at", ["first", "last"])
def test_episodes_cut_short_never_count_full_length_ones_do(at: str) -> None:
    full = 400
    returns = [-4, -4, -4, -5, -5, -5, -5]  # all above -10: crashes are cheap
    steps = [23, 23, 400, 400, 17, 400, 400]  # tests 0, 1, 4 left the area early
    r = rise_time(T, returns, -10, 210, at=at, steps=steps, full_episode_steps=full)
    assert r.censored  # never 3 full-length ones in a row
    steps = [23, 400, 400, 400, 17, 400, 400]
    r = rise_time(T, returns, -10, 210, at=at, steps=steps, full_episode_steps=full)
    assert r == ((30.0 if at == "first" else 90.0), False)
    # without the rule the crashes count
    assert rise_time(T, returns, -10, 210, at=at, steps=steps).time == (0.0 if at == "first" else 60.0)
    # a full-length episode below the threshold does not count either
    r = rise_time(T, [-4, -18, -4, -4, -4, -5, -5], -10, 210, at=at, steps=[400] * 7, full_episode_steps=full)
    assert r == ((60.0 if at == "first" else 120.0), False)


def test_rise_rule_from_the_recipe_and_its_analysis_overrides() -> None:
    from lqrrepro.recipe import load_recipe

    paper = load_recipe("paper")
    assert rise_rule(paper, "flyer") == RiseRule(-10.0, "last", 400)
    assert rise_rule(paper, "pendulum") == RiseRule(-1000.0, "last", 0)
    assert rise_rule(paper, "cartpole", at="first", threshold=-300) == RiseRule(-300.0, "first", 0)
    with pytest.raises(AnalysisError, match="valid: first, last"):
        rise_rule(paper, "flyer", at="middle")
    eps = _episodes([(1, "DQN", "flyer", 0, [-20, -5, -5, -5, -5])])
    eps["steps"] = [400, 400, 12, 400, 400]
    runs = run_summaries(eps, {"flyer": rise_rule(paper, "flyer")}, {"flyer": 50.0})
    assert runs["censored"].iloc[0] and runs["rise"].iloc[0] == 50.0
    eps["steps"] = 400
    runs = run_summaries(eps, {"flyer": rise_rule(paper, "flyer")}, {"flyer": 50.0})
    assert runs["rise"].iloc[0] == 30.0 and not runs["censored"].iloc[0]


def test_rise_rejects_mismatched_lengths() -> None:
    with pytest.raises(AnalysisError, match="equal length"):
        rise_time([0.0, 1.0], [1.0], threshold=0, run_length=2)


# ---------------------------------------------------------------------------------------------
# End performance.


@pytest.mark.parametrize(("n", "k"), [(1, 1), (5, 1), (10, 1), (11, 2), (19, 2), (20, 2), (91, 10), (95, 10)])
def test_end_count_rounds_up(n: int, k: int) -> None:
    assert end_count(n) == k


def test_end_performance_over_the_last_ten_percent_when_not_a_multiple_of_ten() -> None:
    # 23 test episodes -> ceil(2.3) = 3: the mean of the last three
    returns = np.arange(23, dtype=float)  # 0 .. 22
    assert end_performance(returns) == pytest.approx((20 + 21 + 22) / 3)
    # 91 episodes (the paper's pendulum: 910 learning episodes, a test after every 10) -> last 10
    returns = np.concatenate([np.zeros(81), np.full(10, -700.0)])
    assert end_performance(returns) == -700.0


# ---------------------------------------------------------------------------------------------
# Mean and CI, Welch.


def test_mean_ci_matches_scipy_t_interval() -> None:
    v = np.array([350.0, 310.0, 420.0, 280.0, 390.0])
    m = mean_ci(v)
    lo, hi = sps.t.interval(0.95, len(v) - 1, loc=v.mean(), scale=sps.sem(v))
    assert m.mean == pytest.approx(350.0)
    assert m.ci == pytest.approx((hi - lo) / 2)
    # by hand: s = sqrt(sum (v - 350)^2 / 4) = sqrt(13000 / 4), t_{0.975, 4} = 2.7764451
    assert m.ci == pytest.approx(2.7764451 * math.sqrt(13000 / 4) / math.sqrt(5), rel=1e-6)
    assert m.n == 5


def test_mean_ci_of_one_value_has_no_half_width() -> None:
    m = mean_ci(np.array([3.0]))
    assert m.mean == 3.0 and math.isnan(m.ci) and m.n == 1


def test_welch_from_summary_stats_equals_ttest_on_the_raw_values() -> None:
    rng = np.random.default_rng(1)
    a, b = rng.normal(0, 1, 12), rng.normal(0.8, 2.5, 20)
    ma, mb = mean_ci(a), mean_ci(b)
    p = welch_p(ma.mean, ma.ci, ma.n, mb.mean, mb.ci, mb.n)
    assert p == pytest.approx(sps.ttest_ind(a, b, equal_var=False).pvalue, rel=1e-9)
    assert sd_from_half_width(ma.ci, ma.n) == pytest.approx(a.std(ddof=1))


# ---------------------------------------------------------------------------------------------
# Frames.


def _episodes(rows: list[tuple[int, str, str, int, list[float]]], dt: float = 10.0) -> pd.DataFrame:
    out = []
    for run_id, variant, env, seed, returns in rows:
        for i, r in enumerate(returns):
            out.append((run_id, variant, env, seed, i, i * dt, r))
    return pd.DataFrame(
        out, columns=["run_id", "variant", "env", "seed", "test_index", "learning_time", "return"]
    )


def test_run_and_cell_summaries_by_hand() -> None:
    eps = _episodes(
        [
            (1, "DQN", "pendulum", 0, [-2000, -900, -800, -700, -600]),  # rises at t=10, end = -600
            (2, "DQN", "pendulum", 1, [-2000, -2000, -900, -800, -700]),  # rises at t=20, end = -700
            (3, "DQN", "pendulum", 2, [-2000, -900, -2000, -900, -800]),  # never: censored at 100, end -800
        ]
    )
    runs = run_summaries(eps, {"pendulum": RiseRule(-1000.0, at="first")}, {"pendulum": 100.0})
    assert runs["rise"].tolist() == [10.0, 20.0, 100.0]
    assert runs["censored"].tolist() == [False, False, True]
    assert runs["end"].tolist() == [-600.0, -700.0, -800.0]
    cells = cell_summaries(runs).set_index("metric")
    t2 = sps.t.ppf(0.975, 2)
    assert cells.loc["rise", "mean"] == pytest.approx(130 / 3)
    assert cells.loc["rise", "ci"] == pytest.approx(t2 * np.std([10, 20, 100], ddof=1) / math.sqrt(3))
    assert cells.loc["rise", "n_censored"] == 1
    assert cells.loc["end", "mean"] == pytest.approx(-700.0)
    assert cells.loc["end", "ci"] == pytest.approx(t2 * 100.0 / math.sqrt(3))
    assert cells.loc["end", "n_censored"] == 0


def test_run_summaries_sorts_by_test_index() -> None:
    eps = _episodes([(1, "DQN", "flyer", 0, [-20, -5, -5, -5])]).iloc[::-1]
    runs = run_summaries(eps, {"flyer": RiseRule(-10.0, at="first")}, {"flyer": 50.0})
    assert runs["rise"].iloc[0] == 10.0


def test_run_summaries_names_a_missing_column() -> None:
    with pytest.raises(AnalysisError, match="learning_time"):
        run_summaries(pd.DataFrame({"run_id": [1]}), {}, {})


# ---------------------------------------------------------------------------------------------
# Bold.


def test_the_ci_bold_rule_reproduces_the_papers_bold_cells() -> None:
    cells = published_cells(pd.read_csv(PUBLISHED_CSV))
    cells["bold"] = bold_cells(cells, "ci")
    differ = cells[cells["bold"] != cells["bold_paper"]]
    # decisions.md: the one borderline cell, cart-pole DDPG-LQR end performance -216 against the best
    # -214 +- 2.4, is inside the interval here and not bold in the paper (rounding of the printed values)
    assert [(r.variant, r.env, r.metric) for r in differ.itertuples()] == [("DDPG-LQR", "cartpole", "end")]
    assert len(cells) == 72 and cells["bold"].sum() == cells["bold_paper"].sum() + 1


def test_bold_rule_by_hand_and_welch_alternative() -> None:
    cells = pd.DataFrame(
        {
            "variant": ["DQN", "DQN-LQR", "DQN-LQR-IA", "DDPG", "DDPG-LQR"],
            "env": ["flyer"] * 5,
            "metric": ["rise"] * 5,
            "mean": [100.0, 108.0, 111.0, 500.0, 90.0],
            "ci": [10.0, 1.0, 1.0, 5.0, 50.0],
            "n": [20] * 5,
        }
    )
    # DQN family: best (lowest) is DQN 100 +- 10 -> 108 inside, 111 outside. DDPG family: best is
    # DDPG-LQR 90 +- 50
    # -> 500 outside (families are separate: DQN's 100 does not compete with DDPG's 90)
    assert bold_cells(cells, "ci").tolist() == [True, True, False, False, True]
    # Welch: 111 +- 1 vs 100 +- 10 (n=20): t = 11 / sqrt((10/t)^2 + (1/t)^2) ~ 2.29 -> p ~ 0.033 < 0.05
    p = welch_p(111, 1, 20, 100, 10, 20)
    assert 0.02 < p < 0.05
    assert bold_cells(cells, "welch").tolist() == [True, True, False, False, True]


def test_bold_rule_end_performance_prefers_higher() -> None:
    cells = pd.DataFrame(
        {
            "variant": ["DQN", "DQN-LQR"],
            "env": ["pendulum"] * 2,
            "metric": ["end"] * 2,
            "mean": [-800.0, -700.0],
            "ci": [1.0, 1.0],
            "n": [5, 5],
        }
    )
    assert bold_cells(cells).tolist() == [False, True]


@pytest.mark.parametrize("order", [[0, 1, 2], [2, 1, 0], [1, 2, 0]])
def test_bold_marks_of_a_tie_at_the_best_mean_do_not_depend_on_the_rows_order(order) -> None:
    """Pendulum rises come in steps of 30 s: two rows tied at 240 s, one with the wider CI, and a third
    row 120 s later, inside only the wider one (the campaign's DQN-LQR-IA, DQN-LQR-IA-LD and DQN)."""
    from lqrrepro.analysis.compare import BestOrEquivalent, _Cells

    cells = pd.DataFrame({
        "variant": ["DQN-LQR-IA", "DQN-LQR-IA-LD", "DQN"], "env": ["pendulum"] * 3,
        "metric": ["rise"] * 3, "mean": [240.0, 240.0, 360.0], "ci": [149.0, 74.5, 342.0], "n": [3] * 3,
        "n_censored": [0] * 3,
    }).iloc[order]  # fmt: skip
    bold = bold_cells(cells, "ci")
    assert bold[cells["variant"] == "DQN"].item() and bold.all()  # 120 <= 149: equivalent to a best row
    verdict = BestOrEquivalent("DQN", "pendulum", "rise").evaluate(_Cells(cells.reset_index(drop=True)))
    assert verdict.verdict == "holds" and "vs best DQN-LQR-IA " in verdict.detail


def test_docstring_examples_of_the_analysis_modules() -> None:
    import doctest

    import lqrrepro.analysis.stats
    import lqrrepro.analysis.table
    import lqrrepro.analysis.thresholds

    modules = (lqrrepro.analysis.stats, lqrrepro.analysis.table, lqrrepro.analysis.thresholds)
    for module in modules:
        result = doctest.testmod(module)
        assert result.attempted > 0 and result.failed == 0, module.__name__


# ---------------------------------------------------------------------------------------------
# Two-sample tests (sensitivity rows against the recipe's own).


def test_rank_permutation_p_is_the_exact_mann_whitney_test_without_ties() -> None:
    rng = np.random.default_rng(3)
    for shift in (0.0, 0.7, 2.0):
        x, y = rng.normal(size=10), rng.normal(shift, size=10)
        exact = sps.mannwhitneyu(x, y, method="exact").pvalue
        assert rank_permutation_p(x, y) == pytest.approx(exact, rel=1e-12)
    # separated samples: the smallest two-sided p of 5 + 5 runs is 2 / C(10, 5)
    assert rank_permutation_p(np.arange(5.0), np.arange(5.0) + 10) == pytest.approx(2 / 252)


def test_rank_permutation_p_with_ties_and_small_or_large_samples() -> None:
    assert rank_permutation_p(np.ones(4), np.ones(6)) == 1.0  # all tie: no evidence
    assert math.isnan(rank_permutation_p(np.array([1.0]), np.arange(5.0)))
    # a tie across the samples counts half (midranks): 3 of the 6 splits of (1, 2 | 2, 3) are as extreme
    assert rank_permutation_p(np.array([1.0, 2.0]), np.array([2.0, 3.0])) == pytest.approx(4 / 6)
    # beyond the exact limit: Monte Carlo, reproducible, close to the normal approximation
    rng = np.random.default_rng(4)
    x, y = rng.normal(size=40), rng.normal(0.5, size=40)
    p = rank_permutation_p(x, y)
    assert p == rank_permutation_p(x, y)
    assert p == pytest.approx(sps.mannwhitneyu(x, y).pvalue, abs=0.01)


def test_censored_rise_times_tie_above_every_risen_run() -> None:
    rise = np.array([300.0, 900.0, 450.0, 900.0])
    censored = np.array([False, True, False, True])
    assert censored_rise_values(rise, censored, 900.0).tolist() == [300.0, 900.0, 450.0, 900.0]
    # against a sample with a shorter run length, both are censored at it: a rise after 600 s is unknown
    assert censored_rise_values(rise, censored, 600.0).tolist() == [300.0, 600.0, 450.0, 600.0]
    # every run censored on both sides: identical distributions as far as can be known
    all_censored = censored_rise_values(np.full(5, 900.0), np.ones(5, bool), 900.0)
    assert rank_permutation_p(all_censored, all_censored.copy()) == 1.0
    # censored runs rank above risen ones: 5 risen against 5 censored is the most extreme split
    risen = censored_rise_values(np.full(5, 899.0), np.zeros(5, bool), 900.0)
    assert rank_permutation_p(risen, all_censored) == pytest.approx(2 / 252)


def test_gehans_test_gives_the_direction_and_the_censored_p() -> None:
    fast, fast_censored = np.array([100.0, 250.0, 700.0, 140.0]), np.array([False, False, True, False])
    slow, slow_censored = np.array([300.0, 900.0, 900.0, 420.0, 900.0]), np.array([0, 1, 1, 0, 1], bool)
    test = censored_rise_test(fast, fast_censored, slow, slow_censored, 700.0)
    # the same p as the two steps sensitivity used to take (censor both at the shorter run, rank-sum)
    expected = rank_permutation_p(
        censored_rise_values(fast, fast_censored, 700.0), censored_rise_values(slow, slow_censored, 700.0)
    )
    assert test.p == expected
    # fast rises earlier: a lower mean rank; swapping the samples flips the sign, not the p
    assert test.mean_rank_difference < 0
    swapped = censored_rise_test(slow, slow_censored, fast, fast_censored, 700.0)
    assert swapped.p == test.p and swapped.mean_rank_difference == -test.mean_rank_difference
    # every run censored on both sides: no difference, no direction
    none_rose = censored_rise_test(
        np.full(3, 200.0), np.ones(3, bool), np.full(3, 200.0), np.ones(3, bool), 200.0
    )
    assert none_rose.p == 1.0 and none_rose.mean_rank_difference == 0


def test_a_published_ci_gives_back_the_seeds_sd_and_the_f_test_reads_it() -> None:
    from lqrrepro.analysis.stats import sd_from_half_width, t_half_width, wider_spread_p

    assert sd_from_half_width(t_half_width(3.0, 20), 20) == pytest.approx(3.0)
    assert math.isnan(sd_from_half_width(1.0, 1))
    # the same spread is no evidence of a wider one; three times the SD over 5 seeds is
    assert wider_spread_p(3.0, 5, 3.0, 20) > 0.3
    assert wider_spread_p(9.0, 5, 3.0, 20) < 1e-3
    assert wider_spread_p(9.0, 5, 3.0, 20) < wider_spread_p(6.0, 5, 3.0, 20)
    assert math.isnan(wider_spread_p(9.0, 1, 3.0, 20)) and math.isnan(wider_spread_p(9.0, 5, 0.0, 20))


def test_lag1_autocorrelation_tells_single_failures_from_a_failing_stretch() -> None:
    rng = np.random.default_rng(0)
    fresh = rng.normal(-800.0, 50.0, 2000)  # every test a fresh draw
    assert abs(lag1_autocorrelation(fresh)) < 0.1
    stretch = np.r_[np.full(20, -720.0), np.full(10, -1100.0), np.full(20, -720.0)]  # one failing stretch
    assert lag1_autocorrelation(stretch) > 0.8  # 2 of its 49 pairs straddle an edge
    single = np.full(50, -720.0)
    single[[7, 23, 41]] = -1100.0  # three lone failures
    assert lag1_autocorrelation(single) < 0.0
    assert lag1_autocorrelation(np.array([-1.0, 2.0, -1.0, 2.0])) == pytest.approx(-1.0)
    assert math.isnan(lag1_autocorrelation(np.full(10, -720.0)))  # no variation: undefined
    assert math.isnan(lag1_autocorrelation(np.array([1.0, 2.0])))  # too short

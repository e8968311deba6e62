"""The threshold study (lqrrepro/analysis/thresholds.py) and the reproduction page on test episodes
whose rises are known in closed form.

Every run's test returns climb linearly, ``-2000 + slope * k`` at test k (learning time 30 k s; less a
little, under 0.3, per seed), so at a threshold T its first test above T is
``k0 = floor((T + 2000) / slope) + 1`` and its rise (the third of three consecutive tests above) is
``30 (k0 + 2)`` s.
"""

from __future__ import annotations

import math
import re

import numpy as np
import pandas as pd
import pytest

from lqrrepro.analysis.compare import compare_cells, evaluate_claims, read_published
from lqrrepro.analysis.reproduction import NOT_RUN, render_page, reproduction
from lqrrepro.analysis.stats import AnalysisError, published_cells
from lqrrepro.analysis.table import table_cells, table_spec
from lqrrepro.analysis.thresholds import (
    RISE_READINGS,
    check,
    fit_threshold,
    read_as,
    reading_study,
    rise_curves,
    run_rises,
    threshold_grid,
)
from lqrrepro.recipe import load_recipe

TESTS = 60
SLOPES = {"DQN": 20.0, "DQN-LQR": 25.0, "DQN-LQR-IA": 40.0, "DDPG": 30.0, "DDPG-LQR": 50.0}
TRUE = -900.0


def rise_at(slope: float, threshold: float) -> float:
    return 30.0 * (math.floor((threshold + 2000.0) / slope) + 1 + 2)


def episodes(slopes: dict[str, float] = SLOPES, seeds: int = 3, env: str = "pendulum") -> pd.DataFrame:
    rows = []
    run_id = 0
    for v, slope in slopes.items():
        for s in range(seeds):
            run_id += 1
            below = 0.1 + 0.05 * s  # seeds differ a little, never enough to move a rise by a test
            for k in range(TESTS):
                rows.append({"run_id": run_id, "variant": v, "env": env, "seed": s, "test_index": k,
                             "learning_time": 30.0 * k, "return": -2000.0 + slope * k - below,
                             "steps": 100})  # fmt: skip
    return pd.DataFrame(rows)


def published_at(threshold: float, ci_fraction: float = 0.1) -> pd.DataFrame:
    """The paper's cells, with the five variants' pendulum rises replaced by ours at ``threshold``."""
    pub = published_cells(read_published())
    for v, slope in SLOPES.items():
        sel = (pub["variant"] == v) & (pub["env"] == "pendulum") & (pub["metric"] == "rise")
        r = rise_at(slope, threshold)
        pub.loc[sel, ["mean", "ci"]] = [r, ci_fraction * r]
    return pub


@pytest.fixture(scope="module")
def spec():
    return table_spec(load_recipe("paper"))


def test_the_curve_at_the_recipes_threshold_is_table_1s_rise_cell(spec) -> None:
    eps = episodes()
    grid = threshold_grid(eps, spec, "pendulum")
    curves = rise_curves(run_rises(eps, spec, "pendulum", grid))
    at = curves[curves["threshold"] == -1000.0].set_index("variant")
    cells = table_cells(eps, spec, allow_partial=True)
    rise = cells[(cells["metric"] == "rise") & (cells["env"] == "pendulum") & (cells["n"] > 0)]
    for r in rise.itertuples():
        assert (at.loc[r.variant, "mean"], at.loc[r.variant, "n"]) == (r.mean, r.n)
        assert at.loc[r.variant, "mean"] == rise_at(SLOPES[r.variant], -1000.0)


def test_the_grid_spans_the_data_and_holds_the_recipes_threshold(spec) -> None:
    eps = episodes()
    grid = threshold_grid(eps, spec, "pendulum")
    assert -1000.0 in grid and np.all(np.diff(grid) > 0)
    bottom = run_rises(eps, spec, "pendulum", grid[:1])
    assert (bottom.rise == 60.0).all()  # at the lowest point every run rises at its third test (30 s apart)
    curves = rise_curves(run_rises(eps, spec, "pendulum", grid))
    top = curves[curves["threshold"] == grid[-1]]
    assert (top["n_censored"] < top["n"]).any()  # at the top some run still rises ...
    above = rise_curves(run_rises(eps, spec, "pendulum", [grid[-1] + 1.0]))
    assert (above["n_censored"] == above["n"]).all()  # ... and above it none does
    # where no run rises every cell is a bound at the run length: checked as one, never judged consistent
    at_top = check(above, published_cells(read_published()), "DQN", grid[-1] + 1.0)
    assert (at_top.cells["run_length"] == spec.run_lengths["pendulum"]).all()
    assert at_top.judged == 0 and at_top.cells["verdict"].isin(["slower than published (bound)"]).all()


def test_one_far_outlier_leaves_the_default_grid_dense_where_the_rises_change(spec) -> None:
    """With even spacing alone, one return of -10^6 spread 201 points over 10^6: the rises, which change
    only between about -2000 and +950 here, met none between -2000 and -800, and the fit was the grid's
    step."""
    eps = episodes()
    eps.loc[(eps["run_id"] == 1) & (eps["test_index"] == 0), "return"] = -1e6
    grid = threshold_grid(eps, spec, "pendulum")
    assert grid[0] <= -1e6 and np.sum((grid > -2000.0) & (grid < -800.0)) >= 100
    fit = fit_threshold(run_rises(eps, spec, "pendulum", grid), published_at(TRUE, 0.03), -1000.0,
                        resamples=20)  # fmt: skip
    # the grid's points on the published rises' plateau reproduce them exactly, and lie within 20 of it
    assert fit.fit_inferred.rms_log == pytest.approx(0.0, abs=1e-12) and abs(fit.best - TRUE) < 20.0


def test_the_fit_finds_the_threshold_the_published_dqn_rises_were_made_at(spec) -> None:
    eps = episodes()
    rises = run_rises(eps, spec, "pendulum", np.arange(-1500.0, -299.0, 10.0))
    fit = fit_threshold(rises, published_at(TRUE, ci_fraction=0.03), -1000.0, resamples=50)
    assert fit.fitted == ("DQN", "DQN-LQR", "DQN-LQR-IA")
    assert fit.plateau[0] <= TRUE <= fit.plateau[1]
    assert any(lo <= fit.plateau[0] and fit.plateau[1] <= hi for lo, hi in fit.near)  # inside a near stretch
    assert fit.bootstrap[0] <= fit.best <= fit.bootstrap[1]
    assert fit.fit_inferred.rms_log == pytest.approx(0.0, abs=1e-12)
    assert fit.fit_recipe.rms_log > 0.05
    # the DDPG rises were made at the same threshold: the held-out check improves (not to 0: the inferred
    # threshold is the middle of the DQN plateau, which need not be the DDPG cells' own)
    assert fit.held_out_inferred.rms_log < 0.05 < fit.held_out_recipe.rms_log
    assert fit.held_out_inferred.consistent == fit.held_out_inferred.judged == 2
    assert fit.held_out_recipe.consistent < 2


def test_a_fit_to_dqn_alone_does_not_pass_a_ddpg_check_it_was_not_made_for(spec) -> None:
    pub = published_at(TRUE)
    for v, t in (("DDPG", -1400.0), ("DDPG-LQR", -1400.0)):  # DDPG's published rises from another threshold
        sel = (pub["variant"] == v) & (pub["env"] == "pendulum") & (pub["metric"] == "rise")
        pub.loc[sel, ["mean", "ci"]] = [rise_at(SLOPES[v], t), 1.0]
    rises = run_rises(episodes(), spec, "pendulum", np.arange(-1500.0, -299.0, 10.0))
    fit = fit_threshold(rises, pub, -1400.0, resamples=20)
    assert fit.plateau[0] <= TRUE <= fit.plateau[1]
    assert fit.held_out_recipe.consistent == 2 > fit.held_out_inferred.consistent


def test_fewer_than_two_dqn_cells_infer_nothing(spec) -> None:
    eps = episodes({"DQN": 20.0, "DDPG": 30.0})
    fit = fit_threshold(run_rises(eps, spec, "pendulum", [-1000.0, -900.0]), published_at(TRUE), -1000.0)
    assert math.isnan(fit.best) and math.isnan(fit.bootstrap[0])
    assert fit.held_out_inferred.threshold == -1000.0  # checked at the recipe's threshold then


def test_the_flyers_grid_and_rises_ignore_episodes_that_left_the_area(spec) -> None:
    eps = episodes({"DQN": 0.5, "DQN-LQR": 0.25}, env="flyer")
    eps["return"] = -40.0 + eps["return"] / 100.0  # -60 .. -40 + slope * k / 100
    eps["steps"] = 400
    crash = eps["test_index"] % 2 == 1
    eps.loc[crash, ["return", "steps"]] = [-3.0, 20]  # a cheap crash above every threshold
    grid = threshold_grid(eps, spec, "flyer")
    assert grid.max() < -3.0  # the crashes never count, so no threshold up to them
    curves = rise_curves(run_rises(eps, spec, "flyer", grid))
    assert (curves["n_censored"] == curves["n"]).all()  # no three full-length tests in a row


def test_the_page_says_what_is_in_and_what_is_not_yet_run(spec) -> None:
    eps = episodes(seeds=2)
    pub = published_cells(read_published())
    rep = reproduction(eps, spec, pub, range(5), resamples=20)
    page = render_page(rep, source="`test/`", curve_figures={"pendulum": "f/lc.png"})
    assert "**10 of the 180 runs are in**" in page
    assert "| pendulum swing-up | 10 of 60 | 0 | 5 | 7 |" in page
    assert "| cart-pole swing-up | 0 of 60 | 0 | 0 | 12 |" in page
    # every cell with no run says so, in both metrics: 7 pendulum rows, 12 + 12 others
    assert page.count(f"| 0 | {NOT_RUN} |") == 7 + 12 + 12
    # consistent as compare decides it, cell by cell
    decided = compare_cells(rep.cells, pub).set_index(["variant", "env", "metric"])["consistent"]
    for v in SLOPES:
        row = next(line for line in page.splitlines() if line.startswith(f"| {v} | 2 |"))
        words = re.findall(r"\| (yes|no|n/a) ", row + " ")
        expect = ["yes" if bool(decided[(v, "pendulum", m)]) else "no" for m in ("rise", "end")]
        assert words == expect, row
    for claim in evaluate_claims(rep.cells):
        assert f"| ({claim.claim.key}) | {claim.claim.statement} | **{claim.verdict}**" in page
    assert "![pendulum swing-up: learning curves](f/lc.png)" in page
    assert "| pendulum swing-up | -1000 |" in page  # the threshold study's row for the task
    for reading in RISE_READINGS:  # and its fit under each reading of the rise
        assert re.search(rf"^\| pendulum swing-up \| {reading} \| \*\*-?[0-9.]+\*\* \|", page, re.M), reading


def test_a_page_with_no_run_in_says_so(spec) -> None:
    empty = episodes().iloc[0:0]
    rep = reproduction(empty, spec, published_cells(read_published()), range(5))
    page = render_page(rep, source="`none/`")
    assert "**0 of the 180 runs are in**" in page
    assert page.count(NOT_RUN) >= 72
    # the published cells as the paper prints them (its digits), bold as the paper marks them
    assert "| DQN | 0 | not yet run | 350 ± 46 | n/a | not yet run | -802 ± 3.5 | n/a |" in page
    a_row = "| DQN-LQR-A | 0 | not yet run | **6348** ± 747 | n/a | not yet run | **-4.3** ± 0.7 | n/a |"
    assert a_row in page


def test_the_threshold_figure_shows_where_the_rises_change_not_a_far_outlier(spec) -> None:
    from lqrrepro.analysis.figures import figure_rise_vs_threshold

    eps = episodes()
    eps.loc[(eps["run_id"] == 1) & (eps["test_index"] == 0), "return"] = -1e6
    grid = threshold_grid(eps, spec, "pendulum")
    curves = rise_curves(run_rises(eps, spec, "pendulum", grid))
    fig = figure_rise_vs_threshold(curves, published_at(TRUE), "pendulum", {"recipe's": -1000.0})
    for ax in fig.axes:
        left, right = ax.get_xlim()
        # the rises change between about -2000 and +950 (the top of the grid); -10^6 is left out
        assert -3000.0 < left < -1900.0 and right >= grid[-1]
        assert any(line.get_xdata()[0] == -1000.0 for line in ax.lines)  # the recipe's mark is drawn


def test_each_grid_point_holds_its_rises_up_to_the_next_point(spec) -> None:
    """The default grid holds every break of the runs' rises: between two neighbouring points (and just
    below the next) every run rises where it rises at the first, so the curves on the grid are exact."""
    eps = episodes()
    rng = np.random.default_rng(3)
    eps["return"] += rng.normal(0.0, 40.0, len(eps))  # rough curves: many breaks, unevenly spaced
    grid = threshold_grid(eps, spec, "pendulum")
    at_points = run_rises(eps, spec, "pendulum", grid)
    mid = 0.5 * (grid[:-1] + grid[1:])  # the first point is one step below the lowest break: keep it
    between = run_rises(eps, spec, "pendulum", np.where(mid < grid[1:], mid, grid[:-1]))
    below_next = run_rises(eps, spec, "pendulum", np.nextafter(grid[1:], -np.inf))
    assert np.array_equal(at_points.rise[:, :-1], between.rise)
    assert np.array_equal(at_points.rise[:, :-1], below_next.rise)
    assert np.array_equal(at_points.censored[:, :-1], between.censored)
    # and no point is idle: neighbouring points differ somewhere, but for the recipe's own threshold
    same = np.all(at_points.rise[:, :-1] == at_points.rise[:, 1:], axis=0)
    assert int(same.sum()) <= 2  # the recipe's threshold, and the step below the top break


def test_the_smoothed_reading_is_each_runs_own_trailing_mean_in_test_order(spec) -> None:
    eps = episodes(seeds=2)
    shuffled = eps.sample(frac=1.0, random_state=0)  # the runs' rows interleaved, out of test order
    smooth, same = read_as(shuffled, spec, "smoothed")
    assert same is spec
    for run_id, slope, below in ((1, SLOPES["DQN"], 0.1), (2, SLOPES["DQN"], 0.15)):
        r = smooth[smooth["run_id"] == run_id].set_index("test_index")["return"]
        assert r[12] == pytest.approx(-2000.0 + slope * 7.5 - below)  # the mean of tests 3..12
        assert r[2] == pytest.approx(-2000.0 + slope * 1.0 - below)  # fewer at the start: tests 0..2
    raw, first = read_as(eps, spec, "first")
    assert raw is eps and {r.at for r in first.rise_rules.values()} == {"first"}
    with pytest.raises(AnalysisError, match="unknown rise reading 'median'; valid: recipe, first, smoothed"):
        read_as(eps, spec, "median")


def test_the_reading_the_published_rises_were_made_with_fits_them_and_the_recipes_does_not(spec) -> None:
    """Published rises dated at the first of the 3 tests: the "first" reading fits them exactly at the
    threshold they were made at, and no threshold makes the recipe's reading fit all of them."""
    pub = published_cells(read_published())
    for v, slope in SLOPES.items():
        sel = (pub["variant"] == v) & (pub["env"] == "pendulum") & (pub["metric"] == "rise")
        first = rise_at(slope, TRUE) - 60.0
        pub.loc[sel, ["mean", "ci"]] = [first, 0.03 * first]
    study = reading_study(episodes(), spec, pub, resamples=20)["pendulum"]
    assert list(study) == list(RISE_READINGS)
    assert study["first"].plateau[0] <= TRUE <= study["first"].plateau[1]
    assert study["first"].fit_inferred.rms_log == pytest.approx(0.0, abs=1e-12)
    assert study["recipe"].fit_inferred.rms_log > 0.01 and study["smoothed"].fit_inferred.rms_log > 0.01

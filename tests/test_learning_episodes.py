"""End performance read from the test episodes and from the learning episodes (analysis/learning_episodes.py),
on runs whose every return is chosen, so each number is known by hand."""

from __future__ import annotations

import json
import math

import numpy as np
import pandas as pd
import pytest

from lqrrepro.analysis.compare import read_published
from lqrrepro.analysis.learning_episodes import (
    cell_end_readings,
    identical_tests,
    latest_diagnostics,
    run_end_readings,
    seed_effects,
)
from lqrrepro.analysis.stats import published_cells, sd_from_half_width


def _run(key: str, seed: int, tests: list[float], learning: list[float | None] | None):
    eps = pd.DataFrame({"run_key": key, "test_index": range(len(tests)), "return": tests})
    run = {"run_key": key, "variant": "DQN", "env": "pendulum", "seed": seed}
    diag = {} if learning is None else {"learning_returns": learning}
    return eps, run, diag


def _frames(*made):
    eps = pd.concat([m[0] for m in made], ignore_index=True)
    runs = pd.DataFrame([m[1] for m in made])
    return eps, runs, {m[1]["run_key"]: m[2] for m in made}


def test_each_run_is_read_from_the_last_tenth_of_either_kind_of_episode() -> None:
    # 20 tests (the last 2 count) and 100 learning episodes (the last 10 count)
    tests = [-900.0] * 18 + [-700.0, -740.0]
    learning = [None] * 5 + [-2000.0] * 85 + [-710.0 + i for i in range(10)]
    eps, runs, diag = _frames(_run("a", 0, tests, learning), _run("b", 1, tests, None))
    per = run_end_readings(eps, runs, diag).set_index(["run_key", "reading"])
    assert per.loc[("a", "tests"), "end"] == -720.0 and per.loc[("a", "tests"), "episodes"] == 2
    assert per.loc[("a", "tests"), "noise"] == pytest.approx(np.std([-700, -740], ddof=1) / math.sqrt(2))
    assert (
        per.loc[("a", "learning"), "end"] == pytest.approx(-705.5)
        and per.loc[("a", "learning"), "episodes"] == 10
    )
    # a run made before the learning returns were kept has the test reading only
    assert ("b", "tests") in per.index and ("b", "learning") not in per.index
    # an unknown return among the last tenth leaves the run without a learning reading
    eps, runs, diag = _frames(_run("c", 0, tests, [-800.0] * 95 + [None] + [-700.0] * 4))
    assert set(run_end_readings(eps, runs, diag)["reading"]) == {"tests"}


def test_a_cell_under_each_reading_against_the_published_one() -> None:
    pub = published_cells(read_published())  # DQN pendulum end: -802 ± 3.5, n = 20
    made = [
        _run(f"k{s}", s, [-850.0] * 9 + [end_test], [-900.0] * 90 + [end_learning] * 10)
        for s, (end_test, end_learning) in enumerate([(-700.0, -800.0), (-900.0, -802.0), (-800.0, -804.0)])
    ]
    cells = cell_end_readings(run_end_readings(*_frames(*made)), pub).set_index("reading")
    assert list(cells.index) == ["tests", "learning"]  # the recipe's reading first
    tests, learning = cells.loc["tests"], cells.loc["learning"]
    assert tests["n"] == learning["n"] == 3 and tests["episodes"] == 1 and learning["episodes"] == 10
    assert tests["mean"] == pytest.approx(-800.0) and tests["sd"] == pytest.approx(100.0)
    assert learning["mean"] == pytest.approx(-802.0) and learning["sd"] == pytest.approx(2.0)
    assert tests["paper_sd"] == pytest.approx(sd_from_half_width(3.5, 20))
    # compare's rule: |-800 - -802| <= sqrt(ci^2 + 3.5^2) for both; the tests' seeds scatter far wider
    assert bool(tests["consistent"]) and bool(learning["consistent"])
    assert tests["spread_p"] < 0.001 < 0.3 < learning["spread_p"]


def test_only_runs_with_both_readings_enter_a_cell() -> None:
    pub = published_cells(read_published())
    eps, runs, diag = _frames(_run("x", 0, [-700.0] * 10, [-705.0] * 100), _run("y", 1, [-800.0] * 10, None))
    cells = cell_end_readings(run_end_readings(eps, runs, diag), pub)
    assert cells["n"].tolist() == [1, 1] and cells["mean"].tolist() == [-700.0, -705.0]


def test_the_latest_attempts_diagnostics_and_identical_tests() -> None:
    rows = [
        {"run_key": "a", "attempt": 2, "data": json.dumps({"learning_returns": [1.0]})},
        {"run_key": "a", "attempt": 1, "data": json.dumps({"learning_returns": [0.0]})},
        {"run_key": "b", "attempt": 1, "data": {"gain_distance": [3.0]}},
    ]
    assert latest_diagnostics(rows) == {"a": {"learning_returns": [1.0]}, "b": {"gain_distance": [3.0]}}
    ours = pd.DataFrame(
        {"run_key": ["a", "a", "b", "c"], "test_index": [0, 1, 0, 0], "return": [1.0, 2.0, 3.0, 4.0]}
    )
    ref = pd.DataFrame(
        {"run_key": ["a", "a", "b"], "test_index": [0, 1, 0], "return": [1.0, 2.0, 3.0 + 1e-12]}
    )
    same = identical_tests(ours, ref).set_index("run_key")
    assert (
        same.loc["a"].tolist() == [2, True] and same.loc["b"].tolist() == [1, False] and "c" not in same.index
    )


def test_the_seed_effect_is_scipys_one_way_anova_of_the_averaged_episodes() -> None:
    from scipy.stats import f_oneway

    rng = np.random.default_rng(0)
    groups = {"s0": rng.normal(-720, 30, 10), "s1": rng.normal(-760, 30, 10), "s2": rng.normal(-700, 30, 10)}
    made = [_run(k, i, list(np.r_[np.full(90, -2000.0), g]), None) for i, (k, g) in enumerate(groups.items())]
    effects = seed_effects(run_end_readings(*_frames(*made)))
    assert len(effects) == 1
    e = effects.iloc[0]
    anova = f_oneway(*groups.values())
    assert (e["n"], e["episodes"]) == (3, 10)
    assert e["f"] == pytest.approx(anova.statistic) and e["p"] == pytest.approx(anova.pvalue)
    assert e["sd"] == pytest.approx(np.std([g.mean() for g in groups.values()], ddof=1))


def test_learning_episodes_read_as_table_1_reads_tests() -> None:
    """Episodes of 100 steps at 0.03 s: the third of 3 returns over -1000 in a row ends at 6 x 3 s."""
    from lqrrepro.analysis.learning_episodes import learning_episode_frame
    from lqrrepro.analysis.stats import RiseRule, run_summaries

    returns = [-3000.0, -900.0, -1200.0, -950.0, -940.0, -930.0] + [-720.0] * 4
    runs = pd.DataFrame([{"run_key": "a", "variant": "DQN", "env": "pendulum", "seed": 0},
                         {"run_key": "b", "variant": "DQN", "env": "pendulum", "seed": 1},
                         {"run_key": "c", "variant": "DQN", "env": "flyer", "seed": 0}])  # fmt: skip
    diagnostics = {
        "a": {"learning_returns": returns},  # made before the lengths were kept: the task's full length
        "b": {"learning_returns": returns, "learning_episode_steps": [100] * 5 + [50] * 5},
        "c": {"learning_returns": [1.0, None]},  # an unknown return: left out
    }
    frame = learning_episode_frame(runs, diagnostics, {"pendulum": 0.03, "flyer": 0.05}, {"pendulum": 100})
    assert sorted(frame["run_id"].unique()) == ["a", "b"]
    a = frame[frame["run_id"] == "a"]
    assert a["learning_time"].tolist() == pytest.approx([3.0 * (i + 1) for i in range(10)])
    b = frame[frame["run_id"] == "b"]
    assert b["learning_time"].iloc[-1] == pytest.approx(0.03 * 750)
    summary = run_summaries(frame, {"pendulum": RiseRule(-1000.0)}, {"pendulum": 30.0}).set_index("run_id")
    assert summary.loc["a", "rise"] == pytest.approx(
        18.0
    )  # episodes 3-5 (from 0) over it: the 6th ends at 18 s
    assert summary.loc["a", "end"] == -720.0  # the last tenth of 10: one episode


def test_table_1_both_ways_reads_each_kind_of_episode_with_the_same_rule() -> None:
    from lqrrepro.analysis.learning_episodes import learning_episode_frame, render_both_ways, table_both_ways
    from lqrrepro.analysis.table import table_spec
    from lqrrepro.recipe import load_recipe

    spec = table_spec(load_recipe("paper"))  # pendulum: threshold -1000, run length 2730 s
    runs = pd.DataFrame(
        [{"run_key": f"r{s}", "variant": "DQN", "env": "pendulum", "seed": s} for s in range(3)]
    )
    # learning episodes of 3 s: over -1000 from episode 100 (from 0) on: the third in a row ends at 309 s
    diagnostics = {f"r{s}": {"learning_returns": [-3000.0] * 100 + [-800.0 - s] * 810} for s in range(3)}
    learning = learning_episode_frame(runs, diagnostics, {"pendulum": 0.03}, {"pendulum": 100})
    # greedy tests every 30 s: over -1000 from the 5th on (the third in a row at 210 s)
    tests = pd.DataFrame([
        {"run_id": f"r{s}", "variant": "DQN", "env": "pendulum", "seed": s, "test_index": k,
         "learning_time": 30.0 * k, "return": -3000.0 if k < 5 else -700.0 - s, "steps": 100}
        for s in range(3) for k in range(91)
    ])  # fmt: skip
    both = table_both_ways(tests, learning, spec, published_cells(read_published())).set_index("metric")
    assert both.loc["rise", "tests_mean"] == pytest.approx(210.0)
    assert both.loc["rise", "learning_mean"] == pytest.approx(309.0)
    assert both.loc["end", "tests_mean"] == pytest.approx(-701.0) and both.loc[
        "end", "learning_mean"
    ] == pytest.approx(-801.0)
    assert both.loc["end", "paper_mean"] == -802.0 and both.loc["end", "learning_verdict"] == "yes"
    assert both.loc["end", "tests_verdict"] == "no"
    md = render_both_ways(both.reset_index())
    assert md[2].startswith("| DQN | pendulum swing-up | rise time | 3 | 210 ± 0 |")


def test_the_reproduction_page_shows_the_end_read_both_ways_or_that_no_run_kept_them() -> None:
    from test_thresholds import episodes

    from lqrrepro.analysis.learning_episodes import render_end_readings
    from lqrrepro.analysis.reproduction import render_page, reproduction
    from lqrrepro.analysis.table import table_spec
    from lqrrepro.recipe import load_recipe

    pub = published_cells(read_published())
    rep = reproduction(episodes(seeds=2), table_spec(load_recipe("paper")), pub, range(5), resamples=20)
    section = (
        render_page(rep, source="`t/`").split("## The end from the learning episodes")[1].split("## ")[0]
    )
    assert "No run in has kept its learning episodes' returns yet" in section
    made = [_run(f"k{s}", s, [-800.0] * 10, [-805.0 - s] * 100) for s in range(2)]
    lines = render_end_readings(cell_end_readings(run_end_readings(*_frames(*made)), pub))
    section = render_page(rep, source="`t/`", learning_end=lines).split(
        "## The end from the learning episodes"
    )[1]
    assert "| DQN | pendulum swing-up | learning | 2 | 10 | -805.5 ± 6.4 |" in section
    assert "No run in has kept" not in section.split("## ")[0]

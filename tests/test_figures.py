"""Figures 1-3 checked from the matplotlib objects, and the files the command writes."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from analysis_helpers import fill_store, write_recipe
from scipy import stats as sps
from typer.testing import CliRunner

from lqrrepro.analysis.figures import (
    ACTION_AXES_LABEL,
    OTHER_SEEDS_ALPHA,
    VARIANT_COLORS,
    FlyerGeometry,
    figure_flight_paths,
    figure_learning_curves,
    figure_state_evolution,
    learning_curves,
    moving_average,
    trace_arrays,
)
from lqrrepro.analysis.stats import PAPER_VARIANTS, AnalysisError
from lqrrepro.cli import app
from lqrrepro.recipe import load_recipe

THRESHOLDS = {"pendulum": -1000.0, "cartpole": -400.0, "flyer": -10.0}


def _episodes(variants: list[str], envs: list[str], seeds: int = 3, tests: int = 30) -> pd.DataFrame:
    rows = []
    run_id = 0
    for v in variants:
        for e in envs:
            for s in range(seeds):
                run_id += 1
                for i in range(tests):
                    rows.append((run_id, v, e, s, i, 10.0 * i, THRESHOLDS[e] * (2 - i / tests) + s))
    return pd.DataFrame(
        rows, columns=["run_id", "variant", "env", "seed", "test_index", "learning_time", "return"]
    )


def test_moving_average_is_trailing_over_ten() -> None:
    x = np.arange(15, dtype=float)
    y = moving_average(x)
    assert y[0] == 0.0 and y[3] == pytest.approx(1.5) and y[9] == pytest.approx(4.5)
    assert y[14] == pytest.approx(np.mean(x[5:15]))


def test_learning_curve_mean_and_ci_by_hand() -> None:
    eps = pd.DataFrame(
        {
            "run_id": [1, 1, 1, 2, 2, 2, 3, 3, 3],
            "variant": ["DQN"] * 9,
            "env": ["pendulum"] * 9,
            "seed": [0, 0, 0, 1, 1, 1, 2, 2, 2],
            "test_index": [0, 1, 2] * 3,
            "learning_time": [0.0, 3.0, 6.0] * 3,
            "return": [-10.0, -8.0, -6.0, -20.0, -10.0, -6.0, -30.0, -12.0, -6.0],
        }
    )
    c = learning_curves(eps).set_index("time")
    assert c.index.tolist() == [0.0, 3.0, 6.0]
    # at t=3 the smoothed returns are (-10-8)/2, (-20-10)/2, (-30-12)/2 = -9, -15, -21
    v = np.array([-9.0, -15.0, -21.0])
    half = sps.t.ppf(0.975, 2) * v.std(ddof=1) / math.sqrt(3)
    assert c.loc[3.0, "mean"] == pytest.approx(-15.0)
    assert c.loc[3.0, "hi"] - c.loc[3.0, "mean"] == pytest.approx(half)
    assert c.loc[3.0, "n"] == 3


def test_curves_interpolate_runs_with_different_test_times_without_extrapolating() -> None:
    eps = pd.DataFrame(
        {
            "run_id": [1, 1, 2, 2, 2],
            "variant": ["DQN"] * 5,
            "env": ["flyer"] * 5,
            "seed": [0, 0, 1, 1, 1],
            "test_index": [0, 1, 0, 1, 2],
            "learning_time": [0.0, 10.0, 0.0, 4.0, 20.0],
            "return": [0.0, 10.0, 0.0, 0.0, 0.0],
        }
    )
    c = learning_curves(eps, window=1).set_index("time")
    assert c.loc[4.0, "mean"] == pytest.approx((4.0 + 0.0) / 2) and c.loc[4.0, "n"] == 2
    assert c.loc[20.0, "n"] == 1 and c.loc[20.0, "mean"] == 0.0


def test_figure_3_panels_lines_legends_and_thresholds() -> None:
    variants = list(PAPER_VARIANTS)
    envs = ["pendulum", "cartpole", "flyer"]
    curves = learning_curves(_episodes(variants, envs, seeds=2, tests=12))
    fig = figure_learning_curves(curves, THRESHOLDS, envs, variants)
    axes = fig.get_axes()
    assert len(axes) == 6  # three tasks x (DQN, DDPG)
    for i, env in enumerate(envs):
        for j, fam, n in ((0, "DQN", 7), (1, "DDPG", 5)):
            ax = axes[2 * i + j]
            assert env.replace("cartpole", "cart-pole")[:4] in ax.get_title() and fam in ax.get_title()
            lines = ax.get_lines()
            assert len(lines) == n + 1  # one mean per variant and the threshold
            threshold = [ln for ln in lines if ln.get_label() == "threshold"]
            assert len(threshold) == 1 and set(threshold[0].get_ydata()) == {THRESHOLDS[env]}
            labels = [ln.get_label() for ln in lines if ln.get_label() != "threshold"]
            assert labels == [v for v in variants if v.split("-")[0] == fam]
            for ln in lines:
                if ln.get_label() in VARIANT_COLORS:
                    assert ln.get_color() == VARIANT_COLORS[ln.get_label()]
            assert ax.get_xlabel() == "learning time (s)" and ax.get_ylabel() == "test return"
            assert len(ax.collections) == n  # the CI bands
    legends = [ax.get_legend() for ax in axes if ax.get_legend() is not None]
    assert len(legends) == 2
    assert [t.get_text() for t in legends[0].get_texts()][:7] == variants[:7]


def test_one_family_gives_one_column() -> None:
    curves = learning_curves(_episodes(["DDPG", "DDPG-LQR-IA"], ["flyer"]))
    fig = figure_learning_curves(curves, THRESHOLDS)
    assert len(fig.get_axes()) == 1 and len(fig.get_axes()[0].get_lines()) == 3


def test_state_evolution_states_solid_actions_dashed() -> None:
    T = 50
    rng = np.random.default_rng(0)
    trace = {"obs": rng.normal(size=(T + 1, 6)).tolist(), "action": rng.normal(size=(T, 2)).tolist()}
    arrays = {"DQN": trace_arrays(trace), "DQN-LQR-IA": trace_arrays(trace)}
    fig = figure_state_evolution(arrays, control_step=0.05)
    states = [ax for ax in fig.get_axes() if ax.get_label() != ACTION_AXES_LABEL]
    actions = [ax for ax in fig.get_axes() if ax.get_label() == ACTION_AXES_LABEL]
    assert len(states) == 2 and len(actions) == 2  # one panel per variant, actions on a twin scale
    for ax, twin, v in zip(states, actions, arrays, strict=True):
        assert [ln.get_linestyle() for ln in ax.get_lines()] == ["-"] * 6
        assert [ln.get_linestyle() for ln in twin.get_lines()] == ["--"] * 2
        assert v in ax.get_title() and ax.get_xlabel() == "time in episode (s)"
        assert ax.get_lines()[0].get_xdata()[-1] == pytest.approx(T * 0.05)
        assert twin.get_ylim() == actions[0].get_ylim()
    assert "state" in states[0].get_ylabel() and "action" in actions[-1].get_ylabel()
    assert len(fig.legends) == 1  # one legend beside both panels, off the data
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    assert labels[0] == "$x$ (m)" and labels[-1] == "$a_R$ (N)" and len(labels) == 8


def test_trace_arrays_from_the_store_frame_drops_the_padding() -> None:
    frame = pd.DataFrame(
        {"step": [0, 1, 2], "obs_0": [1.0, 2.0, 3.0], "obs_1": [0.0, 0.0, 0.0], "action_0": [0.5, 0.6, None]}
    )
    obs, action = trace_arrays(frame)
    assert obs.shape == (3, 2) and action.shape == (2, 1)
    with pytest.raises(AnalysisError, match="'obs' and 'action'"):
        trace_arrays({"reward": [1.0]})


def _flyer_trace(variant: str, env: str, seed: int) -> dict[str, list]:
    T = 40
    t = np.arange(T + 1) * 0.05
    obs = np.stack([-0.4 * np.exp(-t), -0.4 * np.exp(-t), 0.1 * np.sin(t), 0 * t, 0 * t, 0 * t], axis=1)
    return {"obs": obs.tolist(), "action": np.full((T, 2), 0.01 * (seed + 1)).tolist(), "reward": [0.0] * T}


GEOMETRY = FlyerGeometry(area=1.0, obstacle=True, obstacle_low=(-0.4, -0.3), obstacle_high=(0.1, -0.2),
                         start=(-0.4, -0.4), capture_half_width=(0.1, 0.1), control_step=0.05,
                         steps_per_episode=400)  # fmt: skip


def test_flight_paths_to_scale_with_slab_start_goal_and_how_each_ended() -> None:
    t = np.linspace(0, 1, 401)[:, None]
    home = np.hstack([-0.4 + 0.4 * t, -0.4 + 0.4 * t**0.5])  # 400 steps, ends at the goal
    gone = np.array([[-0.4, -0.4], [-0.7, -0.7], [-1.0, -1.0]])  # 2 steps: left the area
    paths = {"DQN": {0: gone, 1: home}, "DQN-LQR-IA": {0: home}, "DDPG-LQR-IA": {1: home}}
    fig = figure_flight_paths(paths, GEOMETRY, seed=0)
    axes = fig.axes
    assert len(axes) == 4, "two rows (DQN pair, DDPG pair), two columns"
    titles = [ax.get_title() for ax in axes]
    assert titles[0] == "DQN: left the area after 0.1 s"
    assert titles[1] == "DQN-LQR-IA: 0.00 m from the goal at 20 s"
    assert titles[2] == "DDPG: no trace of seed 0" and titles[3] == "DDPG-LQR-IA: no trace of seed 0"
    for ax in axes:
        assert ax.get_xlim() == (-1.0, 1.0) and ax.get_ylim() == (-1.0, 1.0)
        assert ax.get_aspect() == 1.0, "x and y to the same scale"
        slab = [p for p in ax.patches if p.get_facecolor()[3] > 0]
        assert len(slab) == 1 and slab[0].get_xy() == (-0.4, -0.3)
        assert (slab[0].get_width(), slab[0].get_height()) == pytest.approx((0.5, 0.1))
    lines = axes[0].get_lines()
    chosen = [ln for ln in lines if ln.get_color() == VARIANT_COLORS["DQN"] and ln.get_alpha() is None
              and len(ln.get_xdata()) == 3]  # fmt: skip
    others = [ln for ln in lines if ln.get_alpha() == OTHER_SEEDS_ALPHA]
    assert len(chosen) == 1 and len(others) == 1 and len(others[0].get_xdata()) == 401
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    assert {"slab", "start", "goal", "LQR capture region", "other seeds"} <= set(labels)
    with pytest.raises(AnalysisError, match="no flight paths to draw"):
        figure_flight_paths({"DQN-LQR": {0: home}}, GEOMETRY, seed=0)


def test_figures_command_files_and_the_report_that_includes_them(tmp_path: Path) -> None:
    import shutil

    from analysis_helpers import run_pdflatex
    from test_table import synthetic_returns

    paper = tmp_path / "paper"
    paper.mkdir()
    shutil.copy(Path(__file__).resolve().parent.parent / "paper" / "reproduction.tex", paper)
    run_pdflatex(paper, "reproduction.tex")  # nothing generated yet: boxes that say what to run

    variants = ("DQN", "DQN-LQR-IA", "DDPG", "DDPG-LQR-IA")
    recipe = write_recipe(tmp_path, "figs", variants, 2)
    url = f"sqlite:///{tmp_path / 'f.db'}"
    fill_store(url, load_recipe(recipe), synthetic_returns, _flyer_trace)
    out = paper / "figures"
    res = CliRunner().invoke(
        app, ["--db", url, "figures", "--recipe", str(recipe), "--out", str(out), "--seed", "1"]
    )
    assert res.exit_code == 0, res.output
    for stem in ("learning_curves", "flyer_state_dqn", "flyer_state_ddpg", "flyer_path"):
        for ext in ("pdf", "png"):
            path = out / f"{stem}.{ext}"
            assert path.stat().st_size > 5000, path
            assert str(path) in res.stdout
    assert (out / "learning_curves.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (out / "flyer_state_dqn.pdf").read_bytes()[:5] == b"%PDF-"

    for name, args in (("results.tex", ["table"]), ("comparison.tex", ["compare", "--format", "latex"])):
        res = CliRunner().invoke(app, ["--db", url, *args, "--recipe", str(recipe)])
        assert res.exit_code == 0, res.output
        (paper / name).write_text(res.stdout)
    pdf = run_pdflatex(paper, "reproduction.tex")
    assert pdf.stat().st_size > 50_000  # the figures are embedded

    res = CliRunner().invoke(
        app, ["--db", url, "figures", "--recipe", str(recipe), "--out", str(tmp_path / "f7"), "--seed", "7"]
    )
    assert res.exit_code == 0 and "skipped flyer_state_dqn: no finished flyer run with a trace" in res.output


def test_the_flight_path_geometry_is_the_recipes_flyer_section() -> None:
    from lqrrepro.analysis.figures import FlyerGeometry
    from lqrrepro.recipe import load_recipe

    recipe = load_recipe("paper", ["flyer.area=2.0", "flyer.capture.half_width=[0.3,0.2,0.2,0.5,0.5,1.0]"])
    g = FlyerGeometry.from_recipe(recipe)
    cfg = recipe.task("flyer")
    assert g.area == 2.0 and g.capture_half_width == (0.3, 0.2) and g.obstacle == cfg.obstacle
    assert g.start == (cfg.start[0], cfg.start[1]) and g.steps_per_episode == cfg.steps_per_episode


def test_a_tasks_panels_share_the_narrower_familys_y_range_and_say_what_leaves_it() -> None:
    """DDPG's early means far below DQN's (the cart-pole's, near -26 000) leave the shared axis, noted."""
    eps = _episodes(["DQN", "DDPG"], ["cartpole"], seeds=2, tests=12)
    ddpg = eps["variant"] == "DDPG"
    eps.loc[ddpg & (eps["test_index"] == 0), "return"] = -26_000.0
    fig = figure_learning_curves(learning_curves(eps, window=1), THRESHOLDS)
    dqn_ax, ddpg_ax = fig.get_axes()
    assert dqn_ax.get_ylim() == ddpg_ax.get_ylim()
    low, high = dqn_ax.get_ylim()
    assert -26_000 < low < -800 - 1 and high > -400
    assert [t.get_text() for t in ddpg_ax.texts] == ["means below the axis, down to -26,000"]
    assert len(dqn_ax.texts) == 0

"""The paper's figures from our runs: Figure 3 (learning curves), Figures 1-2 (2d-flyer state evolution)
and the 2d flyer's flight paths (:func:`figure_flight_paths`: the x-y path of each variant's last test
episode around the slab, drawn to scale).

The curve statistics (:func:`learning_curves`) are pure frame functions; the ``figure_*`` functions build
matplotlib ``Figure`` objects (Agg, no pyplot state) and return them, so tests can inspect panels and
lines; the commands write them (``commands/figures.py``: PDF and PNG). Every variant has one colour
(:data:`VARIANT_COLORS`) in every figure.

Learning curves
    Per run, the test returns in test order are smoothed by a trailing moving average over 10 test
    episodes (fewer at the start), then interpolated linearly onto a common grid of learning times (the
    union of the runs' test times, thinned to at most ``max_points``; for the fixed-length pendulum and
    cart-pole episodes these are the test times themselves). A run contributes only inside its own time
    span (no extrapolation). At each grid time: the mean over seeds and the 95 % Student-t interval
    (``stats.mean_ci``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch, Rectangle

from lqrrepro.analysis.stats import (
    MOVING_AVERAGE,
    PAPER_VARIANTS,
    AnalysisError,
    column_mean_ci,
    family,
    moving_average,
)
from lqrrepro.analysis.table import ENV_TITLES
from lqrrepro.envs.registry import order_envs
from lqrrepro.recipe import FlyerConfig, Recipe

TEXT_WIDTH_IN = 7.0
"the full text width of a two-column paper, inches"

VARIANT_COLORS: dict[str, str] = {
    "DQN": "#000000",
    "DQN-LQR": "#1f77b4",
    "DQN-LQR-A": "#2ca02c",
    "DQN-LQR-IA": "#d62728",
    "DQN-LQR-LD": "#9467bd",
    "DQN-LQR-A-LD": "#8c564b",
    "DQN-LQR-IA-LD": "#e377c2",
    "DDPG": "#7f7f7f",
    "DDPG-LQR": "#17becf",
    "DDPG-LQR-IA": "#ff7f0e",
    "DDPG-LQR-LD": "#bcbd22",
    "DDPG-LQR-IA-LD": "#393b79",
}
"one colour per variant, used in every figure"

FLYER_STATE_LABELS = (
    "$x$ (m)",
    "$y$ (m)",
    r"$\theta$ (rad)",
    r"$\dot x$ (m/s)",
    r"$\dot y$ (m/s)",
    r"$\dot\theta$ (rad/s)",
)
FLYER_ACTION_LABELS = ("$a_L$ (N)", "$a_R$ (N)")
QUANTITY_COLORS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f")
"colours of the state / action components in the state-evolution panels (same in every panel)"

ACTION_AXES_LABEL = "actions"
"the label of the right-hand (action) axes of a state-evolution panel"

_RC = {
    "font.size": 8,
    "axes.titlesize": 8,
    "axes.labelsize": 8,
    "legend.fontsize": 7,
    "xtick.labelsize": 7,
    "ytick.labelsize": 7,
    "lines.linewidth": 1.0,
}


def variant_color(variant: str) -> str:
    """The variant's colour (a stable grey for names outside the twelve)."""
    return VARIANT_COLORS.get(variant, "#999999")


# --------------------------------------------------------------------------------------------
# Curve statistics.
# --------------------------------------------------------------------------------------------


def _grid(times: Sequence[np.ndarray], max_points: int) -> np.ndarray:
    union = np.unique(np.concatenate([t for t in times if t.size]))
    if union.size <= max_points:
        return union
    return np.linspace(union[0], union[-1], max_points)


def learning_curves(
    episodes: pd.DataFrame,
    window: int = MOVING_AVERAGE,
    max_points: int = 400,
) -> pd.DataFrame:
    """Mean and 95 % CI over seeds of the smoothed test return against learning time.

    ``episodes`` has columns run_id, variant, env, test_index, learning_time, return. Returns a frame with
    columns variant, env, time, mean, lo, hi, n (seeds contributing at that time); lo = hi = mean where
    n < 2.
    """
    parts: list[pd.DataFrame] = []
    for (variant, env), g in episodes.groupby(["variant", "env"], sort=False):
        runs = []
        for _, r in g.groupby("run_id", sort=True):
            r = r.sort_values("test_index")
            smooth = moving_average(r["return"].to_numpy(float), window)
            runs.append((r["learning_time"].to_numpy(float), smooth))
        grid = _grid([t for t, _ in runs], max_points)
        ys = np.full((len(runs), grid.size), np.nan)
        for k, (t, y) in enumerate(runs):
            inside = (grid >= t[0]) & (grid <= t[-1])
            ys[k, inside] = np.interp(grid[inside], t, y)
        mean, ci, n = column_mean_ci(ys)
        half = np.where(n >= 2, ci, 0.0)  # one seed: a band of no width
        frame = pd.DataFrame({"variant": variant, "env": env, "time": grid, "mean": mean, "n": n})
        frame["lo"], frame["hi"] = mean - half, mean + half
        parts.append(frame.loc[n > 0, ["variant", "env", "time", "mean", "lo", "hi", "n"]])
    if not parts:
        return pd.DataFrame(columns=["variant", "env", "time", "mean", "lo", "hi", "n"])
    return pd.concat(parts, ignore_index=True)


# --------------------------------------------------------------------------------------------
# Figure 3.
# --------------------------------------------------------------------------------------------


def _ordered(names: Sequence[str], order: Sequence[str]) -> list[str]:
    pos = {v: i for i, v in enumerate(order)}
    return sorted(dict.fromkeys(names), key=lambda v: (pos.get(v, len(pos)), v))


def figure_learning_curves(
    curves: pd.DataFrame,
    thresholds: Mapping[str, float],
    envs: Sequence[str] | None = None,
    variants: Sequence[str] | None = None,
) -> Figure:
    """Figure 3: one row per task, DQN family left and DDPG family right (only families present).

    Each panel: per variant the mean (line, labelled with the variant) and 95 % CI (shaded); a dotted
    horizontal line at the task's rise threshold (labelled ``threshold``). x: learning time (s), y: test
    return (10-episode moving average). A task's panels share one y-range, so the families read on one
    scale: the range of the family whose means and threshold span the least (its own range padded). Means
    of the other family that fall below it leave the axis, and the panel says how low they went; wide early
    CI bands are clipped alike.
    """
    envs = [e for e in (envs or order_envs(curves["env"])) if e in set(curves["env"])]
    variants = _ordered(variants or list(curves["variant"].unique()), PAPER_VARIANTS)
    families = list(dict.fromkeys(family(v) for v in variants if v in set(curves["variant"])))
    if not envs or not families:
        raise AnalysisError("no learning-curve data to plot (no finished test episodes in the selection)")
    with style():
        fig = Figure(figsize=(TEXT_WIDTH_IN, 2.2 * len(envs) + 0.3), layout="constrained")
        axes = fig.subplots(len(envs), len(families), squeeze=False)
        for i, env in enumerate(envs):
            spans: dict[int, tuple[float, float]] = {}  # per panel: its means and the threshold
            for j, fam in enumerate(families):
                ax: Axes = axes[i][j]
                shown: list[float] = []
                for v in variants:
                    if family(v) != fam:
                        continue
                    c = curves[(curves["variant"] == v) & (curves["env"] == env)]
                    if c.empty:
                        continue
                    color = variant_color(v)
                    ax.fill_between(c["time"], c["lo"], c["hi"], color=color, alpha=0.12, linewidth=0)
                    ax.plot(c["time"], c["mean"], color=color, label=v)
                    shown.extend(np.asarray(c["mean"], dtype=float)[np.isfinite(c["mean"])])
                if env in thresholds:
                    ax.axhline(thresholds[env], color="0.3", linestyle=":", linewidth=0.8, label="threshold")
                    shown.append(float(thresholds[env]))
                if shown:
                    spans[j] = (min(shown), max(shown))
                ax.set_title(f"{ENV_TITLES.get(env, env)}, {fam}")
                ax.set_xlabel("learning time (s)")
                ax.set_ylabel("test return")
                ax.grid(True, linewidth=0.3, alpha=0.5)
                if i == 0:
                    ax.legend(loc="lower right", ncol=2, frameon=False)
            if spans:
                low, high = min(spans.values(), key=lambda s: s[1] - s[0])
                high = max(s[1] for s in spans.values())
                pad = 0.15 * (high - low) if high > low else 1.0
                for j, (lowest, _) in spans.items():
                    ax = axes[i][j]
                    ax.set_ylim(low - pad, high + pad)
                    if lowest < low - pad:
                        # top left: where a curve that starts below the axis is not yet drawn
                        ax.text(0.02, 0.97, f"means below the axis, down to {lowest:,.0f}", va="top",
                                transform=ax.transAxes, fontsize="x-small", color="0.3")  # fmt: skip
    return fig


def figure_rise_vs_threshold(
    curves: pd.DataFrame,
    published: pd.DataFrame,
    env: str,
    marks: Mapping[str, float],
) -> Figure:
    """Each cell's mean rise time against the rise threshold (``thresholds.rise_curves``), one panel per
    family; the published rise of each variant as a short horizontal tick in its colour at the right
    edge, and a vertical line at each of ``marks`` (label -> threshold: the recipe's, the inferred).
    The threshold axis starts a little below where the first curve's mean rise reaches 1.5 times its value
    at the grid's lowest point (every run rising at its third test): below it the curves barely move, and
    a task's lowest return can lie far out (the cart-pole's near -73 000), which would squeeze the rest
    into a sliver."""
    c = curves[curves["env"] == env]
    variants = _ordered(list(c["variant"].unique()), PAPER_VARIANTS)
    families = list(dict.fromkeys(family(v) for v in variants))
    if not families:
        raise AnalysisError(f"no rise curves for {env} to plot")
    pub = published[(published["env"] == env) & (published["metric"] == "rise")].set_index("variant")
    styles = (("0.2", "--"), ("0.2", ":"), ("0.5", "-."))
    with style():
        fig = Figure(figsize=(TEXT_WIDTH_IN, 2.6), layout="constrained")
        axes = fig.subplots(1, len(families), squeeze=False, sharey=True)[0]
        shown = [float(x) for x in c["mean"] if x == x and x > 0]
        shown += [float(pub.loc[v, "mean"]) for v in variants if v in pub.index]
        x_range = _threshold_range(c, [t for t in marks.values() if t == t])
        for ax, fam in zip(axes, families, strict=True):
            for v in variants:
                if family(v) != fam:
                    continue
                g = c[c["variant"] == v]
                color = variant_color(v)
                ax.plot(g["threshold"], g["mean"], color=color, label=v, drawstyle="steps-post")
                if v in pub.index:
                    ax.plot([1.0], [float(pub.loc[v, "mean"])], marker="_", markersize=12, color=color,
                            transform=ax.get_yaxis_transform(), clip_on=False)  # fmt: skip
            for (label, t), (color, ls) in zip(marks.items(), styles, strict=False):
                if t == t:
                    ax.axvline(t, color=color, linestyle=ls, linewidth=0.8, label=f"{label} {t:.4g}")
            ax.set_yscale("log")
            if shown:
                ax.set_ylim(min(shown) / 1.3, max(shown) * 1.3)
            ax.set_xlim(*x_range)
            ax.set_title(f"{ENV_TITLES.get(env, env)}, {fam}")
            ax.set_xlabel("rise threshold (test return)")
            ax.grid(True, linewidth=0.3, alpha=0.5)
            ax.legend(loc="upper left", ncol=2, frameon=False)
        axes[0].set_ylabel("mean rise time (s); ticks at the right: paper")
    return fig


RISE_AXIS_START = 1.5
"the threshold axis starts where the first curve's mean rise reaches this many times its floor"


def _threshold_range(curves: pd.DataFrame, marks: Sequence[float]) -> tuple[float, float]:
    """(left, right) of the threshold axis: from where the first curve's mean rise reaches
    ``RISE_AXIS_START`` times its value at the grid's lowest point (and from the marks) to the grid's top,
    with a margin of a tenth of that span on the left and a twentieth on the right."""
    top = max([float(curves["threshold"].max()), *marks])
    starts = []
    for _, g in curves.groupby("variant"):
        g = g.sort_values("threshold")
        mean = g["mean"].to_numpy()
        risen = g["threshold"].to_numpy()[mean >= RISE_AXIS_START * mean[0]]
        starts.append(float(risen[0]) if risen.size else top)
    left = min([*starts, *marks, top])
    span = top - left if top > left else 1.0
    return left - 0.1 * span, top + 0.05 * span


# --------------------------------------------------------------------------------------------
# Figures 1 and 2.
# --------------------------------------------------------------------------------------------


def trace_arrays(trace: pd.DataFrame | Mapping[str, Sequence]) -> tuple[np.ndarray, np.ndarray]:
    """``(obs (T, n), action (T, m))`` from one episode's trace.

    Accepts the learner's dict (``{"obs": [[...], ...], "action": [[...], ...]}``) or the long frame of
    ``store.frames.traces`` for one episode (columns ``obs_0 .. obs_{n-1}``, ``action_0 ..``).
    """
    if isinstance(trace, pd.DataFrame):
        t = trace.sort_values("step") if "step" in trace.columns else trace

        def cols(prefix: str) -> np.ndarray:
            width = len(prefix) + 1
            names = [c for c in t.columns if str(c).startswith(prefix + "_") and str(c)[width:].isdigit()]
            names.sort(key=lambda c: int(str(c)[width:]))
            if not names and prefix in t.columns:
                return t[[prefix]].to_numpy(float)
            return t[names].dropna(how="all").to_numpy(float)

        obs, action = cols("obs"), cols("action")
    else:
        if "obs" not in trace or "action" not in trace:
            raise AnalysisError(f"a trace needs 'obs' and 'action'; found {', '.join(map(str, trace))}")
        obs, action = np.asarray(trace["obs"], dtype=float), np.asarray(trace["action"], dtype=float)
    if obs.ndim == 1:
        obs = obs[:, None]
    if action.ndim == 1:
        action = action[:, None]
    if obs.size == 0 or action.size == 0:
        raise AnalysisError("the trace has no obs or no action steps")
    return obs, action


def figure_state_evolution(
    traces: Mapping[str, tuple[np.ndarray, np.ndarray]],
    control_step: float,
    state_labels: Sequence[str] = FLYER_STATE_LABELS,
    action_labels: Sequence[str] = FLYER_ACTION_LABELS,
    title: str = "2d flyer",
) -> Figure:
    """Figures 1-2: one panel per variant (in the given order), states solid and actions dashed.

    Each panel is an axes for the states (left scale) with a twin axes for the actions (right scale,
    labelled :data:`ACTION_AXES_LABEL`, the same limits in every panel).

    ``traces`` maps a variant to ``(obs (T, n), action (T, m))`` of one test episode. The x axis is time
    within the episode (s), ``step * control_step``; the panel title names the variant in its colour.
    Every state and action component keeps its colour across panels.
    """
    if not traces:
        raise AnalysisError("no traces to plot")
    with style():
        fig = Figure(figsize=(TEXT_WIDTH_IN, 2.4), layout="constrained")
        axes = fig.subplots(1, len(traces), squeeze=False, sharey=True)[0]
        twins = []
        for ax, (variant, (obs, action)) in zip(axes, traces.items(), strict=True):
            t_obs = np.arange(obs.shape[0]) * control_step
            t_act = np.arange(action.shape[0]) * control_step
            for k in range(obs.shape[1]):
                label = state_labels[k] if k < len(state_labels) else f"state {k}"
                ax.plot(t_obs, obs[:, k], color=QUANTITY_COLORS[k % len(QUANTITY_COLORS)], label=label)
            # actions are ~100x smaller than the states: their own scale on the right
            twin = ax.twinx()
            twin.set_label(ACTION_AXES_LABEL)
            for k in range(action.shape[1]):
                label = action_labels[k] if k < len(action_labels) else f"action {k}"
                c = QUANTITY_COLORS[(obs.shape[1] + k) % len(QUANTITY_COLORS)]
                twin.plot(t_act, action[:, k], color=c, linestyle="--", label=label)
            twins.append(twin)
            ax.set_title(f"{title}, {variant}", color=variant_color(variant))
            ax.set_xlabel("time in episode (s)")
            ax.grid(True, linewidth=0.3, alpha=0.5)
        low = min(t.get_ylim()[0] for t in twins)
        high = max(t.get_ylim()[1] for t in twins)
        for t in twins:
            t.set_ylim(low, high)
        for t in twins[:-1]:
            t.tick_params(right=False, labelright=False)
        axes[0].set_ylabel("state (solid)")
        twins[-1].set_ylabel("action (dashed)")
        handles, labels = axes[-1].get_legend_handles_labels()
        twin_handles, twin_labels = twins[-1].get_legend_handles_labels()
        fig.legend(handles + twin_handles, labels + twin_labels, loc="outside right center", frameon=False)
    return fig


def last_test_trace(traces: pd.DataFrame, variant: str, env: str, seed: int) -> pd.DataFrame:
    """The trace rows of the last stored test episode of (variant, env, seed) (long frame of ``traces``)."""
    g = traces[(traces["variant"] == variant) & (traces["env"] == env) & (traces["seed"] == seed)]
    if g.empty:
        raise AnalysisError(
            f"no stored trace for {variant} on {env}, seed {seed}; finish that run or pick another --seed"
        )
    last = g["test_index"].max()
    return g[g["test_index"] == last]


# --------------------------------------------------------------------------------------------
# The flight path.
# --------------------------------------------------------------------------------------------

OTHER_SEEDS_ALPHA = 0.35
"opacity of the other seeds' paths in the flight-path panels"
FLIGHT_PAIRS: tuple[tuple[str, str], ...] = (("DQN", "DQN-LQR-IA"), ("DDPG", "DDPG-LQR-IA"))
"the rows of the flight-path figure: the pairs of the paper's Figures 1 and 2"


@dataclass(frozen=True)
class FlyerGeometry:
    """What the flight-path panels draw to scale, in metres (from the recipe's ``[flyer]`` section)."""

    area: float
    "the episode ends when |x| or |y| reaches it"
    obstacle: bool
    obstacle_low: tuple[float, float]
    obstacle_high: tuple[float, float]
    start: tuple[float, float]
    "the test episodes' start (x, y)"
    capture_half_width: tuple[float, float]
    "the LQR capture region around the goal, x and y half widths"
    control_step: float
    steps_per_episode: int
    "an episode with fewer steps ended by leaving the area"
    goal: tuple[float, float] = (0.0, 0.0)

    @classmethod
    def from_recipe(cls, recipe: Recipe) -> FlyerGeometry:
        """The geometry of the recipe's ``[flyer]`` section."""
        cfg = recipe.task("flyer")
        if not isinstance(cfg, FlyerConfig):
            raise AnalysisError(f"recipe {recipe.name}: its 'flyer' section is not the 2d flyer's")
        return cls(
            area=cfg.area, obstacle=cfg.obstacle, obstacle_low=tuple(cfg.obstacle_low),
            obstacle_high=tuple(cfg.obstacle_high), start=(cfg.start[0], cfg.start[1]),
            capture_half_width=(cfg.capture.half_width[0], cfg.capture.half_width[1]),
            control_step=cfg.control_step, steps_per_episode=cfg.steps_per_episode,
        )  # fmt: skip


def _episode_note(xy: np.ndarray, geometry: FlyerGeometry) -> str:
    """How the episode ended, in words: left the area, or how far from the goal it ended.

    ``xy`` holds the start and the position after each step: an episode of T steps has T + 1 rows.
    """
    steps = xy.shape[0] - 1
    seconds = steps * geometry.control_step
    if steps < geometry.steps_per_episode:
        return f"left the area after {seconds:.1f} s"
    return f"{np.hypot(*(xy[-1] - np.asarray(geometry.goal))):.2f} m from the goal at {seconds:.0f} s"


def figure_flight_paths(
    paths: Mapping[str, Mapping[int, np.ndarray]],
    geometry: FlyerGeometry,
    seed: int,
    pairs: Sequence[tuple[str, str]] = FLIGHT_PAIRS,
) -> Figure:
    """The x-y path of the 2d flyer's last test episode, one panel per variant, to scale.

    ``paths`` maps a variant to ``{seed: xy (T, 2)}``, each the positions of that seed's last test
    episode. Rows are the ``pairs`` with at least one variant in ``paths`` (the paper's DQN /
    DQN-LQR-IA and DDPG / DDPG-LQR-IA), the plain variant left. Each panel draws the area (the frame:
    the episode ends on it), the slab, the start, the goal with the LQR capture region, the path of
    ``seed`` in the variant's colour with its end marked and a note on how it ended, and the other
    seeds' paths faint in the same colour.
    """
    rows = [p for p in pairs if any(v in paths for v in p)]
    if not rows:
        raise AnalysisError(
            f"no flight paths to draw: none of {', '.join(v for p in pairs for v in p)} has a flyer trace"
        )
    a = geometry.area
    with style():
        fig = Figure(figsize=(5.6, 2.75 * len(rows) + 0.45), layout="constrained")
        axes = fig.subplots(len(rows), 2, squeeze=False, sharex=True, sharey=True)
        for i, pair in enumerate(rows):
            for j, variant in enumerate(pair):
                ax: Axes = axes[i][j]
                ax.set_xlim(-a, a)
                ax.set_ylim(-a, a)
                ax.set_aspect("equal")
                ax.grid(True, linewidth=0.3, alpha=0.4)
                if geometry.obstacle:
                    (x0, y0), (x1, y1) = geometry.obstacle_low, geometry.obstacle_high
                    ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, facecolor="0.55", edgecolor="0.3",
                                           linewidth=0.6, zorder=2))  # fmt: skip
                cx, cy = geometry.capture_half_width
                gx, gy = geometry.goal
                ax.add_patch(Rectangle((gx - cx, gy - cy), 2 * cx, 2 * cy, fill=False, edgecolor="0.35",
                                       linestyle=":", linewidth=0.8, zorder=2))  # fmt: skip
                by_seed = paths.get(variant, {})
                color = variant_color(variant)
                for other, xy in sorted(by_seed.items()):
                    if other != seed:  # faint, in the variant's colour (DDPG's is itself a grey)
                        ax.plot(
                            xy[:, 0], xy[:, 1], color=color, alpha=OTHER_SEEDS_ALPHA, linewidth=0.7, zorder=3
                        )
                if seed in by_seed:
                    xy = by_seed[seed]
                    ax.plot(xy[:, 0], xy[:, 1], color=color, linewidth=1.4, zorder=4)
                    ax.plot(*xy[-1], marker="x", color=color, markersize=6, markeredgewidth=1.5, zorder=5,
                            clip_on=False)  # fmt: skip
                    note = _episode_note(xy, geometry)
                else:
                    note = f"no trace of seed {seed}"
                ax.plot(*geometry.start, marker="o", color="black", markersize=4, zorder=6)
                ax.plot(gx, gy, marker="*", color="black", markersize=8, zorder=6)
                ax.set_title(f"{variant}: {note}", color=color)
                if i == len(rows) - 1:
                    ax.set_xlabel("$x$ (m)")
                if j == 0:
                    ax.set_ylabel("$y$ (m)")
        handles = [
            Line2D([], [], color="0.2", linewidth=1.4, label=f"seed {seed}, last test episode"),
            Line2D([], [], color="0.2", marker="x", linestyle="none", label="its end"),
            Line2D([], [], color="0.2", alpha=OTHER_SEEDS_ALPHA, linewidth=0.7, label="other seeds"),
            Line2D([], [], color="black", marker="o", linestyle="none", markersize=4, label="start"),
            Line2D([], [], color="black", marker="*", linestyle="none", markersize=8, label="goal"),
            Patch(facecolor="none", edgecolor="0.35", linestyle=":", label="LQR capture region"),
        ]
        if geometry.obstacle:
            handles.insert(3, Patch(facecolor="0.55", edgecolor="0.3", label="slab"))
        fig.legend(handles=handles, loc="outside lower center", ncol=4, frameon=False)
    return fig


def last_test_paths(traces: pd.DataFrame, variant: str, env: str = "flyer") -> dict[int, np.ndarray]:
    """``{seed: xy (T, 2)}``: positions (``obs_0``, ``obs_1``) of each seed's last stored test episode."""
    out: dict[int, np.ndarray] = {}
    g = traces[(traces["variant"] == variant) & (traces["env"] == env)]
    for seed, rows in g.groupby("seed"):
        last = rows[rows["test_index"] == rows["test_index"].max()].sort_values("step")
        xy = last[["obs_0", "obs_1"]].dropna().to_numpy(float)
        if xy.size:
            out[int(seed)] = xy
    return out


# --------------------------------------------------------------------------------------------
# The figures of ``lqrrepro figures``, and output.
# --------------------------------------------------------------------------------------------

STATE_FIGURES: dict[str, tuple[str, str]] = {
    "flyer_state_dqn": FLIGHT_PAIRS[0],
    "flyer_state_ddpg": FLIGHT_PAIRS[1],
}
"Figures 1 and 2 of the paper: file stem -> the two variants side by side"


def flight_path_variants(variants: Sequence[str]) -> list[str]:
    """The variants of ``variants`` that the flight-path figure draws (:data:`FLIGHT_PAIRS`), in its order."""
    return [v for pair in FLIGHT_PAIRS for v in pair if v in variants]


@dataclass(frozen=True)
class PaperFigures:
    """What ``lqrrepro figures`` writes: figures by file stem, in writing order, and why any was left out."""

    figures: dict[str, Figure]
    skipped: list[str]
    "one line per figure not drawn, naming what it lacks"


def paper_figures(
    test_episodes: pd.DataFrame,
    state_traces: pd.DataFrame,
    flight_traces: pd.DataFrame,
    recipe: Recipe,
    variants: Sequence[str],
    envs: Sequence[str],
    thresholds: Mapping[str, float],
    seed: int,
) -> PaperFigures:
    """Figure 3 (``learning_curves``), Figures 1-2 (``flyer_state_dqn``, ``flyer_state_ddpg``) and the flight
    paths (``flyer_path``) from the recipe's finished runs.

    ``test_episodes``: their test episodes (``recipe_test_episodes``); ``state_traces``: the stored flyer
    traces of ``seed`` of those runs; ``flight_traces``: their flyer traces (each run's last is drawn). The
    flyer figures are drawn when ``envs`` has the flyer and their variants a trace; a pair's missing trace
    is a line in ``skipped``, not an error.
    """
    curves = learning_curves(test_episodes)
    out = {"learning_curves": figure_learning_curves(curves, thresholds, envs, variants)}
    skipped: list[str] = []
    if "flyer" not in envs:
        return PaperFigures(out, skipped)
    control_step = recipe.task("flyer").control_step
    for stem, pair in STATE_FIGURES.items():
        if not set(pair) <= set(variants):
            continue
        if not set(pair) <= set(state_traces["variant"]):
            both = " and ".join(pair)
            skipped.append(f"skipped {stem}: no finished flyer run with a trace for {both}, seed {seed}")
            continue
        arrays = {v: trace_arrays(last_test_trace(state_traces, v, "flyer", seed)) for v in pair}
        out[stem] = figure_state_evolution(arrays, control_step)
    flown = flight_path_variants(variants)
    paths = {}
    for v in flown:
        by_seed = last_test_paths(flight_traces, v)
        if by_seed:
            paths[v] = by_seed
    if paths:
        out["flyer_path"] = figure_flight_paths(paths, FlyerGeometry.from_recipe(recipe), seed)
    elif flown:
        skipped.append(f"skipped flyer_path: no finished flyer run with a trace for {', '.join(flown)}")
    return PaperFigures(out, skipped)


class style:
    """Temporarily apply the figures' font sizes (matplotlib rcParams), as a context manager."""

    def __enter__(self) -> None:
        import matplotlib as mpl

        self._ctx = mpl.rc_context(_RC)
        self._ctx.__enter__()

    def __exit__(self, *exc: object) -> None:
        self._ctx.__exit__(*exc)

"""Where the capture variants' greedy test episodes go: into the capture box, or not.

A capture run (-LQR, -LQR-LD) hands control to its LQR inside the task's capture box; its end performance
depends on whether the learned policy brings the system into that box at all. Each run's last stored
trace (``lqrrepro export --traces last`` keeps exactly that one) answers it: the step at which the system
first entered the box (``entered_at``; -1 for never), the share of the episode's states inside it, and how
far the last state lies from the goal in box half-widths (``last_distance``: the largest over the state's
dimensions of ``|obs - goal| / half_width``; at most 1 inside the box). Pure: traces, runs and tasks come
in as frames and objects.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from typing import Any

import numpy as np
import pandas as pd

from lqrrepro.envs import Task, make_task
from lqrrepro.learn.variants import parse_variant
from lqrrepro.recipe import Recipe

ENTRY_COLUMNS = ("grid_point", "variant", "env", "seed", "test_index", "steps", "entered_at", "share_inside",
                 "last_distance", "return")  # fmt: skip


def _grid(value: Any) -> str:
    return "" if value is None or (isinstance(value, float) and math.isnan(value)) else str(value)


def capture_entries(
    traces: pd.DataFrame, runs: pd.DataFrame, recipe: Recipe, *, every_test: bool = False
) -> pd.DataFrame:
    """One row per capture run with a stored trace, read from its last trace (the highest test index); with
    ``every_test``, one row per stored trace of each run (a run made again with every test traced shows
    when its tests began to enter the box).

    ``traces``: the long form of ``store.frames.traces`` (``run_id, variant, env, seed, test_index,
    step``, ``obs_0 ...``, ``reward``); ``runs``: rows with ``run_id`` and ``grid_point``; ``recipe``: the
    runs' recipe, whose task (``envs.make_task``) gives the box, varied by each run's grid point (a grid of
    the box itself is read against its own box).
    """
    grid_of = {int(r.run_id): _grid(r.grid_point) for r in runs.itertuples(index=False)}
    tasks: dict[tuple[str, str], Task] = {}
    rows = []
    kinds = {v: parse_variant(v).embedding for v in traces["variant"].unique()}
    capture = traces[traces["variant"].isin([v for v, kind in kinds.items() if kind == "capture"])]
    for run_id, run in capture.groupby("run_id", sort=True):
        if int(run_id) not in grid_of:
            continue
        env, grid = str(run["env"].iloc[0]), grid_of[int(run_id)]
        if (grid, env) not in tasks:
            tasks[grid, env] = make_task(recipe.replace(json.loads(grid)) if grid else recipe, env)
        task = tasks[grid, env]
        obs_cols = [f"obs_{j}" for j in range(len(task.goal_obs))]
        read = run if every_test else run[run["test_index"] == run["test_index"].max()]
        for test_index, test in read.groupby("test_index", sort=True):
            test = test.sort_values("step")
            obs = test[obs_cols].to_numpy(dtype=float)
            inside = task.in_capture(obs)
            reward = pd.to_numeric(test["reward"], errors="coerce").dropna().to_numpy(dtype=float)
            distance = np.abs(obs[-1] - task.goal_obs) / task.capture_half_width
            rows.append({
                "grid_point": grid, "variant": str(test["variant"].iloc[0]), "env": env,
                "seed": int(test["seed"].iloc[0]), "test_index": int(test_index),
                "steps": int(reward.size), "entered_at": int(np.argmax(inside)) if inside.any() else -1,
                "share_inside": float(inside[1:].mean()) if len(inside) > 1 else 0.0,
                "last_distance": float(distance.max()), "return": float(reward.sum()),
            })  # fmt: skip
    out = pd.DataFrame(rows, columns=list(ENTRY_COLUMNS))
    return out.sort_values(["grid_point", "env", "variant", "seed", "test_index"], ignore_index=True)


CELL_COLUMNS = ("grid_point", "env", "variant", "runs", "entered", "entry_median", "return_entered",
                "return_outside", "outside_distance_min", "outside_distance_max")  # fmt: skip


def cell_capture(entries: pd.DataFrame) -> pd.DataFrame:
    """:func:`capture_entries` per (grid point, task, variant): how many runs' last tests entered the box,
    the median step they entered at, the mean return of those that did and of those that did not, and how
    far outside the box the latter ended (in half-widths)."""
    rows = []
    for (grid, env, variant), g in entries.groupby(["grid_point", "env", "variant"], sort=True):
        entered = g[g["entered_at"] >= 0]
        outside = g[g["entered_at"] < 0]
        rows.append([
            grid, env, variant, len(g), len(entered),
            float(entered["entered_at"].median()) if len(entered) else math.nan,
            float(entered["return"].mean()) if len(entered) else math.nan,
            float(outside["return"].mean()) if len(outside) else math.nan,
            float(outside["last_distance"].min()) if len(outside) else math.nan,
            float(outside["last_distance"].max()) if len(outside) else math.nan,
        ])  # fmt: skip
    return pd.DataFrame(rows, columns=list(CELL_COLUMNS))


def _num(x: float, fmt: str) -> str:
    return "-" if math.isnan(x) else format(x, fmt)


def render_cell_capture(cells: pd.DataFrame, titles: Mapping[str, str] | None = None) -> list[str]:
    """:func:`cell_capture` as a markdown table."""
    titles = titles or {}
    head = ["grid point", "task", "variant", "runs", "last test entered the box", "at step (median)",
            "return, entered", "return, not entered", "not entered: last state, half-widths out"]  # fmt: skip
    lines = ["| " + " | ".join(head) + " |", "|---|---|---|" + "---:|" * (len(head) - 3)]
    for r in cells.itertuples(index=False):
        spread = "-" if math.isnan(r.outside_distance_min) else (
            f"{r.outside_distance_min:.2f}-{r.outside_distance_max:.2f}"
        )  # fmt: skip
        point = r.grid_point or "(the recipe's own)"
        lines.append(
            f"| {point} | {titles.get(r.env, r.env)} | {r.variant} | {r.runs} | "
            f"{r.entered} of {r.runs} | {_num(r.entry_median, '.0f')} | {_num(r.return_entered, '.1f')} | "
            f"{_num(r.return_outside, '.1f')} | {spread} |"
        )
    return lines

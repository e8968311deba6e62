"""How close each -LD run's learned LQR gain came to the known-model gain (the runs' diagnostics).

Every refit of an -LD run records ``gain_distance`` = ``||K_learned - K_known||`` (Frobenius; NaN for a
failed refit) in the run's diagnostics (lqrrepro.learn.embed). A distance equal to ``||K_known||`` at every
refit is a learned gain of 0: the LQR then only ever applied its feed-forward (docs/fidelity.md, "-LD
before the first solve, and zero gains"). Pure: the runs and diagnostics come in as stored rows.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np
import pandas as pd

GAIN_COLUMNS = ("grid_point", "variant", "env", "seed", "refits", "zero_gain_refits", "last",
                "median_last_tenth", "lqr_share")  # fmt: skip


def gain_summary(
    runs: pd.DataFrame,
    diagnostics: Iterable[Mapping[str, Any]],
    known_norm: Mapping[str, float],
    tolerance: float = 1e-9,
) -> pd.DataFrame:
    """Per -LD run: its refits, how many returned a zero gain (distance = ``known_norm[env]``), the last
    distance and the median over the last tenth of its refits, and the share of steps its LQR acted.

    ``runs``: rows with run_key, variant, env, seed, grid_point (a JSON object or empty for the recipe's own
    point); ``diagnostics``: rows with run_key and data (the diagnostics object, or its JSON text).
    """
    by_key = runs.set_index("run_key")
    rows = []
    for d in diagnostics:
        key = d["run_key"]
        if key not in by_key.index:
            continue
        run = by_key.loc[key]
        data = json.loads(d["data"]) if isinstance(d["data"], str) else d["data"]
        distances = np.asarray(data.get("gain_distance", []), dtype=float)
        if distances.size == 0:
            continue
        tail = distances[-max(1, distances.size // 10) :]
        norm = known_norm[str(run["env"])]
        grid = run.get("grid_point")
        rows.append({
            "grid_point": "" if grid is None or (isinstance(grid, float) and math.isnan(grid)) else str(grid),
            "variant": run["variant"], "env": run["env"], "seed": int(run["seed"]),
            "refits": int(distances.size),
            "zero_gain_refits": int(np.sum(np.abs(distances - norm) <= tolerance * max(norm, 1.0))),
            "last": float(distances[-1]), "median_last_tenth": float(np.nanmedian(tail)),
            "lqr_share": float(data.get("lqr_share", float("nan"))),
        })  # fmt: skip
    out = pd.DataFrame(rows, columns=list(GAIN_COLUMNS))
    return out.sort_values(["grid_point", "variant", "env", "seed"], ignore_index=True)


def render_gains(summary: pd.DataFrame, known_norm: Mapping[str, float]) -> list[str]:
    """The summary as a markdown table, one row per run, the known gain's norm beside each distance."""
    head = ["grid point", "variant", "task", "seed", "refits", "zero-gain refits", "last distance",
            "median, last tenth", "of ‖K_known‖", "LQR's share of steps"]  # fmt: skip
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in summary.itertuples(index=False):
        point = r.grid_point or "(the recipe's own)"
        lines.append(
            f"| {point} | {r.variant} | {r.env} | {r.seed} | {r.refits} | {r.zero_gain_refits} | "
            f"{r.last:.3g} | {r.median_last_tenth:.3g} | {known_norm[r.env]:.3g} | {r.lqr_share:.3f} |"
        )
    return lines


CELL_GAIN_COLUMNS = ("variant", "env", "runs", "refits", "zero_gain_refits", "last_median", "last_max",
                     "lqr_share")  # fmt: skip


def cell_gains(summary: pd.DataFrame) -> pd.DataFrame:
    """:func:`gain_summary` per (variant, env) of one grid point: how many runs, their refits and
    zero-gain refits in all, the median and the largest of their last distances, and the mean share of
    steps their LQR acted."""
    rows = [
        [variant, env, len(g), int(g["refits"].sum()), int(g["zero_gain_refits"].sum()),
         float(g["last"].median()), float(g["last"].max()), float(g["lqr_share"].mean())]
        for (variant, env), g in summary.groupby(["variant", "env"], sort=True)
    ]  # fmt: skip
    return pd.DataFrame(rows, columns=list(CELL_GAIN_COLUMNS))


def render_cell_gains(cells: pd.DataFrame, known_norm: Mapping[str, float]) -> list[str]:
    """:func:`cell_gains` as a markdown table, the known gain's norm beside the distances."""
    head = ["variant", "task", "runs", "refits", "zero-gain refits", "last distance: median",
            "largest", "‖K_known‖", "LQR's share of steps"]  # fmt: skip
    lines = ["| " + " | ".join(head) + " |", "|---|---|" + "---:|" * (len(head) - 2)]
    for r in cells.itertuples(index=False):
        lines.append(
            f"| {r.variant} | {r.env} | {r.runs} | {r.refits} | {r.zero_gain_refits} | {r.last_median:.3g} | "
            f"{r.last_max:.3g} | {known_norm[r.env]:.3g} | {r.lqr_share:.3f} |"
        )
    return lines

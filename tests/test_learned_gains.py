"""The learned-gain summary of -LD runs (lqrrepro.analysis.learned_gains), and what it says of the campaign's
runs made before the -LD fix (results/paper-seeds0-4-ld-legacy/)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pandas as pd
import pytest

from lqrrepro.analysis.learned_gains import cell_gains, gain_summary, render_cell_gains, render_gains

ROOT = Path(__file__).resolve().parents[1]


def test_gain_summary_counts_zero_gain_refits_and_reads_the_last_tenth() -> None:
    runs = pd.DataFrame({
        "run_key": ["a", "b", "c"], "variant": ["DQN-LQR-LD", "DQN-LQR-LD", "DQN"], "env": ["pendulum"] * 3,
        "seed": [0, 1, 0], "grid_point": [None, '{"x":1}', None],
    })  # fmt: skip
    norm = {"pendulum": 7.3}
    diags = [
        {"run_key": "a", "data": {"gain_distance": [5.0] + [7.3] * 19, "lqr_share": 0.4}},
        {
            "run_key": "b",
            "data": json.dumps({"gain_distance": [9.0] * 10 + [0.5] * 8 + [0.1, 0.2], "lqr_share": 0.5}),
        },  # fmt: skip
        {"run_key": "c", "data": {"lqr_share": 0.0}},  # no refits: not an -LD run
        {"run_key": "z", "data": {"gain_distance": [1.0]}},  # not among the runs
    ]
    s = gain_summary(runs, diags, norm)
    assert list(s.seed) == [0, 1] and list(s.grid_point) == ["", '{"x":1}']
    assert list(s.refits) == [20, 20] and list(s.zero_gain_refits) == [19, 0]
    assert s["last"].tolist() == [7.3, 0.2]
    assert math.isclose(s.median_last_tenth[1], 0.15)  # the last 2 of 20 refits
    lines = render_gains(s, norm)
    assert len(lines) == 4 and "(the recipe's own)" in lines[2] and "| 19 |" in lines[2]


def test_cell_gains_sum_the_refits_of_a_cells_runs_and_read_their_last_distances() -> None:
    summary = pd.DataFrame({
        "grid_point": [""] * 4, "variant": ["DQN-LQR-LD"] * 3 + ["DQN-LQR-IA-LD"],
        "env": ["pendulum"] * 4, "seed": [0, 1, 2, 0], "refits": [10, 10, 8, 5],
        "zero_gain_refits": [1, 0, 2, 5], "last": [0.1, 0.3, 0.2, 7.3], "median_last_tenth": [0.0] * 4,
        "lqr_share": [0.5, 0.6, 0.7, 0.0],
    })  # fmt: skip
    cells = cell_gains(summary).set_index("variant")
    ld = cells.loc["DQN-LQR-LD"]
    assert (ld["runs"], ld["refits"], ld["zero_gain_refits"]) == (3, 28, 3)
    assert (ld["last_median"], ld["last_max"]) == (0.2, 0.3) and math.isclose(ld["lqr_share"], 0.6)
    lines = render_cell_gains(cell_gains(summary), {"pendulum": 7.3})
    # one pipe-free header: a markdown table's cells must not hold the norm's bars
    assert lines[0].count("|") == lines[1].count("|") == 10
    assert lines[2] == "| DQN-LQR-IA-LD | pendulum | 1 | 5 | 5 | 7.3 | 7.3 | 7.3 | 0.000 |"


@pytest.mark.parametrize("env, norm", [("pendulum", 7.308658), ("cartpole", 168.093963)])
def test_every_legacy_ld_run_kept_a_zero_gain(env: str, norm: float) -> None:
    """The evidence behind the fix: under the legacy rules every done -LD run's gain was 0 at nearly every one
    of its 909 refits (all but the first few)."""
    export = ROOT / "results" / "paper-seeds0-4-ld-legacy"
    runs = pd.read_csv(export / "runs.csv", dtype={"grid_point": str})
    diags = [json.loads(line) for line in (export / "diagnostics.jsonl").read_text().splitlines()]
    s = gain_summary(runs[runs.state == "done"], diags, {"pendulum": 7.308658, "cartpole": 168.093963},
                     tolerance=1e-6)  # fmt: skip
    s = s[s.env == env]
    assert len(s) >= 3 and (s.refits == 909).all()
    assert (s.zero_gain_refits >= 0.95 * s.refits).all() and (abs(s["last"] - norm) < 1e-4).all()

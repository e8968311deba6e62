"""analysis.capture: where the capture runs' last test episodes went, read from their traces."""

from __future__ import annotations

import json
import math

import numpy as np
import pandas as pd

from lqrrepro.analysis.capture import capture_entries, cell_capture, render_cell_capture
from lqrrepro.recipe import load_recipe
from lqrrepro.store.frames import traces_long

PI = math.pi


def _trace(angles: list[float], rewards: list[float]) -> str:
    return json.dumps(
        {"obs": [[a, 0.0] for a in angles], "action": [[0.0]] * len(rewards), "reward": rewards}
    )


def test_entries_read_the_last_trace_of_each_capture_run_only() -> None:
    recipe = load_recipe("paper")  # the pendulum's box: angle pi +- 0.1, |omega| <= pi
    rows = [
        # run 1 enters at step 2 in its last test (index 9); its earlier trace never does
        (1, "DDPG-LQR", "pendulum", 0, 3, _trace([0.0, 1.0, 2.0], [-5.0, -4.0])),
        (1, "DDPG-LQR", "pendulum", 0, 9, _trace([0.0, 2.0, PI - 0.05, PI], [-5.0, -1.0, -0.5])),
        # run 2 holds still 0.3 rad short of upright: 3 half-widths out, never inside
        (2, "DDPG-LQR", "pendulum", 1, 9, _trace([0.0, 2.0, PI - 0.3, PI - 0.3], [-5.0, -2.0, -2.0])),
        # not a capture variant: not read
        (3, "DDPG-LQR-IA", "pendulum", 0, 9, _trace([0.0, PI], [-1.0])),
    ]
    runs = pd.DataFrame({"run_id": [1, 2, 3], "grid_point": [None, None, None]})
    entries = capture_entries(traces_long(rows), runs, recipe)
    assert list(entries["seed"]) == [0, 1] and set(entries["variant"]) == {"DDPG-LQR"}
    first, second = entries.iloc[0], entries.iloc[1]
    assert (first["test_index"], first["entered_at"], first["steps"]) == (9, 2, 3)
    assert math.isclose(first["share_inside"], 2 / 3) and first["last_distance"] <= 1.0
    assert math.isclose(first["return"], -6.5)
    assert second["entered_at"] == -1 and second["share_inside"] == 0.0
    assert math.isclose(second["last_distance"], 3.0)
    cells = cell_capture(entries)
    assert len(cells) == 1
    c = cells.iloc[0]
    assert (c["runs"], c["entered"], c["entry_median"]) == (2, 1, 2.0)
    assert math.isclose(c["return_entered"], -6.5) and math.isclose(c["return_outside"], -9.0)
    assert math.isclose(c["outside_distance_min"], 3.0) and math.isclose(c["outside_distance_max"], 3.0)
    lines = render_cell_capture(cells, {"pendulum": "pendulum swing-up"})
    assert lines[0].count("|") == lines[1].count("|") == 10
    row = "| (the recipe's own) | pendulum swing-up | DDPG-LQR | 2 | 1 of 2 | 2 | -6.5 | -9.0 | 3.00-3.00 |"
    assert lines[2] == row
    # every test: run 1's earlier trace (index 3) too, which never entered
    every = capture_entries(traces_long(rows), runs, recipe, every_test=True)
    assert list(zip(every["seed"], every["test_index"], every["entered_at"], strict=True)) == [
        (0, 3, -1),
        (0, 9, 2),
        (1, 9, -1),
    ]
    assert every.iloc[1].to_dict() == entries.iloc[0].to_dict()


def test_a_grid_point_is_its_own_cell_and_a_run_without_a_row_is_left_out() -> None:
    rows = [(1, "DQN-LQR", "pendulum", 0, 9, _trace([0.0, PI], [-1.0])),
            (2, "DQN-LQR", "pendulum", 0, 9, _trace([0.0, PI], [-1.0])),
            (4, "DQN-LQR", "pendulum", 1, 9, _trace([0.0, PI], [-1.0]))]  # fmt: skip
    runs = pd.DataFrame({"run_id": [1, 2], "grid_point": [np.nan, '{"dqn.target_interval":4000}']})
    cells = cell_capture(capture_entries(traces_long(rows), runs, load_recipe("paper")))
    assert list(cells["grid_point"]) == ["", '{"dqn.target_interval":4000}']
    assert list(cells["runs"]) == [1, 1] and list(cells["entered"]) == [1, 1]


def test_a_grid_of_the_box_is_read_against_its_own_box() -> None:
    # the same last test, 0.3 rad short of upright: outside the recipe's 0.1 rad box, inside a 0.4 rad one
    trace = _trace([0.0, 2.0, PI - 0.3, PI - 0.3], [-5.0, -2.0, -2.0])
    rows = [(1, "DDPG-LQR", "pendulum", 0, 9, trace), (2, "DDPG-LQR", "pendulum", 0, 9, trace)]
    wide = json.dumps({"pendulum.capture.half_width": [0.4, PI]}, sort_keys=True, separators=(",", ":"))
    runs = pd.DataFrame({"run_id": [1, 2], "grid_point": [None, wide]})
    entries = capture_entries(traces_long(rows), runs, load_recipe("paper"))
    assert list(entries["grid_point"]) == ["", wide]
    assert list(entries["entered_at"]) == [-1, 2]
    assert math.isclose(entries["last_distance"].iloc[0], 3.0) and math.isclose(
        entries["last_distance"].iloc[1], 0.75
    )

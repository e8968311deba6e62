"""Sensitivity grids (``queue --grid``, ``sensitivity``), run keys that survive new recipe fields, the
DDPG target start seen from the CLI, and a ``run --out`` file that holds each record once."""

from __future__ import annotations

import json
import sqlite3
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from lqrrepro.cli import app
from lqrrepro.learn.sink import JsonlSink, TestRecord, read_jsonl_records
from lqrrepro.recipe import load_recipe
from lqrrepro.store import sweep
from lqrrepro.store.frames import runs_frame, test_episodes_frame

GRID = "ddpg.actor_learning_rate=0.0001,0.001"


def _cli(*args: str, code: int = 0) -> str:
    res = CliRunner().invoke(app, list(args))
    assert res.exit_code == code, res.output
    return res.output


def _runs(db: Path) -> list[tuple[str, str | None, str]]:
    with sqlite3.connect(db) as c:
        return c.execute("SELECT run_key, grid_point, variant FROM runs ORDER BY run_id").fetchall()


def test_grid_queues_one_run_set_per_point_idempotently(tmp_path: Path) -> None:
    db = tmp_path / "g.db"
    url = f"sqlite:///{db}"
    args = (
        "--db",
        url,
        "queue",
        "--recipe",
        "smoke",
        "--variant",
        "DDPG",
        "--env",
        "pendulum",
        "--seeds",
        "0-1",
    )
    out = _cli(*args, "--grid", GRID)
    assert "Queued 4 new runs" in out and "2 grid points" in out
    runs = _runs(db)
    assert len({k for k, _, _ in runs}) == 4  # distinct run keys
    # 1e-4 is the recipe's own value: those runs are the recipe's (no grid point), 1e-3 is stored
    point = '{"ddpg.actor_learning_rate":0.001}'
    assert sorted(p or "" for _, p, _ in runs) == ["", "", point, point]
    smoke = load_recipe("smoke")
    assert {k for k, p, _ in runs if p is None} == {smoke.run_key("DDPG", "pendulum", s) for s in (0, 1)}
    varied = smoke.replace({"ddpg.actor_learning_rate": 0.001})
    assert {k for k, p, _ in runs if p} == {varied.run_key("DDPG", "pendulum", s) for s in (0, 1)}
    out = _cli(*args, "--grid", GRID)  # again: nothing new
    assert "Queued 0 new runs" in out and "4 queued" in out
    assert _runs(db) == runs
    # a second axis multiplies: 2 x 2 points, of which the 1e-4 x 0.01 corner is the recipe itself
    out = _cli(*args, "--grid", GRID, "--grid", "ddpg.tau=0.01,0.1")
    assert "4 grid points = 8 runs" in out and "Queued 4 new runs" in out
    points = {p for _, p, _ in _runs(db)}
    assert '{"ddpg.actor_learning_rate":0.001,"ddpg.tau":0.1}' in points


def test_joint_grid_keys_vary_together(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'j.db'}"
    out = _cli("--db", url, "queue", "--recipe", "smoke", "--variant", "DDPG", "--env", "pendulum", "--seeds",
               "0", "--grid", "replay.batch_size:replay.updates_per_step=64:1,32:2", "--dry-run")  # fmt: skip
    assert '{"replay.batch_size":64,"replay.updates_per_step":1}' in out
    assert "2 grid points = 2 runs" in out
    axes = sweep.parse_grid(load_recipe("smoke"), ["pendulum.protocol.discrete_steps=[3],[5]"])
    assert axes[0].values == (([3],), ([5],))  # commas inside brackets belong to the value


@pytest.mark.parametrize(
    ("grid", "message"),
    [
        ("ddpg.actr=1", "no recipe key 'ddpg.actr' (ddpg has: actor_learning_rate,"),
        ("ddpg=1", "ddpg is a table; name one of its keys"),
        ("ddpg.target_init=grl,cpy", "must be one of 'grl', 'copy', found 'cpy'"),
        ("ddpg.tau=fast", "ddpg.tau must be a number, found 'fast'"),
        ("sweep.seeds=3", "selects runs, not a setting of them"),
        ("pendulum.protocol.threshold=-900", "only changes the analysis"),
        ("protocol.rise_at=first", "only changes the analysis"),
        ("replay.batch_size:replay.updates_per_step=64", "needs 2 ':'-separated parts"),
        ("ddpg.tau", "expected KEY=V1,V2"),
    ],
)
def test_bad_grid_is_one_line_exit_2_and_queues_nothing(tmp_path: Path, grid: str, message: str) -> None:
    db = tmp_path / "b.db"
    url = f"sqlite:///{db}"
    _cli("--db", url, "queue", "--recipe", "smoke", "--variant", "DQN", "--env", "pendulum", "--seeds", "0")
    before = _runs(db)
    res = CliRunner().invoke(
        app, ["--db", url, "queue", "--recipe", "smoke", "--variant", "DDPG", "--seeds", "0", "--grid", grid]
    )
    assert res.exit_code == 2 and message in res.output, res.output
    assert len(res.output.strip().splitlines()) == 1 and "Traceback" not in res.output
    assert _runs(db) == before


def test_run_keys_of_0_1_0_survive_the_new_fields() -> None:
    """Keys issued by lqrrepro 0.1.0 (6db1fa3) for the paper recipe: DQN runs ignore ddpg.target_init
    and the analysis-only fields; a DDPG run with target_init = "copy" is the run it was."""
    paper = load_recipe("paper")
    assert paper.run_key("DQN", "pendulum", 0) == "8e54bf2e21d5dffecade130c"
    assert paper.run_key("DQN-LQR-IA", "pendulum", 0) == "cb3c8dfb4ab134a94096a7b8"
    assert (
        paper.replace({"ddpg.target_init": "copy"}).run_key("DDPG", "pendulum", 0)
        == "f5ac33e20a74c9952bb7e67e"
    )
    assert paper.run_key("DDPG", "pendulum", 0) != "f5ac33e20a74c9952bb7e67e"  # GRL's start is another run
    # the bf16 matrix products are opt-in: their default leaves every key, bf16 is another run
    fp32 = paper.replace({"network.matmul_precision": "fp32"})
    assert fp32.run_key("DQN", "pendulum", 0) == "8e54bf2e21d5dffecade130c"
    bf16 = paper.replace({"network.matmul_precision": "bf16"})
    assert bf16.run_key("DQN", "pendulum", 0) != "8e54bf2e21d5dffecade130c"
    assert bf16.run_key("DDPG", "pendulum", 0) != paper.run_key("DDPG", "pendulum", 0)
    # analysis-only settings never change a key
    for change in ({"protocol.rise_at": "first"}, {"flyer.protocol.rise_requires_full_episode": False}):
        assert paper.replace(change).run_key("DDPG", "flyer", 3) == paper.run_key("DDPG", "flyer", 3)


def test_cli_target_init_changes_the_ddpg_run_and_is_deterministic(tmp_path: Path) -> None:
    def last_return(*extra: str) -> float:
        out = tmp_path / f"r{len(list(tmp_path.iterdir()))}.jsonl"
        _cli("run", "DDPG", "pendulum", "--seeds", "0", "--episodes", "5", "--quiet", "--out", str(out),
             "--set", "ddpg.warmup_transitions=16", "--set", "pendulum.steps_per_episode=40",
             "--set", "protocol.test_interval=4", *extra)  # fmt: skip
        return max(read_jsonl_records(out).items())[1]["return"]

    grl = last_return()
    assert last_return() == grl
    assert last_return("--set", "ddpg.target_init=copy") != grl


def test_jsonl_sink_holds_each_record_once_when_a_seed_starts_over(tmp_path: Path) -> None:
    path = tmp_path / "runs.jsonl"

    def rec(seed: int, i: int, ret: float) -> TestRecord:
        return TestRecord(seed, i, i, i, float(i), ret, 100, 0.0, 1.0)

    sink = JsonlSink(path, extra={"variant": "DQN", "env": "pendulum"})
    sink.write_records([rec(0, 0, -1.0), rec(1, 0, -2.0)])
    sink.write_records([rec(0, 1, -3.0), rec(1, 1, -4.0)])
    sink.write_trace(0, 1, {"obs": [[0.0]]})
    # a new sink on the same file (the next `run`): seed 0 starts over and writes its tests again
    again = JsonlSink(path, extra={"variant": "DQN", "env": "pendulum"})
    again.write_records([rec(0, 0, -5.0)])
    again.write_records([rec(0, 1, -6.0)])
    again.write_trace(0, 1, {"obs": [[1.0]]})
    lines = [json.loads(x) for x in path.read_text().splitlines()]
    keys = [(o["seed"], o["test_index"]) for o in lines]
    assert sorted(keys) == [(0, 0), (0, 1), (1, 0), (1, 1)]  # each once
    assert {k: o["return"] for k, o in zip(keys, lines, strict=True)} == {
        (0, 0): -5.0,
        (0, 1): -6.0,
        (1, 0): -2.0,
        (1, 1): -4.0,
    }
    traces = path.with_name("runs.traces.jsonl").read_text().splitlines()
    assert len(traces) == 1 and json.loads(traces[0])["obs"] == [[1.0]]


def test_sensitivity_rows_per_value_from_real_runs(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 's.db'}"
    queue = ("--db", url, "queue", "--recipe", "smoke", "--variant", "DDPG", "--env", "pendulum", "--seeds")
    _cli(*queue, "0-1", "--grid", GRID)
    # a run of the same recipe name with another override is not part of the grid
    _cli(*queue, "0", "--set", "ddpg.tau=0.5")
    _cli("--db", url, "work", "-j", "1", "--checkpoint-dir", str(tmp_path / "ck"))
    out = _cli(
        "--db",
        url,
        "sensitivity",
        "--recipe",
        "smoke",
        "--key",
        "ddpg.actor_learning_rate",
        "--format",
        "csv",
    )
    table = pd.read_csv(pd.io.common.StringIO(out))
    assert table["value"].tolist() == [0.0001, 0.001]
    assert table["n"].tolist() == [2, 2]
    assert table["recipe_value"].tolist() == [True, False]
    # the other value against the recipe's own runs: 2 against 2 seeds, exact p in {1/3, 2/3, 1}
    for column in ("rise_p", "end_p"):
        assert table[column].isna().tolist() == [True, False]
    assert min(abs(table["end_p"].iloc[1] - p) for p in (1 / 3, 2 / 3, 1.0)) < 1e-12
    assert (table["paper_rise_mean"] == 213.0).all() and (table["paper_end_mean"] == -731.0).all()
    md = _cli("--db", url, "sensitivity", "--recipe", "smoke", "--key", "ddpg.actor_learning_rate")
    assert "| DDPG | pendulum swing-up | 0.0001 (recipe) | 2 |" in md
    assert "| 213 ± 67 |" in md and "| -731 ± 10 |" in md  # the published cells in the paper's digits
    # the other commands see the recipe's own runs only (2 seeds, not the 4 + 1 runs of the database)
    table = pd.read_csv(
        pd.io.common.StringIO(
            _cli("--db", url, "table", "--recipe", "smoke", "--format", "csv", "--allow-partial")
        )
    )
    ddpg = table[(table["variant"] == "DDPG") & (table["env"] == "pendulum")]
    assert ddpg["n"].tolist() == [2] and (table.loc[table.index != ddpg.index[0], "n"] == 0).all()
    assert "DDPG" in _cli("--db", url, "status", "--runs")  # status lists every run, grid runs included
    res = CliRunner().invoke(app, ["--db", url, "sensitivity", "--recipe", "smoke", "--key", "ddpg.actr"])
    assert res.exit_code == 2 and "no key 'ddpg.actr'" in res.output
    # --end-tests N: each run's last N tests instead of the last 10 %
    sens = ("--db", url, "sensitivity", "--recipe", "smoke", "--key", "ddpg.actor_learning_rate")
    last = pd.read_csv(pd.io.common.StringIO(_cli(*sens, "--end-tests", "2", "--format", "csv")))
    episodes = test_episodes_frame(url, recipe="smoke", states=("done",)).sort_values("test_index")
    runs = runs_frame(url, recipe="smoke", states=("done",))
    grid_ids = runs.loc[runs["grid_point"].fillna("").str.contains("0.001"), "run_id"].tolist()
    assert len(grid_ids) == 2 and episodes.groupby("run_id").size()[grid_ids].min() >= 3
    expected = np.mean([episodes[episodes["run_id"] == i]["return"].iloc[-2:].mean() for i in grid_ids])
    assert last.loc[last["value"] == 0.001, "end_mean"].item() == pytest.approx(expected, abs=1e-9)
    res = CliRunner().invoke(app, [*sens, "--end-tests", "0"])
    assert res.exit_code == 2 and "--end-tests 0: must be at least 1" in res.output
    # --seeds: every value on the same seeds (one each here)
    one = pd.read_csv(pd.io.common.StringIO(_cli(*sens, "--seeds", "1", "--format", "csv")))
    assert one["n"].tolist() == [1, 1]
    seed1 = runs[(runs["seed"] == 1) & runs["run_id"].isin(grid_ids)]["run_id"].item()
    tail = episodes[episodes["run_id"] == seed1]["return"]
    from lqrrepro.analysis.stats import end_performance

    assert one.loc[one["value"] == 0.001, "end_mean"].item() == pytest.approx(end_performance(tail), abs=1e-9)
    res = CliRunner().invoke(app, [*sens, "--seeds", "1-0"])
    assert res.exit_code == 2 and "bad --seeds '1-0'" in res.output


def test_the_learned_dynamics_fix_changes_the_keys_of_the_ld_runs_only() -> None:
    """The zero-gain rule and GRL's relevance memory (learned_dynamics.zero_gain_random, memory_rule) change
    what an -LD run computes, so its key; every other done run of the campaign's export keeps its key, and
    the legacy settings give back the keys the -LD runs moved out of it had."""

    results = Path(__file__).parents[1] / "results"
    paper = load_recipe("paper")
    legacy = paper.replace(
        {"learned_dynamics.zero_gain_random": False, "learned_dynamics.memory_rule": "recent"}
    )
    for export, ran_under in (("paper-seeds0-4", paper), ("paper-seeds0-4-ld-legacy", legacy)):
        runs = pd.read_csv(results / export / "runs.csv")
        done = runs[(runs.state == "done") & runs.grid_point.isna()]
        learned = done.variant.str.endswith("-LD")
        assert learned.sum() >= 3
        for row in done.itertuples():
            now, before = (r.run_key(row.variant, row.env, row.seed) for r in (paper, legacy))
            assert ran_under.run_key(row.variant, row.env, row.seed) == row.run_key, row
            assert (now != before) if row.variant.endswith("-LD") else (now == before), row
    # the relevance threshold is part of an -LD key only where the relevance memory reads it
    assert legacy.replace({"learned_dynamics.min_relevance": 1e-3}).run_key("DQN-LQR-LD", "pendulum", 0) == (
        legacy.run_key("DQN-LQR-LD", "pendulum", 0)
    )
    assert paper.replace({"learned_dynamics.min_relevance": 1e-3}).run_key("DQN-LQR-LD", "pendulum", 0) != (
        paper.run_key("DQN-LQR-LD", "pendulum", 0)
    )


def test_the_abstract_slot_enters_only_the_abstract_variants_keys() -> None:
    """``embedding.abstract_action_slot`` changes what DQN-LQR-A(-LD) computes and nothing else: the committed
    slot study's runs keep the keys they were made under, and the other DQN variants' keys ignore it."""
    paper = load_recipe("paper")
    slot = paper.replace({"embedding.abstract_action_slot": "lqr"})
    runs = pd.read_csv(Path(__file__).parents[1] / "results" / "dqn-abstract-slot" / "runs.csv")
    at_lqr = runs[runs.grid_point.fillna("").str.contains('"lqr"')]
    assert set(at_lqr.variant) == {"DQN-LQR-A", "DQN-LQR-A-LD"} and len(at_lqr) >= 6
    for row in at_lqr.itertuples():
        assert slot.run_key(row.variant, row.env, row.seed) == row.run_key, row
        assert paper.run_key(row.variant, row.env, row.seed) != row.run_key, row
    for variant in ("DQN", "DQN-LQR", "DQN-LQR-IA", "DQN-LQR-LD", "DQN-LQR-IA-LD", "DDPG-LQR-IA"):
        assert slot.run_key(variant, "cartpole", 2) == paper.run_key(variant, "cartpole", 2), variant

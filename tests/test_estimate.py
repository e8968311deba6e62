"""``queue --dry-run``'s wall time: rates from the cohorts ``work`` finished, or a calibration, and the
schedule of cohorts on J workers."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from typer.testing import CliRunner

from lqrrepro.cli import app
from lqrrepro.duration import format_duration
from lqrrepro.recipe import load_recipe
from lqrrepro.store import Store, sweep
from lqrrepro.store.store import CohortRate
from lqrrepro.work import DEFAULT_COHORT


def _cli(*args: str) -> str:
    res = CliRunner().invoke(app, list(args))
    assert res.exit_code == 0, res.output
    return res.output


def test_wall_estimate_splits_cohorts_and_hands_them_to_the_first_free_worker() -> None:
    paper = load_recipe("paper", ["pendulum.protocol.learning_episodes=10"])  # 1000 steps per run
    dqn, ddpg = sweep.cost_key(paper, "DQN", "pendulum"), sweep.cost_key(paper, "DDPG", "pendulum")
    assert sweep.cost_key(paper, "DQN-LQR-IA", "pendulum") == dqn  # an algorithm's variants share a rate
    rates = {dqn: sweep.Rate(100.0, 20, "test"), ddpg: sweep.Rate(50.0, 20, "test")}
    # 25 DQN seeds at cohort 20: 20 (200 s) + 5 (50 s); 10 DDPG seeds: one cohort (200 s)
    runs = [(paper, "DQN", "pendulum", 25), (paper, "DDPG", "pendulum", 10)]
    est = sweep.wall_estimate(runs, rates, jobs=2, cohort_size=20)
    assert [(c.variant, c.seeds, c.seconds) for c in est.cohorts] == [
        ("DQN", 20, 200.0), ("DQN", 5, 50.0), ("DDPG", 10, 200.0)
    ]  # fmt: skip
    # worker A: 200; worker B: 50, then DDPG 200 -> 250
    assert est.seconds == 250.0 and est.worker_seconds == 450.0 and est.missing == ()
    assert sweep.wall_estimate(runs, rates, jobs=1, cohort_size=20).seconds == 450.0
    # bf16 is another cost: no rate for it, its runs are left out and named
    bf16 = paper.replace({"network.matmul_precision": "bf16"})
    est = sweep.wall_estimate([*runs, (bf16, "DQN", "pendulum", 10)], rates, jobs=2, cohort_size=20)
    assert est.seconds == 250.0 and est.missing == (sweep.cost_key(bf16, "DQN", "pendulum"),)


def _cohort(host: str, finished: float, steps: int, wall: float, size: int = 2) -> CohortRate:
    content = load_recipe("smoke").to_dict()
    import json

    return CohortRate("DQN", "pendulum", size, steps, wall, host, "w", finished - wall, finished,
                      json.dumps(content))  # fmt: skip


def test_a_variants_own_measured_rate_prices_its_runs_before_its_algorithms_pooled_one() -> None:
    import dataclasses

    slow = _cohort("vm", 1000.0, 600, 10.0)  # DQN: 60 seed-steps/s
    fast = dataclasses.replace(_cohort("vm", 1100.0, 1800, 10.0), variant="DQN-LQR")  # capture: 180/s
    rates = sweep.measured_rates([slow, fast])
    smoke = load_recipe("smoke")
    pooled = sweep.cost_key(smoke, "DQN", "pendulum")
    assert rates[pooled].seed_steps_per_s == pytest.approx(2400 / 20.0)
    assert sweep.rate_for(rates, smoke, "DQN", "pendulum").seed_steps_per_s == pytest.approx(60.0)
    assert sweep.rate_for(rates, smoke, "DQN-LQR", "pendulum").seed_steps_per_s == pytest.approx(180.0)
    # a variant work has not measured yet: its algorithm's cohorts pooled
    assert sweep.rate_for(rates, smoke, "DQN-LQR-IA", "pendulum") is rates[pooled]
    runs = [(smoke, v, "pendulum", 2) for v in ("DQN", "DQN-LQR", "DQN-LQR-IA")]
    est = sweep.wall_estimate(runs, rates, jobs=1, cohort_size=2)
    assert [round(c.rate.seed_steps_per_s) for c in est.cohorts] == [60, 180, 120]
    dqn, capture, pooled_ia = (c.seconds for c in est.cohorts)  # the same seed-steps at each rate
    assert dqn == pytest.approx(3 * capture) and dqn == pytest.approx(2 * pooled_ia)


def test_measured_rates_are_the_last_work_of_a_cost() -> None:
    cohorts = [
        _cohort("old-host", 1000.0, 600, 60.0),  # another host's older sweep
        _cohort("vm", 90000.0, 600, 30.0),  # the same host more than a day before the latest
        _cohort("vm", 200000.0, 600, 10.0),
        _cohort("vm", 200100.0, 1200, 20.0, size=4),
        _cohort("vm", 200200.0, 600, 10.0),
    ]
    rates = sweep.measured_rates(cohorts)
    rate = rates[sweep.cost_key(load_recipe("smoke"), "DQN", "pendulum")]
    assert rate.seed_steps_per_s == pytest.approx(2400 / 40.0)
    assert rate.cohort_size == 2 and rate.source == "work on vm: 3 cohorts of 2 seeds"


def test_dry_run_reads_the_rates_the_last_work_measured(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'e.db'}"
    select = ("--recipe", "smoke", "--variant", "DQN", "--env", "pendulum", "--seeds", "0-1")
    _cli("--db", url, "queue", *select)
    _cli("--db", url, "work", "-j", "1", "--checkpoint-dir", str(tmp_path / "ck"))
    with Store.open(url, create=False) as store:
        attempts = store.attempts()
    wall = max(a["finished_at"] for a in attempts) - attempts[0]["started_at"]
    assert {a["cohort_size"] for a in attempts} == {2} and wall > 0
    out = _cli("--db", url, "queue", *select, "--seeds", "0-3", "--dry-run", "--calibrate-s", "0", "-j", "2")
    line = re.search(r"DQN pendulum \(64x64, fp32, 4 x 16 per step\): ([\d,.]+) at cohort 2, work on (\S+): "
                     r"1 cohort of 2 seeds", out)  # fmt: skip
    assert line is not None, out
    rate = float(line.group(1).replace(",", ""))
    assert rate == pytest.approx(2 * 300 / wall, rel=1e-3, abs=0.05)  # 2 runs x 300 learning steps
    # 4 seeds at the default cohort (10): one cohort of 4 on one of the 2 workers
    seconds = 4 * 300 / (2 * 300 / wall)
    assert (
        f"Wall time of work -j 2 --cohort {DEFAULT_COHORT}: about {format_duration(seconds)} (1 cohort,"
        in out
    )


def test_dry_run_calibrates_a_cost_the_database_has_no_rate_for(tmp_path: Path) -> None:
    db = tmp_path / "none.db"
    out = _cli("--db", f"sqlite:///{db}", "queue", "--recipe", "smoke", "--variant", "DQN", "--env",
               "pendulum", "--seeds", "0-1", "--dry-run", "--calibrate-s", "0.2")  # fmt: skip
    assert "calibrating DQN pendulum (64x64, fp32, 4 x 16 per step): 0.2 s of DQN at cohort 2" in out
    assert re.search(r"per step\): [\d,.]+ at cohort 2, calibration here, 0.2 s of training", out), out
    assert "Wall time of work -j" in out and not db.exists()


def test_estimate_options_without_dry_run_are_one_line_errors_and_queue_nothing(tmp_path: Path) -> None:
    db = tmp_path / "x.db"
    args = ["--db", f"sqlite:///{db}", "queue", "--recipe", "smoke", "--all", "-j", "2", "--cohort", "4"]
    res = CliRunner().invoke(app, args)
    assert res.exit_code == 2 and "-j, --cohort: only with --dry-run" in res.output, res.output
    assert "Traceback" not in res.output and not db.exists()


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--calibrate-s", "-1"], "--calibrate-s -1: must be >= 0"),
        (["--cohort", "0", "--calibrate-s", "0"], "--cohort 0: both must be at least 1"),
    ],
)
def test_dry_run_bad_estimate_options_are_one_line_errors(
    tmp_path: Path, args: list[str], message: str
) -> None:
    db = tmp_path / "x.db"
    args = ["--db", f"sqlite:///{db}", "queue", "--recipe", "smoke", "--all", "--dry-run", *args]
    res = CliRunner().invoke(app, args)
    assert res.exit_code == 2 and message in res.output and "Traceback" not in res.output, res.output
    assert not db.exists()


@pytest.mark.skipif(__import__("torch").cuda.is_available(), reason="needs a machine without CUDA")
def test_calibration_trains_on_the_device_it_prices() -> None:
    # work --device cuda --for prices its cohorts by a calibration; one made on the CPU would misprice them
    from lqrrepro.learn.calibrate import calibrate

    recipe = load_recipe("smoke")
    assert calibrate(recipe, "DQN", "pendulum", 1, 0.1, device="cpu") > 0
    with pytest.raises((AssertionError, RuntimeError), match="CUDA"):
        calibrate(recipe, "DQN", "pendulum", 1, 0.1, device="cuda")

"""``work --for`` / ``--until``: a time budget. Real ``lqrrepro work`` processes on a real SQLite file.

* the durations and times it reads, and the one-line errors for the others;
* which claimable cohorts fit the time left, priced by the rates ``queue --dry-run`` reads;
* at the deadline the pool checkpoints and releases its runs and exits 0; the next ``work`` resumes them;
* a cohort whose estimate exceeds the time left is not claimed (a measured rate makes it long).
"""

from __future__ import annotations

import datetime as dt
import json
import os
import re
import signal
import time
from pathlib import Path

import pytest
from typer.testing import CliRunner

from lqrrepro.cli import app
from lqrrepro.duration import format_duration, parse_duration, parse_until
from lqrrepro.errors import LqrreproError
from lqrrepro.recipe import Recipe, load_recipe
from lqrrepro.store import ClaimableCohort, ClaimableRun, Store, sweep
from lqrrepro.store.frames import runs_frame, test_episodes_frame
from lqrrepro.work import budget_fit, plan_work
from tests.test_work_crash import queue, start_work, wait


@pytest.mark.parametrize(
    ("text", "seconds"),
    [("2h30m", 9000.0), ("90m", 5400.0), ("45s", 45.0), ("1.5h", 5400.0), ("1d12h", 129600.0),
     ("2H", 7200.0)],
)  # fmt: skip
def test_durations(text: str, seconds: float) -> None:
    assert parse_duration(text) == seconds


def test_until_is_the_next_such_time_or_a_future_date_time() -> None:
    now = dt.datetime(2026, 12, 22, 7, 0).timestamp()
    assert parse_until("06:45", now) == dt.datetime(2026, 12, 23, 6, 45).timestamp()  # tomorrow
    assert parse_until("07:00:30", now) == now + 30
    assert parse_until("2026-12-24T06:45", now) == dt.datetime(2026, 12, 24, 6, 45).timestamp()
    with pytest.raises(LqrreproError, match="--until 2026-12-21T06:45: that time has passed"):
        parse_until("2026-12-21T06:45", now)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--for", "0"], "--for 0: the time must be more than 0; use a number and a unit, e.g. 2h30m"),
        (["--for", "abc"], "--for abc: not a duration; use a number and a unit, e.g. 2h30m, 90m, 45s"),
        (["--for", "-5m"], "--for -5m: the time must be more than 0"),
        (["--for", "30"], "--for 30: give a unit, e.g. 30s or 30m"),
        (["--for", "30m2h"], "--for 30m2h: not a duration"),
        (["--for", "1h", "--until", "06:45"], "--for 1h --until 06:45: give one of them"),
        (["--for", "1h", "--calibrate-s", "-1"], "--calibrate-s -1: give 0 (claim unpriced cohorts) or more"),
        (["--until", "25:00"], "--until 25:00: not a time of day; use HH:MM or HH:MM:SS"),
        (["--until", "soon"], "--until soon: not a time; use HH:MM"),
        (["--until", "2001-01-01T00:00"], "--until 2001-01-01T00:00: that time has passed"),
    ],
)
def test_bad_budgets_are_one_line_errors_before_anything_starts(
    tmp_path: Path, args: list[str], message: str
) -> None:
    db = tmp_path / "b.db"
    queue(f"sqlite:///{db}", "--variant", "DQN", "--env", "pendulum")
    before = db.read_bytes()
    res = CliRunner().invoke(app, ["--db", f"sqlite:///{db}", "work", *args])
    assert res.exit_code == 2, res.output
    assert res.output.startswith("Error: ") and res.output.count("\n") == 1, res.output
    assert message in res.output and "Traceback" not in res.output
    assert db.read_bytes() == before, "nothing claimed or written"


def _cohort(recipe: Recipe, key: str, *runs: tuple[str, int]) -> ClaimableCohort:
    content = json.dumps(recipe.to_dict())
    return ClaimableCohort(key, content, "DQN", "pendulum",
                           tuple(ClaimableRun(k, i, steps) for i, (k, steps) in enumerate(runs)))  # fmt: skip


def test_budget_fit_prices_cohorts_by_the_measured_rate_and_their_progress(tmp_path: Path) -> None:
    recipe = load_recipe("smoke", ["pendulum.protocol.learning_episodes=10"])  # 1000 steps per run
    rates = {sweep.cost_key(recipe, "DQN", "pendulum"): sweep.Rate(100.0, 2, "test")}
    fresh = _cohort(recipe, "fresh", ("a", 0), ("b", 0))  # 2 seeds x 1000 steps / 100 per s = 20 s
    resumed = _cohort(recipe, "resumed", ("c", 900), ("d", 950))  # the furthest behind has 100 left: 2 s
    no_ckpt = _cohort(recipe, "no-ckpt", ("e", 900))  # progress without a checkpoint restarts: 10 s
    unpriced = _cohort(load_recipe("smoke", ["network.hidden=[32]"]), "unpriced", ("f", 0))  # no rate
    for key in "cd":
        (tmp_path / f"{key}.pt").write_bytes(b"")
    cohorts = [fresh, resumed, no_ckpt, unpriced]
    fit, over = budget_fit(cohorts, rates, 15.0, tmp_path)
    assert fit == ["resumed", "no-ckpt", "unpriced"]
    assert [(o.cohort.cohort_key, o.seconds, o.left_s) for o in over] == [("fresh", 20.0, 15.0)]
    fit, over = budget_fit(cohorts, rates, 5.0, tmp_path)
    assert fit == ["resumed", "unpriced"] and [o.seconds for o in over] == [20.0, 10.0]
    assert budget_fit(cohorts, rates, 20.0, tmp_path)[0] == ["fresh", "resumed", "no-ckpt", "unpriced"]


def test_plan_work_prices_each_claim_and_hands_it_to_the_first_free_worker(tmp_path: Path) -> None:
    recipe = load_recipe("smoke", ["pendulum.protocol.learning_episodes=10"])  # 1000 steps per run
    rates = {sweep.cost_key(recipe, "DQN", "pendulum"): sweep.Rate(100.0, 2, "test")}
    (tmp_path / "c.pt").write_bytes(b"")
    cohorts = [
        _cohort(recipe, "fresh", ("a", 0), ("b", 0)),  # 20 s
        _cohort(recipe, "resumed", ("c", 900)),  # 1 s: its checkpoint leaves 100 steps
        _cohort(recipe, "no-ckpt", ("e", 900)),  # 10 s: no checkpoint here, it starts over
        _cohort(load_recipe("smoke", ["network.hidden=[32]"]), "unpriced", ("f", 0)),
    ]
    plan = plan_work(cohorts, rates, 2, tmp_path)
    assert [p.seconds for _, p in plan.cohorts] == [20.0, 1.0, 10.0, None]
    assert [(p.steps_left, p.resumes) for _, p in plan.cohorts][:3] == [(1000, 0), (100, 1), (1000, 0)]
    # worker 1 takes the 20 s cohort, worker 2 the 1 s one and then the 10 s one: done at 20 s
    assert (plan.seconds, plan.worker_seconds, plan.unpriced) == (20.0, 31.0, 1)
    assert plan_work(cohorts, rates, 1, tmp_path).seconds == 31.0


def test_work_dry_run_lists_what_is_left_priced_and_changes_nothing(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'plan.db'}"
    ckpt = tmp_path / "ck"
    select = ("--recipe", "smoke", "--variant", "DQN", "--env", "pendulum")
    runner = CliRunner()
    for args in (["queue", *select, "--seeds", "0-1"], ["work", "--checkpoint-dir", str(ckpt)],
                 ["queue", *select, "--seeds", "0-4"]):  # fmt: skip
        res = runner.invoke(app, ["--db", url, *args])
        assert res.exit_code == 0, res.output
    before = runs_frame(url).to_csv()
    plan = [
        "work",
        "-j",
        "2",
        "--cohort",
        "2",
        "--dry-run",
        "--calibrate-s",
        "0",
        "--checkpoint-dir",
        str(ckpt),
    ]
    res = runner.invoke(app, ["--db", url, *plan])
    assert res.exit_code == 0, res.output
    out = res.output
    assert "3 claimable runs in 2 claims" in out, out
    assert re.search(r"1  DQN +pendulum +seeds 2-3 +300 of 300 steps left: about", out), out
    assert re.search(r"2  DQN +pendulum +seeds 4 +300 of 300 steps left: about", out), out
    with Store.open(url) as store:
        rate = sweep.measured_rates(store.cohort_rates())[
            sweep.cost_key(load_recipe("smoke"), "DQN", "pendulum")
        ]
    assert f"{rate.seed_steps_per_s:,.1f} at cohort 2, work on" in out
    # two workers: the cohort of 2 seeds is the longer one
    wall = format_duration(2 * 300 / rate.seed_steps_per_s)
    assert f"Wall time of work -j 2 --cohort 2: about {wall}" in out, out
    assert runs_frame(url).to_csv() == before, "a dry run claims nothing"
    assert runner.invoke(app, ["--db", url, "cancel", "--variant", "DQN"]).exit_code == 0
    res = runner.invoke(app, ["--db", url, *plan])
    assert res.exit_code == 0 and "Nothing is claimable in" in res.output and "Wall time" not in res.output


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--for", "1h"], "--dry-run with --for: the dry run prices the whole queue"),
        (["-j", "0"], "-j 0 --cohort 10: both must be at least 1"),
        (["--calibrate-s", "-2"], "--calibrate-s -2: must be >= 0"),
    ],
)
def test_work_dry_run_bad_options_are_one_line_errors(tmp_path: Path, args: list[str], message: str) -> None:
    db = tmp_path / "x.db"
    res = CliRunner().invoke(app, ["--db", f"sqlite:///{db}", "work", "--dry-run", *args])
    assert res.exit_code == 2 and message in res.output and "Traceback" not in res.output, res.output
    assert not db.exists()


def _work_for(url: str, tmp_path: Path, name: str, budget: float) -> tuple[str, float]:
    """``work --for BUDGET`` in a process of its own: (its log, its seconds); it must exit 0."""
    t0 = time.monotonic()
    proc = start_work(url, tmp_path, name, "--for", f"{budget:g}s", "--calibrate-s", "0")  # claimed unpriced
    try:
        code = wait(proc, 60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    log = (tmp_path / f"{name}.log").read_text()
    assert code == 0, log
    return log, time.monotonic() - t0


@pytest.mark.slow  # two budgets of 15 s: a loaded machine takes seconds to start a worker
def test_work_for_stops_within_its_budget_then_the_next_work_resumes(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'budget.db'}"
    ckpt = tmp_path / "ckpt"
    # runs far longer than the budget; no rate on this database yet, so the cohort is claimed
    queue(url, "--variant", "DQN", "--env", "pendulum", "--set", "pendulum.protocol.learning_episodes=500")
    budget = 15.0
    log, took = _work_for(url, tmp_path, "first", budget)
    # the budget, plus the interpreter's start before it and the checkpoints' write and exit after it
    assert budget <= took < budget + 20, f"took {took:.1f} s on a budget of {budget:g} s\n{log}"
    assert "time is up: workers checkpoint and release their runs" in log
    assert "released [1, 2] back to the queue" in log, log
    last = log.strip().splitlines()[-1]
    assert last.startswith("Time is up (--for 15s): 0 done, 0 failed, 2 queued, 0 running, 0 cancelled"), log
    runs = runs_frame(url)
    assert set(runs["state"]) == {"queued"} and set(runs["attempts"]) == {0}, "released, no attempt spent"
    assert len(list(ckpt.glob("*.pt"))) == 2
    first = runs.set_index("run_id")["learning_steps"].fillna(0)
    if (first > 0).all():
        assert "2 of the queued runs are partly done (the next work here resumes them)" in last

    log, _ = _work_for(url, tmp_path, "second", budget)
    assert "(resuming [1, 2] from checkpoints)" in log and "released [1, 2] back to the queue" in log, log
    with Store.open(url) as store:
        attempts = store.attempts()
    assert [(a["outcome"], a["resumed"]) for a in attempts] == [("released", False)] * 2 + [
        ("released", True)
    ] * 2, "the second work continued from the checkpoints"
    runs = runs_frame(url)
    second = runs.set_index("run_id")["learning_steps"].fillna(0)
    assert (second > first).all() and set(runs["state"]) == {"queued"}, (first, second)
    eps = test_episodes_frame(url)
    for _, g in eps.groupby("run_id"):  # continued: no test episode twice, none missing, none started over
        assert list(g["test_index"]) == list(range(len(g))) and g["learning_steps"].is_monotonic_increasing


def test_a_cohort_that_would_not_finish_in_the_time_left_is_not_claimed(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'over.db'}"
    ckpt = str(tmp_path / "ckpt")
    runner = CliRunner()
    short = ("--set", "pendulum.protocol.learning_episodes=1")
    queue(url, "--variant", "DQN", "--env", "pendulum", "--seeds", "0-1", *short)
    res = runner.invoke(app, ["--db", url, "work", "--checkpoint-dir", ckpt])  # measures DQN's rate here
    assert res.exit_code == 0, res.output
    # seeds 2-3 at 3000 times the length: hours at that rate; seeds 4-5 as long as the measured cohort
    queue(url, "--variant", "DQN", "--env", "pendulum", "--seeds", "2-3",
          "--set", "pendulum.protocol.learning_episodes=3000")  # fmt: skip
    queue(url, "--variant", "DQN", "--env", "pendulum", "--seeds", "4-5", *short)
    t0 = time.monotonic()
    res = runner.invoke(app, ["--db", url, "work", "--checkpoint-dir", ckpt, "--for", "2m", "-j", "2"])
    took = time.monotonic() - t0
    assert res.exit_code == 0, res.output
    assert res.output.count("not claiming DQN pendulum seeds 2-3: about ") == 1, res.output
    assert "Stopped with " in res.output and "of --for 2m left: 4 done, 0 failed, 2 queued" in res.output
    assert took < 90, "it exits when nothing left fits, without waiting for the deadline"
    runs = runs_frame(url).set_index("seed")
    assert list(runs.loc[[2, 3], "state"]) == ["queued"] * 2 and list(runs.loc[[2, 3], "attempts"]) == [0, 0]
    assert list(runs.loc[[4, 5], "state"]) == ["done"] * 2, "the cohort that fits is claimed past it"
    with Store.open(url) as store:
        claimed = {a["run_id"] for a in store.attempts()}
    assert not claimed & set(runs.loc[[2, 3], "run_id"]), "never claimed"


def test_budget_fit_says_how_many_runs_of_a_cohort_over_budget_would_fit(tmp_path: Path) -> None:
    """A cohort too long as a whole may still be worked as a smaller one (``work`` claims that many of
    its runs when nothing fits whole): as many runs as the rate says finish in the time left."""
    recipe = load_recipe("smoke", ["pendulum.protocol.learning_episodes=10"])  # 1000 steps per run
    rates = {sweep.cost_key(recipe, "DQN", "pendulum"): sweep.Rate(100.0, 3, "test")}
    three = _cohort(recipe, "three", ("a", 0), ("b", 0), ("c", 0))  # 30 s whole, 10 s a seed
    fit, over = budget_fit([three], rates, 25.0, tmp_path)
    assert fit == [] and [(o.cohort.cohort_key, o.seconds, o.seeds_that_fit) for o in over] == [
        ("three", 30.0, 2)
    ]
    assert budget_fit([three], rates, 12.0, tmp_path)[1][0].seeds_that_fit == 1
    assert budget_fit([three], rates, 9.0, tmp_path)[1][0].seeds_that_fit == 0  # not even one seed
    assert budget_fit([three], rates, 30.0, tmp_path)[0] == ["three"]


def test_a_cohort_with_no_rate_here_is_priced_by_a_calibration_and_not_claimed_if_too_long(
    tmp_path: Path,
) -> None:
    """A fresh database (or one whose cohorts were imported or resumed) has no measured rate: ``work
    --for`` calibrates the cohort's algorithm and task for ``--calibrate-s`` seconds, as ``queue
    --dry-run`` does, instead of claiming a cohort it cannot price."""
    url = f"sqlite:///{tmp_path / 'fresh.db'}"
    queue(url, "--variant", "DQN", "--env", "pendulum", "--set", "pendulum.protocol.learning_episodes=5000")
    res = CliRunner().invoke(
        app,
        [
            "--db",
            url,
            "work",
            "--checkpoint-dir",
            str(tmp_path / "ckpt"),
            "--for",
            "2m",
            "--calibrate-s",
            "2",
        ],
    )
    assert res.exit_code == 0, res.output
    assert "no rate for DQN pendulum here yet: 2 s of calibration" in res.output, res.output
    assert res.output.count("not claiming DQN pendulum seeds 0-1: about ") == 1, res.output
    with Store.open(url) as store:
        assert store.attempts() == [], "never claimed"


def test_the_end_line_says_which_partly_done_runs_resume_here(tmp_path: Path) -> None:
    """A checkpoint lives on the machine that wrote it: runs partly done elsewhere start over here."""
    from lqrrepro.paths import checkpoint_path
    from lqrrepro.work import partly_done_line

    checkpoint_path(tmp_path, "aaa").write_bytes(b"x")
    both = partly_done_line(["aaa"], tmp_path)
    assert both == "1 of the queued runs are partly done (the next work here resumes them)"
    one = partly_done_line(["aaa", "bbb", "ccc"], tmp_path)
    assert one.startswith(f"3 of the queued runs are partly done, 1 with a checkpoint in {tmp_path} ")
    assert one.endswith("(the next work here resumes those; the others start over)")

"""The worker pool end to end: real ``lqrrepro work`` processes, the real learner, a real SQLite file.

* crash: ``work -j 3`` on the smoke recipe (DQN and DDPG), one worker SIGKILLed mid-cohort, a second
  ``work`` started: every run ends done exactly once, no duplicated or missing test episodes, and the
  killed runs resumed from their checkpoints (provenance says so);
* Ctrl-C: the pool checkpoints, requeues its runs without spending an attempt and exits in seconds;
  the next ``work`` resumes them.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from typer.testing import CliRunner

from lqrrepro.cli import app
from lqrrepro.store import Store
from lqrrepro.store.frames import diagnostics, runs_frame, test_episodes_frame, traces

LAUNCH = "from lqrrepro.cli import main; main()"


def queue(url: str, *args: str) -> None:
    r = CliRunner().invoke(app, ["--db", url, "queue", "--recipe", "smoke", *args], catch_exceptions=False)
    assert r.exit_code == 0, r.output


def start_work(url: str, tmp_path: Path, name: str, *args: str) -> subprocess.Popen:
    log = (tmp_path / f"{name}.log").open("w")
    return subprocess.Popen(
        [
            sys.executable,
            "-c",
            LAUNCH,
            "--db",
            url,
            "work",
            "--checkpoint-dir",
            str(tmp_path / "ckpt"),
            *args,
        ],
        cwd=tmp_path,
        stdout=log,
        stderr=subprocess.STDOUT,
        start_new_session=True,  # its own process group, like a terminal job
    )


def wait(proc: subprocess.Popen, timeout: float) -> int:
    try:
        return proc.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        raise


def running_with_checkpoint(url: str, ckpt: Path) -> dict[str, list[int]]:
    """worker -> its running runs, for runs that wrote a test episode and have a checkpoint on disk."""
    runs = runs_frame(url)
    out: dict[str, list[int]] = {}
    for r in runs[runs["state"] == "running"].itertuples():
        if r.test_index == r.test_index and (ckpt / f"{r.run_key}.pt").exists():  # test_index not NaN
            out.setdefault(r.worker, []).append(int(r.run_id))
    return out


def assert_complete_records(url: str) -> None:
    """Every run done; its test episodes are 0..n-1 without gaps, and reach the run length."""
    runs = runs_frame(url)
    assert set(runs["state"]) == {"done"}, runs[["run_id", "state", "last_error"]]
    eps = test_episodes_frame(url)
    assert not eps.duplicated(["run_id", "test_index"]).any()
    for run_id, group in eps.groupby("run_id"):
        assert list(group["test_index"]) == list(range(len(group))), f"run {run_id} has gaps"
        last = group.iloc[-1]
        if last["env"] == "flyer":
            assert last["learning_steps"] == 600
        else:
            assert last["learning_episodes"] == 3 and len(group) == 3
    assert set(eps["run_id"]) == set(runs["run_id"])
    assert set(traces(url)["run_id"]) == set(runs["run_id"]), "every run keeps at least its last trace"
    assert sorted(diagnostics(url)["run_id"]) == sorted(runs["run_id"])


@pytest.mark.parametrize(
    "backend", ["sqlite", pytest.param("postgresql", marks=[pytest.mark.postgres, pytest.mark.slow])]
)
def test_crash_one_worker_killed_then_resumed(
    backend: str, tmp_path: Path, request: pytest.FixtureRequest
) -> None:
    url = f"sqlite:///{tmp_path / 'crash.db'}" if backend == "sqlite" else request.getfixturevalue("pg_url")
    ckpt = tmp_path / "ckpt"
    queue(url, "--variant", "DQN", "--variant", "DDPG")
    first = start_work(url, tmp_path, "first", "-j", "3", "--cohort", "2", "--lease", "3")
    second = None
    try:
        killed: list[int] = []
        held: set[int] = set()
        deadline = time.monotonic() + 600  # generous: a loaded machine starts workers slowly
        while not killed and time.monotonic() < deadline:
            for worker, _ in running_with_checkpoint(url, ckpt).items():
                os.kill(int(worker.rsplit(":", 1)[1]), signal.SIGKILL)
                time.sleep(0.2)
                # what it held when it died (it may have moved on to a new cohort just before the kill)
                killed = running_with_checkpoint(url, ckpt).get(worker, [])
                runs = runs_frame(url)
                held = {
                    int(i) for i in runs[(runs["worker"] == worker) & (runs["state"] == "running")]["run_id"]
                }
                break
            time.sleep(0.05)
        assert killed, "no worker was caught mid-cohort with a checkpoint"
        second = start_work(url, tmp_path, "second", "-j", "1", "--cohort", "2", "--lease", "3")
        assert wait(first, 240) == 0, (tmp_path / "first.log").read_text()
        assert wait(second, 240) == 0, (tmp_path / "second.log").read_text()
    finally:
        for p in (first, second):
            if p is not None and p.poll() is None:
                os.killpg(p.pid, signal.SIGKILL)

    assert "died" in (tmp_path / "first.log").read_text()
    assert_complete_records(url)
    with Store.open(url) as store:
        attempts = store.attempts()
    done = [a["run_id"] for a in attempts if a["outcome"] == "done"]
    assert sorted(done) == sorted(set(done)) and len(done) == 12, "every run done exactly once"
    logs = "".join(p.read_text() for p in sorted(tmp_path.glob("*.log")))
    for run_id in held:
        mine = [a for a in attempts if a["run_id"] == run_id]
        assert [a["outcome"] for a in mine] == ["lost", "done"], (mine, logs)
        assert mine[0]["worker"] != mine[1]["worker"]
        if run_id in killed:
            assert mine[1]["resumed"] is True, ("the reclaimed run continued from its checkpoint", mine, logs)
    others = [a for a in attempts if a["run_id"] not in held]
    assert all(a["outcome"] == "done" and not a["resumed"] for a in others), (others, logs)
    assert all(a["torch_version"] and a["python_version"] and a["cohort_size"] == 2 for a in attempts)
    assert not list(ckpt.glob("*.pt")), "checkpoints of done runs are removed"


def test_sigint_releases_runs_then_next_work_resumes(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'sigint.db'}"
    ckpt = tmp_path / "ckpt"
    queue(url, "--variant", "DQN", "--env", "pendulum", "--set", "pendulum.protocol.learning_episodes=8")
    proc = start_work(url, tmp_path, "first", "-j", "1")
    try:
        deadline = time.monotonic() + 90
        while not running_with_checkpoint(url, ckpt) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert running_with_checkpoint(url, ckpt), "the cohort never reached a checkpoint"
        t0 = time.monotonic()
        os.killpg(proc.pid, signal.SIGINT)  # Ctrl-C: the whole foreground group gets it
        code = wait(proc, 30)
        took = time.monotonic() - t0
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    log = (tmp_path / "first.log").read_text()
    assert code == 130, log
    assert took < 10, f"took {took:.1f} s to stop"
    runs = runs_frame(url)
    assert set(runs["state"]) == {"queued"} and set(runs["attempts"]) == {0}, (
        "released without using an attempt"
    )
    assert "released" in log
    assert len(list(ckpt.glob("*.pt"))) == 2

    again = start_work(url, tmp_path, "second", "-j", "1")
    assert wait(again, 120) == 0, (tmp_path / "second.log").read_text()
    runs = runs_frame(url)
    assert set(runs["state"]) == {"done"}
    eps = test_episodes_frame(url)
    assert [list(g["test_index"]) for _, g in eps.groupby("run_id")] == [list(range(8))] * 2
    with Store.open(url) as store:
        attempts = store.attempts()
    assert [(a["outcome"], a["resumed"]) for a in attempts] == [("released", False)] * 2 + [
        ("done", True)
    ] * 2

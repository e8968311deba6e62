"""``lqrrepro submit slurm``: the batch script, its refusals, and a real single-node Slurm.

The real test needs slurmctld and slurmd on this host (``.ci/start-slurm`` starts them and prints
``export LQRREPRO_TEST_SLURM=1``) and a PostgreSQL server (two array tasks share one queue). Without
them it skips, with the reason ``.ci/run`` recorded when Slurm could not start; under CI a missing
Slurm without a recorded reason is a failure.
"""

from __future__ import annotations

import os
import re
import subprocess
import time
from pathlib import Path

import pytest
from typer.testing import CliRunner

from lqrrepro.cli import app
from lqrrepro.slurm import SlurmJob, batch_script, time_limit_s
from lqrrepro.store import Store
from lqrrepro.store.frames import runs_frame, test_episodes_frame

SLURM_ENV = "LQRREPRO_TEST_SLURM"
SLURM_SKIP_ENV = "LQRREPRO_TEST_SLURM_SKIP"


def cli(url: str, *args: str):
    return CliRunner().invoke(app, ["--db", url, *args])


def need_slurm() -> None:
    if os.environ.get(SLURM_ENV) == "1":
        return
    reason = os.environ.get(SLURM_SKIP_ENV)
    if reason:
        pytest.skip(f"no Slurm on this host: {reason}")
    if os.environ.get("CI"):
        pytest.fail(f"CI is set but neither {SLURM_ENV} nor {SLURM_SKIP_ENV}: .ci/run must start Slurm")
    pytest.skip(f"{SLURM_ENV} not set (eval $(.ci/start-slurm) starts a single-node Slurm on 127.0.0.1)")


def test_dry_run_prints_the_array_script(tmp_path: Path) -> None:
    url = "postgresql+psycopg://lab@db.lab/lqrrepro"
    r = cli(url, "submit", "slurm", "--tasks", "4", "-j", "8", "--time", "12:00:00", "-p", "cpu", "-A", "rl",
            "--max-running", "2", "--grace", "600", "--checkpoint-dir", str(tmp_path / "ck"),
            "--sbatch-arg=--exclusive", "--dry-run")  # fmt: skip
    assert r.exit_code == 0, r.output
    directives = re.findall(r"^#SBATCH (\S+)$", r.stdout, re.M)
    assert {"--array=0-3%2", "--cpus-per-task=8", "--time=12:00:00", "--signal=B:USR1@600",
            "--partition=cpu", "--account=rl", "--requeue", "--exclusive", "--nodes=1",
            "--ntasks=1"} <= set(directives)  # fmt: skip
    assert f"export LQRREPRO_DB={url}" in r.stdout
    (last,) = [ln for ln in r.stdout.splitlines() if ln.startswith("exec ")]
    assert last.endswith(f"work -j 8 --checkpoint-dir {tmp_path / 'ck'}"), "exec: the pool gets the signal"
    assert "sbatch" not in r.stderr


def test_sqlite_path_is_made_absolute_for_the_tasks(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    r = cli("sqlite:///rel.db", "submit", "slurm", "--time", "30", "--grace", "60", "--dry-run")
    assert r.exit_code == 0, r.output
    assert f"export LQRREPRO_DB=sqlite:///{tmp_path / 'rel.db'}" in r.stdout


def test_absolute_url_expands_home_and_leaves_other_databases_alone(monkeypatch: pytest.MonkeyPatch,
                                                                    tmp_path: Path) -> None:  # fmt: skip
    from lqrrepro.store.engine import absolute_url

    monkeypatch.setenv("HOME", str(tmp_path))
    assert absolute_url("sqlite:///~/q.db") == f"sqlite:///{tmp_path / 'q.db'}"
    pg = "postgresql+psycopg://u:secret@db.example:5432/queue"
    assert absolute_url(pg) == pg


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--tasks", "2", "--time", "1:00:00"], "--tasks 2 with a SQLite database: SQLite serves one host"),
        (["--time", "1h"], "--time '1h' is not a Slurm time limit"),
        (["--time", "4:00"], "--grace 300: the warning must come after the start and before the time limit"),
        (["--time", "1:00:00", "-j", "0"], "-j 0: need at least one worker"),
        (["--time", "1:00:00", "--sbatch-arg", "exclusive"], "--sbatch-arg 'exclusive': give one sbatch"),
    ],
)
def test_bad_options_are_refused_in_one_line(sqlite_url: str, args: list[str], message: str) -> None:
    r = cli(sqlite_url, "submit", "slurm", *args, "--dry-run")
    assert r.exit_code == 2
    assert r.stderr.startswith(f"Error: {message}") and r.stderr.count("\n") == 1, r.stderr


def test_nothing_queued_is_refused_before_sbatch(sqlite_url: str) -> None:
    Store.open(sqlite_url).close()
    r = cli(sqlite_url, "submit", "slurm", "--time", "1:00:00")
    assert r.exit_code == 2 and "nothing is queued" in r.stderr


def test_time_limits_in_slurm_formats() -> None:
    assert [time_limit_s(t) for t in ("45", "10:30", "2:00:00", "1-0", "1-2:30", "1-0:0:10")] == [
        2700, 630, 7200, 86400, 95400, 86410,
    ]  # fmt: skip
    script = batch_script(SlurmJob("sqlite:////x.db", 1, 2, "2:00:00", Path("/c"), Path("/l"), Path("/w")))
    assert "--cpus-per-task=2" in script and "exec " in script


# ------------------------------------------------------------------------------------------------
# A real Slurm: slurmctld + slurmd on 127.0.0.1, two array tasks on one PostgreSQL queue.


def _wait_for(what: str, predicate, timeout: float, job: str):  # noqa: ANN001, ANN202
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        value = predicate()
        if value:
            return value
        time.sleep(0.5)
    queue = subprocess.run(["squeue", "-j", job], capture_output=True, text=True).stdout
    pytest.fail(f"timed out after {timeout:.0f} s waiting for {what}; squeue:\n{queue}")


def test_array_job_does_every_run_once_and_survives_the_warning_signal(pg_url: str, tmp_path: Path) -> None:
    need_slurm()
    episodes = 20  # long enough that the warning lands mid-run (tests at every episode), short for the suite
    r = cli(pg_url, "queue", "--recipe", "smoke", "--variant", "DQN", "--variant", "DQN-LQR", "--env",
            "pendulum", "--set", f"pendulum.protocol.learning_episodes={episodes}")  # fmt: skip
    assert r.exit_code == 0, r.output
    logs = tmp_path / "logs"
    r = cli(pg_url, "submit", "slurm", "--tasks", "2", "-j", "1", "--time", "0:20:00", "--grace", "120",
            "--checkpoint-dir", str(tmp_path / "ckpt"), "--log-dir", str(logs),
            "-J", "lqrrepro-test")  # fmt: skip
    assert r.exit_code == 0, r.output
    job = re.search(r"Submitted array job (\d+)", r.stdout).group(1)  # type: ignore[union-attr]
    try:
        log0 = logs / f"lqrrepro-test_{job}_0.out"

        def task0_runs() -> list[int] | None:
            m = log0.exists() and re.search(r"seeds 0-1 \(runs \[([\d, ]+)\]\)", log0.read_text())
            return [int(x) for x in m.group(1).split(",")] if m else None

        mine = _wait_for("task 0 to claim a cohort", task0_runs, 180, job)

        def midway() -> bool:
            runs = runs_frame(pg_url).set_index("run_id")
            return bool((runs.loc[mine, "test_index"].fillna(-1) >= 2).all())

        _wait_for("task 0's runs to be tested twice", midway, 180, job)
        warn = ["scancel", "--batch", "--signal=USR1", f"{job}_0"]
        sig = subprocess.run(warn, capture_output=True, text=True)
        assert sig.returncode == 0, sig.stderr

        def all_done() -> bool:
            return bool((runs_frame(pg_url)["state"] == "done").all())

        _wait_for("every run to be done", all_done, 600, job)

        def ended() -> bool:
            return not subprocess.run(
                ["squeue", "-h", "-j", job], capture_output=True, text=True
            ).stdout.strip()

        _wait_for("the array job to end", ended, 120, job)
    finally:
        subprocess.run(["scancel", job], capture_output=True)

    text0 = log0.read_text()
    assert "stopping: workers checkpoint and release their runs" in text0, text0
    released = re.search(r"released \[([\d, ]+)\] back to the queue", text0)
    assert released and sorted(int(x) for x in released.group(1).split(",")) == sorted(mine), text0
    runs = runs_frame(pg_url)
    assert len(runs) == 4 and set(runs["state"]) == {"done"}
    eps = test_episodes_frame(pg_url)
    for run_id, g in eps.groupby("run_id"):
        assert sorted(g["test_index"]) == list(range(len(g))), f"run {run_id}: test episodes missing or twice"
        assert g["learning_episodes"].max() == episodes
    with Store.open(pg_url) as store:
        for run_id in runs["run_id"]:
            att = store.attempts(int(run_id))
            outcomes = [a["outcome"] for a in att]
            assert outcomes.count("done") == 1, (run_id, outcomes)
            if run_id in mine:
                assert outcomes == ["released", "done"], (run_id, outcomes)
                assert att[1]["resumed"] and att[1]["worker"] != att[0]["worker"], "another task resumed it"
            else:
                assert outcomes == ["done"], (run_id, outcomes)

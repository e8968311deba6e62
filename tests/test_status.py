"""``lqrrepro status``: cohort rows, progress, rates and ETAs from what workers write; 80 columns; JSON.

The database is filled through the store's API as a worker would (claims, fenced record writes with
the learner's wall time), so the numbers below follow from those records alone.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from lqrrepro.cli import app
from lqrrepro.store import Provenance, Store
from lqrrepro.store.progress import recent_rate

PROV = Provenance(lqrrepro_version="0.test", python_version="3.x", device="cpu")
LONG_WORKER = "node-042.gpu-partition.cluster.example.org:1234567"


def cli(url: str, *args: str, columns: int = 80):
    return CliRunner().invoke(app, ["--db", url, "status", *args], env={"COLUMNS": str(columns)})


class Rec:
    def __init__(self, seed: int, i: int, steps: int, wall: float) -> None:
        self.seed, self.test_index, self.learning_episodes, self.learning_steps = seed, i, steps // 100, steps
        self.learning_time, self.return_, self.steps, self.jerk, self.wall_time = (
            steps * 0.03,
            -5.0,
            100,
            0.1,
            wall,
        )


@pytest.fixture
def sweep_db(tmp_path: Path) -> str:
    """DQN pendulum seeds 0-1 at 300 of 1000 steps, 10 steps/s per seed; DQN flyer seeds 0-1 just
    claimed (no test yet, 600 steps each); DDPG pendulum seeds 0-1 queued; DDPG flyer cancelled."""
    url = f"sqlite:///{tmp_path / 's.db'}"
    run = CliRunner().invoke(app, ["--db", url, "queue", "--recipe", "smoke", "--variant", "DQN", "--variant",
                                   "DDPG", "--env", "pendulum", "--env", "flyer",
                                   "--set", "pendulum.protocol.learning_episodes=10"])  # fmt: skip
    assert run.exit_code == 0, run.output
    with Store.open(url) as store:
        c = store.claim(worker=LONG_WORKER, host="node-042", cohort_size=2, lease_s=600, provenance=PROV)
        assert c is not None and c.variant == "DQN" and c.env == "pendulum"
        # wall time: 10 s per 100 steps, but the first test came after a slow start (outside the window)
        recs = {r.run_id: [Rec(r.seed, i, 100 * (i + 1), w) for i, w in enumerate([500.0, 510.0, 520.0])]
                for r in c.runs}  # fmt: skip
        store.write_records(c.token, recs)
        c2 = store.claim(worker="vm:42", host="vm", cohort_size=2, lease_s=600, provenance=PROV)
        assert c2 is not None and (c2.variant, c2.env) == ("DQN", "flyer")
    assert (
        CliRunner().invoke(app, ["--db", url, "cancel", "--variant", "DDPG", "--env", "flyer"]).exit_code == 0
    )
    return url


def test_one_row_per_cohort_with_progress_rate_and_eta_in_80_columns(sweep_db: str) -> None:
    r = cli(sweep_db)
    assert r.exit_code == 0, r.output
    lines = r.stdout.splitlines()
    assert max(len(ln) for ln in lines) <= 80, "\n".join(lines)
    assert lines[0] == "0/6 runs done, 4 running, 2 queued, 2 cancelled"
    assert lines[2].startswith("in sqlite:///") and lines[2].endswith("s.db")
    # 20 seed-steps/s (2 seeds x 10 steps/s); left: 2 x 700 + 2 x 600 + 2 x 1000 = 4600 -> 230 s
    assert lines[1] == "20 seed-steps/s over the last 5 min, 4,600 seed-steps left, ETA 3m50s"
    dqn = [ln for ln in lines if ln.split()[:3] == ["DQN", "pendulum", "0-1"]]
    flyer = [ln for ln in lines if ln.split()[:3] == ["DQN", "flyer", "0-1"]]
    assert len(dqn) == len(flyer) == 1 and not [ln for ln in lines if "DDPG" in ln], "one row per cohort"
    assert "node-042" in dqn[0] and "…" in dqn[0], "a long worker name is shortened, not the other columns"
    assert dqn[0].split()[-5:] == ["9/30", "s", "30%", "20", "1m10s"]
    assert flyer[0].split()[-5:] == ["0/30", "s", "0%", "-", "-"], "no rate before a second test"


def test_json_has_the_same_numbers(sweep_db: str) -> None:
    r = cli(sweep_db, "--json")
    assert r.exit_code == 0, r.output
    data = json.loads(r.stdout)
    assert data["counts"]["running"] == 4 and data["counts"]["queued"] == 2
    assert data["seed_steps_per_s"] == pytest.approx(20.0) and data["eta_s"] == pytest.approx(230.0)
    (dqn,) = [c for c in data["cohorts"] if (c["variant"], c["env"]) == ("DQN", "pendulum")]
    assert dqn["seeds"] == [0, 1] and dqn["run_steps"] == 1000 and dqn["run_episodes"] == 10
    assert dqn["learning_time_s"] == pytest.approx(9.0) and dqn["eta_s"] == pytest.approx(70.0)
    assert [run["tests"] for run in dqn["runs"]] == [3, 3]


def test_work_shows_the_rate_and_eta_status_shows(sweep_db: str, tmp_path: Path) -> None:
    from lqrrepro.work import Pool, WorkOptions

    pool = Pool(WorkOptions(url=sweep_db, checkpoint_dir=tmp_path / "ck"))
    try:
        progress = pool.progress()
    finally:
        pool.store.close()
    assert progress is not None
    assert progress.rate == pytest.approx(20.0) and progress.eta_s == pytest.approx(230.0)
    assert progress.steps_left == 4600


def test_runs_view_has_one_row_per_run_and_counts(sweep_db: str) -> None:
    r = cli(sweep_db, "--runs")
    assert r.exit_code == 0, r.output
    lines = r.stdout.splitlines()
    assert max(len(ln) for ln in lines) <= 80
    assert any(ln.split() == ["total", "2", "4", "0", "0", "2"] for ln in lines), r.stdout
    running = [ln for ln in lines if ln.split() and ln.split()[0].isdigit() and "DQN" in ln]
    assert len(running) == 4 and sum("9/30 s" in ln for ln in running) == 2


def test_wide_terminal_shows_the_whole_worker_name(sweep_db: str) -> None:
    r = cli(sweep_db, columns=160)
    assert LONG_WORKER in r.stdout


def test_recent_rate_uses_the_last_minutes_of_wall_time() -> None:
    tests = [(100, 10.0), (200, 100.0), (300, 400.0), (600, 500.0), (900, 600.0)]
    assert recent_rate(tests, window_s=250.0) == pytest.approx(3.0)  # 400..600 s: 600 steps / 200 s
    assert recent_rate(tests, window_s=50.0) == pytest.approx(3.0), "at least the last two tests"
    assert recent_rate(tests[:1]) is None and recent_rate([(100, 5.0), (100, 6.0)]) is None

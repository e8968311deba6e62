"""The worker pool when the database or a disk fails under it: real ``lqrrepro work`` processes, a real
PostgreSQL server restarted under them, a real SQLite lock held by another process, real full disks
(small tmpfs mounts). Each test's docstring says what it asserts.
"""

from __future__ import annotations

import errno
import hashlib
import os
import signal
import sqlite3
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import torch
from pg_server import fill, private_pg, tmpfs
from sqlalchemy import create_engine, text
from sqlalchemy.pool import NullPool
from test_work_crash import assert_complete_records, queue, start_work, wait

from lqrrepro import work
from lqrrepro.learn.checkpoint import write_atomic
from lqrrepro.store import Provenance, Store
from lqrrepro.store.errors import DatabaseUnavailable
from lqrrepro.store.frames import runs_frame

PROV = Provenance(lqrrepro_version="test", python_version="3", device="cpu")


def records_written(url: str) -> int:
    """Test episodes in the database, or -1 while it cannot be read."""
    engine = create_engine(url, poolclass=NullPool)
    try:
        with engine.connect() as conn:
            return int(conn.execute(text("SELECT count(*) FROM test_episodes")).scalar_one())
    except Exception:  # noqa: BLE001 - the server is restarting
        return -1
    finally:
        engine.dispose()


def wait_for(condition, timeout: float, what: str) -> None:  # noqa: ANN001
    deadline = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.2)


def log_of(tmp_path: Path, name: str) -> str:
    return (tmp_path / f"{name}.log").read_text()


def sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


# ------------------------------------------------------------------------------------------------
# Outages
# ------------------------------------------------------------------------------------------------


@pytest.mark.postgres
def test_retry_bridges_a_stopped_server_and_then_gives_up(monkeypatch: pytest.MonkeyPatch) -> None:
    """The worker's bounded retry: a ``mark_resumed`` (the first write after a claim) issued while the
    server is down waits, warns, and lands once the server is back; with the server down for longer
    than the retries, the call ends with one DatabaseUnavailable line, not a hang."""
    with private_pg() as pg, Store.open(pg.url) as store:
        from lqrrepro.recipe import load_recipe
        from lqrrepro.store import sweep

        smoke = load_recipe("smoke")
        store.queue(sweep.expand(smoke, sweep.select(smoke, ["DQN"], ["pendulum"])))
        claim = store.claim(worker="w", host="h", cohort_size=2, lease_s=600, provenance=PROV)
        assert claim is not None
        pg.stop()
        restarter = threading.Timer(2.5, pg.start)
        restarter.start()
        warnings: list[str] = []
        try:
            t0 = time.monotonic()
            work.retry_db(lambda: store.mark_resumed(claim.token, {r.run_id: True for r in claim.runs}),
                          warnings.append)  # fmt: skip
            waited = time.monotonic() - t0
        finally:
            restarter.join()
        assert waited >= 2.0 and warnings, (waited, warnings)
        assert all("cannot use database" in w and "retrying in" in w for w in warnings), warnings
        assert [a["resumed"] for a in store.attempts()] == [True, True]

        monkeypatch.setattr(work, "DB_RETRY_DELAYS_S", (0.1, 0.2))
        pg.stop()
        warnings.clear()
        with pytest.raises(DatabaseUnavailable, match="cannot use database postgresql"):
            work.retry_db(lambda: store.heartbeat(claim.token, 60), warnings.append)
        assert len(warnings) == 2
        pg.start()


@pytest.mark.slow
@pytest.mark.postgres
def test_postgres_restart_during_work_costs_no_run(tmp_path: Path) -> None:
    """``pg_ctl restart`` while ``work -j 2`` trains the smoke recipe (DQN), then a 10 s stop: the
    workers warn and retry (their writes, or their heartbeats), carry on without a restart of ``work``,
    and every run ends done on its first attempt with every test episode, trace and diagnostic (no run
    and no record lost)."""
    with private_pg() as pg:
        url = pg.url
        queue(url, "--variant", "DQN")
        proc = start_work(url, tmp_path, "work", "-j", "2", "--cohort", "2", "--lease", "30")
        try:
            wait_for(lambda: records_written(url) >= 2, 240, "the first test episodes")
            pg.restart()
            n = records_written(url)
            wait_for(lambda: records_written(url) > n, 240, "test episodes after the restart")
            pg.stop()
            time.sleep(10)
            pg.start()
            assert wait(proc, 600) == 0, log_of(tmp_path, "work")
        finally:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGKILL)
        log = log_of(tmp_path, "work")
        assert "retrying in" in log or "heartbeat failed: cannot use database" in log, log
        assert "died" not in log and "Traceback" not in log, log
        assert_complete_records(url)
        with Store.open(url) as store:
            attempts = store.attempts()
        assert len(attempts) == 6 and {a["outcome"] for a in attempts} == {"done"}, attempts
        assert all(a["attempt"] == 1 for a in attempts)


@pytest.mark.slow
def test_sqlite_locked_past_the_busy_timeout_stops_the_worker_with_one_line(tmp_path: Path) -> None:
    """Another process holds the SQLite write lock for longer than the busy timeout (1 s here, set with
    ``?timeout=1``) until the worker gave up: the worker warns on each try, then stops with one line
    naming the lock; ``work`` exits 1 with one "every worker died" line, no traceback, no restart.
    The file is intact, and once the lock is gone a fresh ``work`` finishes every run (the stopped
    attempts end as lost) with every record."""
    db = tmp_path / "locked.db"
    url = f"sqlite:///{db}?timeout=1"
    queue(url, "--variant", "DQN", "--env", "pendulum")
    proc = start_work(url, tmp_path, "first", "-j", "1", "--cohort", "2", "--lease", "3")
    holder = None
    try:
        wait_for(lambda: records_written(f"sqlite:///{db}") >= 1, 240, "a test episode")
        holder = subprocess.Popen(
            [sys.executable, "-c",
             "import sqlite3, sys, time\n"
             f"c = sqlite3.connect({str(db)!r}, isolation_level=None)\n"
             "c.execute('BEGIN IMMEDIATE'); print('locked', flush=True); sys.stdin.readline(); c.rollback()"],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
        )  # fmt: skip
        assert holder.stdout is not None and holder.stdout.readline().strip() == "locked"
        t0 = time.monotonic()
        rc = wait(proc, 300)
        stopped_after = time.monotonic() - t0
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        if holder is not None:  # the lock is held until the worker has given up
            holder.communicate("release\n", timeout=60)
    log = log_of(tmp_path, "first")
    assert rc == 1, log
    # the retries are bounded (~30 s after the worker's next write), not a loop; generous under load
    assert stopped_after < 180, (stopped_after, log)
    assert "Traceback" not in log, log
    assert log.count("retrying in") >= 5 and "stayed locked longer than its busy timeout (1 s)" in log, log
    died = [ln for ln in log.splitlines() if ln.startswith("worker ") and " died (" in ln]
    assert len(died) == 1 and "another process holds its write lock" in died[0], log
    assert log.rstrip().endswith("Error: every worker died (the reasons are above); run lqrrepro work again")
    with sqlite3.connect(db) as con:
        assert con.execute("PRAGMA integrity_check").fetchone() == ("ok",)

    second = start_work(url, tmp_path, "second", "-j", "1", "--cohort", "2", "--lease", "3")
    assert wait(second, 300) == 0, log_of(tmp_path, "second")
    assert_complete_records(url)
    with Store.open(url) as store:
        attempts = store.attempts()
    assert [a["outcome"] for a in attempts] == ["lost", "lost", "done", "done"], attempts


# ------------------------------------------------------------------------------------------------
# Full disks
# ------------------------------------------------------------------------------------------------


def test_checkpoint_write_on_a_full_disk_keeps_the_last_good_one(tmp_path: Path) -> None:
    """write_atomic on a full tmpfs: the write fails with ENOSPC, the previous checkpoint is still
    there byte for byte and loads, and no temporary file is left behind."""
    with tmpfs(tmp_path / "disk", "1m") as disk:
        path = disk / "run.pt"
        good = {"w": torch.arange(1000, dtype=torch.float32)}
        write_atomic(good, path)
        before = path.read_bytes()
        fill(disk)
        with pytest.raises(OSError) as e:
            write_atomic({"w": torch.zeros(100_000)}, path)
        assert e.value.errno == errno.ENOSPC
        assert path.read_bytes() == before
        assert torch.equal(torch.load(path, weights_only=True)["w"], good["w"])
        assert sorted(p.name for p in disk.iterdir()) == ["filler", "run.pt"]


@pytest.mark.slow
def test_full_checkpoint_disk_during_work(tmp_path: Path) -> None:
    """The checkpoint directory (a 16 MB tmpfs) fills up while runs have checkpoints: ``work`` resumes
    them, warns at each checkpoint it cannot write, keeps training, and finishes every run with every
    record; each attempt records the failure (ENOSPC) in its error; the last good checkpoints stay
    in place byte for byte, and no temporary file is left."""
    with tmpfs(tmp_path / "ckpt", "16m") as ckpt:
        url = f"sqlite:///{tmp_path / 'full.db'}"
        queue(url, "--variant", "DQN", "--env", "pendulum")
        first = start_work(url, tmp_path, "first", "-j", "1", "--cohort", "2", "--keep-checkpoints")
        try:
            wait_for(lambda: len(list(ckpt.glob("*.pt"))) == 2, 240, "both checkpoints")
            first.send_signal(signal.SIGINT)
            assert wait(first, 120) == 130, log_of(tmp_path, "first")
        finally:
            if first.poll() is None:
                os.killpg(first.pid, signal.SIGKILL)
        assert set(runs_frame(url)["state"]) == {"queued"}
        good = {p.name: sha(p) for p in ckpt.glob("*.pt")}
        filler = fill(ckpt)

        second = start_work(url, tmp_path, "second", "-j", "1", "--cohort", "2", "--keep-checkpoints")
        assert wait(second, 300) == 0, log_of(tmp_path, "second")
        log = log_of(tmp_path, "second")
        assert "resuming" in log and "Traceback" not in log, log
        not_written = [ln for ln in log.splitlines() if "not written (No space left on device)" in ln]
        assert not_written and all("the last good checkpoint is kept and training goes on" in ln
                                   for ln in not_written), log  # fmt: skip
        assert {p.name: sha(p) for p in ckpt.glob("*.pt")} == good
        assert sorted(p.name for p in ckpt.iterdir()) == sorted([*good, filler.name])
        for p in ckpt.glob("*.pt"):
            torch.load(p, weights_only=True)
    assert_complete_records(url)
    with Store.open(url) as store:
        attempts = store.attempts()
    assert [a["outcome"] for a in attempts] == ["released", "released", "done", "done"], attempts
    for a in attempts[2:]:
        assert a["resumed"] is True
        assert "not written (No space left on device)" in (a["error"] or ""), a
        assert (a["error"] or "").count("\n") == 0, "each message is recorded once"


@pytest.mark.slow
def test_full_database_disk_stops_workers_cleanly(tmp_path: Path) -> None:
    """The SQLite file's disk (an 8 MB tmpfs) fills up during ``work``: writes fail with "database or
    disk is full", the worker retries, then stops with one line saying the disk is full; ``work``
    exits 1 without a traceback. The file passes SQLite's integrity check, and once space is freed a
    fresh ``work`` resumes the runs from their checkpoints and finishes them with every record."""
    with tmpfs(tmp_path / "dbdisk", "8m") as disk:
        url = f"sqlite:///{disk / 'full.db'}"
        queue(url, "--variant", "DQN", "--env", "pendulum")
        first = start_work(url, tmp_path, "first", "-j", "1", "--cohort", "2", "--lease", "3")
        try:
            wait_for(lambda: records_written(url) >= 1, 240, "a test episode")
            filler = fill(disk)
            assert wait(first, 400) == 1, log_of(tmp_path, "first")
        finally:
            if first.poll() is None:
                os.killpg(first.pid, signal.SIGKILL)
        log = log_of(tmp_path, "first")
        assert "Traceback" not in log and "retrying in" in log, log
        died = [ln for ln in log.splitlines() if ln.startswith("worker ") and " died (" in ln]
        assert len(died) == 1 and "its disk is full" in died[0], log
        filler.unlink()
        with sqlite3.connect(disk / "full.db") as con:
            assert con.execute("PRAGMA integrity_check").fetchone() == ("ok",)
        second = start_work(url, tmp_path, "second", "-j", "1", "--cohort", "2", "--lease", "3")
        assert wait(second, 300) == 0, log_of(tmp_path, "second")
        assert_complete_records(url)
        with Store.open(url) as store:
            attempts = store.attempts()
        assert [a["outcome"] for a in attempts] == ["lost", "lost", "done", "done"], attempts
        assert all(a["resumed"] for a in attempts[2:]), "the runs resumed from their checkpoints"

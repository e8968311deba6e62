"""The soak: the whole smoke sweep (12 variants x 3 tasks x 2 seeds) under ``work -j 3`` while a worker
is SIGKILLed every 20 s for 2 minutes, then finished by a fresh ``work``, on a real SQLite file."""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path

import pytest
from test_work_crash import assert_complete_records, queue, start_work, wait

from lqrrepro.store import Store
from lqrrepro.store.frames import runs_frame

KILL_EVERY_S = 20.0
KILLING_FOR_S = 120.0


@pytest.mark.slow
def test_soak_a_worker_killed_every_20_s(tmp_path: Path) -> None:
    """Every 20 s for 2 minutes one worker holding runs is SIGKILLed (a new ``work -j 3`` is started
    whenever every worker of the current one is dead); then a fresh ``work`` finishes the sweep.
    Asserts: every one of the 72 runs is done exactly once (one "done" attempt each), its test episodes
    are complete without gaps or duplicates, with a trace and diagnostics; every kill shows as "lost"
    attempts of the runs the killed worker held; no run failed."""
    url = f"sqlite:///{tmp_path / 'soak.db'}"
    queue(url, "--all")
    args = ("-j", "3", "--cohort", "2", "--lease", "10")
    pools = [start_work(url, tmp_path, "pool0", *args)]
    killed: dict[str, set[int]] = {}  # every worker killed -> the runs it held when it died
    kills = int(KILLING_FOR_S // KILL_EVERY_S)
    try:
        deadline = time.monotonic() + 900
        while not len(runs_frame(url, states=["running"])):  # the clock starts at the first claim
            assert time.monotonic() < deadline, (tmp_path / "pool0.log").read_text()
            time.sleep(0.5)
        next_kill = time.monotonic() + KILL_EVERY_S
        while sum(1 for r in killed.values() if r) < kills:
            assert time.monotonic() < deadline + KILLING_FOR_S * 3, ("kills took too long", killed)
            if pools[-1].poll() is not None:  # all its workers are dead (or it finished): go on
                pools.append(start_work(url, tmp_path, f"pool{len(pools)}", *args))
            if time.monotonic() >= next_kill:
                runs = runs_frame(url, states=["running"])
                runs = runs[~runs["worker"].isin(list(killed))]
                # spare runs lost twice already: a third loss would use up their last attempt
                runs = runs[runs["attempts"] < 3]
                if len(runs):
                    worker = str(runs.iloc[0]["worker"])
                    try:
                        os.kill(int(worker.rsplit(":", 1)[1]), signal.SIGKILL)
                    except ProcessLookupError:  # it died on its own meanwhile
                        pass
                    time.sleep(0.3)  # what it held when it died (it may have moved on just before)
                    held = runs_frame(url, states=["running"])
                    killed[worker] = {int(i) for i in held[held["worker"] == worker]["run_id"]}
                    if killed[worker]:  # a kill between two cohorts costs nothing: kill another
                        next_kill += KILL_EVERY_S
            time.sleep(0.2)
        for p in pools:
            wait(p, 3600)
        final = start_work(url, tmp_path, "final", *args)
        assert wait(final, 3600) == 0, (tmp_path / "final.log").read_text()
    finally:
        for p in pools:
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGKILL)

    costly = {w: r for w, r in killed.items() if r}
    assert len(costly) == kills, killed
    assert_complete_records(url)
    with Store.open(url) as store:
        attempts = store.attempts()
    done = [a["run_id"] for a in attempts if a["outcome"] == "done"]
    assert len(done) == len(set(done)) == 72, "every run done exactly once"
    assert not [a for a in attempts if a["outcome"] == "failed"]
    for worker, run_ids in costly.items():
        mine = {a["run_id"]: a["outcome"] for a in attempts if a["worker"] == worker}
        assert run_ids <= set(mine), (worker, run_ids, mine)
        assert {mine[r] for r in run_ids} == {"lost"}, (worker, mine)
    # A reclaim also closes the attempt of an earlier holder, and on a starved machine a live worker may
    # miss its lease: so every kill shows as lost attempts, and other losses are possible but not asserted.
    assert set(costly) <= {a["worker"] for a in attempts if a["outcome"] == "lost"}

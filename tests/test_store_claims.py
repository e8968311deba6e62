"""Claims, leases and fencing on a real SQLite file and a real PostgreSQL server."""

from __future__ import annotations

import multiprocessing as mp
import time
from dataclasses import dataclass

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from sqlalchemy import select, update

from lqrrepro.store import Provenance, RunFilter, RunSpec, RunState, Store
from lqrrepro.store.engine import check_local_filesystem, filesystem_type
from lqrrepro.store.errors import NetworkFilesystem, SchemaTooNew
from lqrrepro.store.frames import runs_frame, test_episodes_frame, traces
from lqrrepro.store.models import SchemaVersionModel

PROV = Provenance(lqrrepro_version="test", python_version="3", device="cpu")


@dataclass(frozen=True)
class Rec:
    seed: int
    test_index: int
    learning_episodes: int = 10
    learning_steps: int = 1000
    learning_time: float = 30.0
    return_: float = -100.0
    steps: int = 100
    jerk: float = 1.0
    wall_time: float = 0.5


def specs(n: int, per_cohort: int = 10) -> list[RunSpec]:
    return [
        RunSpec(
            run_key=f"run{i:04d}",
            cohort_key=f"cohort{i // per_cohort:03d}",
            recipe_name="test",
            recipe_content="{}",
            variant="DQN",
            env="pendulum",
            seed=i % per_cohort,
            max_attempts=3,
        )
        for i in range(n)
    ]


def claim(store: Store, size: int = 4, lease_s: float = 300.0, worker: str = "w"):
    return store.claim(worker=worker, host="h", cohort_size=size, lease_s=lease_s, provenance=PROV)


def snapshot(url: str) -> str:
    """Every table a write could touch, as text (NaN-safe to compare)."""
    with Store.open(url) as store:
        attempts = store.attempts()
    return "\n".join(
        [runs_frame(url).to_csv(), test_episodes_frame(url).to_csv(), traces(url).to_csv(), repr(attempts)]
    )


# ------------------------------------------------------------------------------------------------
# Race: 8 processes open (create the schema), queue the same 200 runs, then claim until empty.


def _race_worker(url: str, index: int, start: float) -> list[tuple[int, str]]:
    while time.time() < start:  # all processes hit the fresh database at the same moment
        time.sleep(0.001)
    store = Store.open(url)
    store.queue(specs(200))
    claimed: list[tuple[int, str]] = []
    while True:
        c = claim(store, size=1 + index % 4, worker=f"w{index}")
        if c is None:
            if store.work_left()[0] == 0:
                break
            continue
        for r in c.runs:
            claimed.append((r.run_id, c.token))
        assert store.complete(c.token, [r.run_id for r in c.runs]).rejected == set()
    store.close()
    return claimed


@pytest.mark.parametrize("backend", ["sqlite", pytest.param("postgresql", marks=pytest.mark.postgres)])
def test_race_eight_processes_claim_each_run_exactly_once(
    backend: str, request: pytest.FixtureRequest
) -> None:
    url = request.getfixturevalue("sqlite_url" if backend == "sqlite" else "pg_url")
    ctx = mp.get_context("spawn")
    start = time.time() + 3.0
    with ctx.Pool(8) as pool:
        results = pool.starmap(_race_worker, [(url, i, start) for i in range(8)])
    claimed = [run_id for per in results for run_id, _ in per]
    runs = runs_frame(url)
    assert len(runs) == 200, "eight concurrent queue calls of the same runs made each one once"
    # (PostgreSQL ids may have gaps: a conflicting insert still draws from the sequence)
    assert sorted(claimed) == sorted(runs["run_id"]), "every run claimed exactly once, none lost"
    assert sum(1 for per in results if per) >= 2, "the claims were actually shared"
    assert set(runs["state"]) == {"done"} and set(runs["attempts"]) == {1}
    with Store.open(url) as store:
        attempts = store.attempts()
    assert len(attempts) == 200 and {a["outcome"] for a in attempts} == {"done"}


# ------------------------------------------------------------------------------------------------


def test_claim_takes_one_cohort_and_fences(any_db_url: str) -> None:
    with Store.open(any_db_url) as store:
        store.queue(specs(20))
        a = claim(store, size=4)
        b = claim(store, size=20)
        assert a is not None and b is not None
        assert [r.run_id for r in a.runs] == [1, 2, 3, 4]
        assert [r.run_id for r in b.runs] == list(range(5, 11)), "the rest of cohort 0, not cohort 1"
        assert a.token != b.token
        assert store.write_records(a.token, {1: [Rec(0, 0), Rec(0, 1)]}).accepted == {1}
        # a token cannot write another claim's run
        assert store.write_records(a.token, {5: [Rec(0, 0)]}).rejected == {5}
        assert store.heartbeat(a.token, 300.0) == {1, 2, 3, 4}


def test_a_partly_done_run_is_claimed_before_the_queue_in_order(any_db_url: str) -> None:
    """A run released mid-way (learning steps > 0) goes first, with the rest of its cohort after it; the
    pricing of ``work --for`` (claimable_cohorts) lists the cohorts in the same order."""
    with Store.open(any_db_url) as store:
        store.queue(specs(30))  # cohort000: runs 1-10, cohort001: 11-20, cohort002: 21-30
        late = store.claim(
            worker="w", host="h", cohort_size=2, lease_s=300.0, provenance=PROV, cohort_keys={"cohort001"}
        )
        assert late is not None and [r.run_id for r in late.runs] == [11, 12]
        assert store.write_records(late.token, {12: [Rec(1, 0, learning_steps=700)]}).accepted == {12}
        store.release(late.token, [11, 12])
        assert store.partly_done() == ["run0011"]  # run 12 (keys count from 0), seed 1
        listed = store.claimable_cohorts(3)
        assert [c.cohort_key for c in listed] == ["cohort001", "cohort000", "cohort002"]
        assert [r.seed for r in listed[0].runs] == [1, 0, 2], "the partly done seed, then queue order"
        first = claim(store, size=3)
        assert first is not None and first.cohort_key == "cohort001"
        assert sorted(r.run_id for r in first.runs) == [11, 12, 13]
        second = claim(store, size=3)
        assert second is not None and [r.run_id for r in second.runs] == [1, 2, 3], "then queue order"


def test_claimable_cohorts_every_lists_the_claims_that_drain_the_queue_in_order(sqlite_url: str) -> None:
    with Store.open(sqlite_url) as store:
        store.queue(specs(25))  # cohort000: runs 1-10, cohort001: 11-20, cohort002: 21-25
        planned = [
            (c.cohort_key, [r.run_key for r in c.runs]) for c in store.claimable_cohorts(4, every=True)
        ]
        assert [len(keys) for _, keys in planned] == [4, 4, 2, 4, 4, 2, 4, 1]
        assert [c.cohort_key for c in store.claimable_cohorts(4)] == ["cohort000", "cohort001", "cohort002"]
        taken = []
        while (c := claim(store, size=4)) is not None:  # the claims themselves, one after another
            keys = {r.run_id: f"run{r.run_id - 1:04d}" for r in c.runs}
            taken.append((c.cohort_key, [keys[i] for i in sorted(keys)]))
        assert taken == planned


def test_records_upsert_is_idempotent(any_db_url: str) -> None:
    with Store.open(any_db_url) as store:
        store.queue(specs(1))
        c = claim(store, size=1)
        assert c is not None
        store.write_records(c.token, {1: [Rec(0, 0), Rec(0, 1, return_=-50.0)]})
        store.write_records(c.token, {1: [Rec(0, 1, return_=-40.0), Rec(0, 2)]})
    eps = test_episodes_frame(any_db_url)
    assert list(eps["test_index"]) == [0, 1, 2]
    assert list(eps["return"]) == [-100.0, -40.0, -100.0], "a re-written test episode replaces the old row"


def test_stale_token_changes_nothing(any_db_url: str) -> None:
    with Store.open(any_db_url) as store:
        store.queue(specs(2, per_cohort=2))
        old = claim(store, size=2, lease_s=0.2, worker="zombie")
        assert old is not None
        store.write_records(old.token, {1: [Rec(0, 0)]})
        time.sleep(0.5)
        new = claim(store, size=2, lease_s=300.0, worker="fresh")
        assert new is not None and [r.run_id for r in new.runs] == [1, 2]
        assert all(r.reclaimed and r.attempt == 2 for r in new.runs)
        store.write_records(new.token, {1: [Rec(0, 0, return_=-7.0)]})
        before = snapshot(any_db_url)

        assert store.write_records(old.token, {1: [Rec(0, 0, return_=1.0), Rec(0, 1)]}).rejected == {1}
        assert store.write_trace(old.token, 1, 0, {"reward": [1.0]}) is False
        assert store.write_diagnostics(old.token, 1, {"x": 1}) is False
        assert store.heartbeat(old.token, 300.0) == set()
        assert store.complete(old.token, [1, 2]).rejected == {1, 2}
        assert store.fail(old.token, [1], "boom").rejected == {1}
        assert store.release(old.token, [2]).rejected == {2}

        assert snapshot(any_db_url) == before
        outcomes = {(a["run_id"], a["worker"]): a["outcome"] for a in store.attempts()}
        assert outcomes == {
            (1, "zombie"): "lost",
            (2, "zombie"): "lost",
            (1, "fresh"): "running",
            (2, "fresh"): "running",
        }
        assert store.complete(new.token, [1, 2]).accepted == {1, 2}


def test_release_and_fail_and_exhausted_leases(sqlite_url: str) -> None:
    with Store.open(sqlite_url) as store:
        store.queue(specs(3, per_cohort=1))
        a = claim(store, size=1)
        assert a is not None
        store.release(a.token, [1])
        runs = runs_frame(sqlite_url).set_index("run_id")
        assert runs.loc[1, "state"] == "queued" and runs.loc[1, "attempts"] == 0
        b = claim(store, size=1)
        assert b is not None and b.runs[0].run_id == 1
        store.fail(b.token, [1], "Traceback ...\nValueError: bad thing")
        assert store.status().failed[0].error_line == "ValueError: bad thing"
        # run 2: three holders die in turn; the third expiry fails it instead of requeueing
        for _ in range(3):
            c = claim(store, size=1, lease_s=0.05)
            assert c is not None and c.runs[0].run_id == 2
            time.sleep(0.15)
        c = claim(store, size=1)
        assert c is not None and c.runs[0].run_id == 3
        runs = runs_frame(sqlite_url).set_index("run_id")
        assert runs.loc[2, "state"] == "failed" and "last allowed attempt" in runs.loc[2, "last_error"]


def test_queue_is_idempotent_and_reports_existing(any_db_url: str) -> None:
    with Store.open(any_db_url) as store:
        first = store.queue(specs(5))
        assert first.queued == 5 and first.existing == {}
        c = claim(store, size=2)
        assert c is not None
        store.complete(c.token, [r.run_id for r in c.runs])
        again = store.queue(specs(8))
        assert again.queued == 3 and again.existing == {"done": 2, "queued": 3}
        assert len(runs_frame(any_db_url)) == 8


def test_retry_and_cancel(sqlite_url: str) -> None:
    with Store.open(sqlite_url) as store:
        store.queue(specs(4, per_cohort=4))
        c = claim(store, size=2)
        assert c is not None
        store.fail(c.token, [1, 2], "RuntimeError: x")
        assert store.cancel(RunFilter(seeds=(2, 3))) == 2
        r = store.retry(RunFilter(), states=[RunState.failed])
        assert (r.requeued, r.exhausted) == (2, 0)
        assert store.counts() == {"queued": 2, "running": 0, "done": 0, "failed": 0, "cancelled": 2}


def test_retry_done_starts_the_runs_over_and_keeps_their_attempts(sqlite_url: str) -> None:
    with Store.open(sqlite_url) as store:
        store.queue(specs(3, per_cohort=3))
        c = claim(store, size=3)
        assert c is not None
        for r in c.runs:
            store.write_records(c.token, {r.run_id: [Rec(r.seed, 0), Rec(r.seed, 1, learning_steps=2000)]})
            store.write_trace(c.token, r.run_id, 1, {"obs": [[0.0]], "action": [], "reward": []})
            store.write_diagnostics(c.token, r.run_id, {"steps": 2000})
        store.complete(c.token, [r.run_id for r in c.runs])
        r = store.retry(RunFilter(seeds=(1,)), states=[RunState.failed, RunState.done])
        assert (r.requeued, r.redone, r.exhausted) == (1, 1, 0)
        assert store.counts() == {"queued": 1, "running": 0, "done": 2, "failed": 0, "cancelled": 0}
        assert store.partly_done() == []  # it starts over: no progress left to resume
        attempts = store.attempts()
    runs = runs_frame(sqlite_url).set_index("seed")
    assert runs.loc[1, "state"] == "queued" and runs.loc[1, "learning_steps"] != runs.loc[1, "learning_steps"]
    assert runs.loc[0, "learning_steps"] == 2000  # the others keep everything
    episodes = test_episodes_frame(sqlite_url)
    assert sorted(episodes["seed"].unique()) == [0, 2]
    assert set(traces(sqlite_url)["run_id"]) == {int(runs.loc[0, "run_id"]), int(runs.loc[2, "run_id"])}
    assert sum(1 for a in attempts if a["run_id"] == runs.loc[1, "run_id"] and a["outcome"] == "done") == 1
    with Store.open(sqlite_url) as store:
        again = claim(store, size=3)
    assert again is not None and [r.seed for r in again.runs] == [1]


def test_schema_newer_is_refused(sqlite_url: str) -> None:
    with Store.open(sqlite_url) as store:
        with store.session() as s:
            s.execute(update(SchemaVersionModel).values(version=99))
    with pytest.raises(SchemaTooNew, match=r"schema version 99 \(revision 0003.*\), newer than"):
        Store.open(sqlite_url)
    with Store(__import__("lqrrepro.store.engine", fromlist=["x"]).parse_url(sqlite_url)) as raw:
        with raw.session() as s:
            assert s.execute(select(SchemaVersionModel.version)).scalar() == 99


def test_network_filesystem_refused(tmp_path) -> None:
    mounts = tmp_path / "mounts"
    mounts.write_text(
        "/dev/sda1 / ext4 rw 0 0\n"
        f"server:/export {tmp_path}/nfs nfs4 rw 0 0\n"
        f"//srv/share {tmp_path}/smb cifs rw 0 0\n"
    )
    assert filesystem_type(tmp_path, str(mounts)) == "ext4"
    check_local_filesystem(tmp_path / "ok.db", str(mounts))
    for sub, fs in (("nfs", "nfs4"), ("smb", "cifs")):
        with pytest.raises(NetworkFilesystem, match=f"network filesystem \\({fs}\\).*PostgreSQL"):
            check_local_filesystem(tmp_path / sub / "x.db", str(mounts))


def test_sqlite_settings(sqlite_url: str) -> None:
    with Store.open(sqlite_url) as store:
        with store.engine.connect() as conn:
            pragma = {k: conn.exec_driver_sql(f"PRAGMA {k}").scalar() for k in
                      ("journal_mode", "busy_timeout", "synchronous")}  # fmt: skip
    assert pragma["journal_mode"] == "wal"
    assert pragma["busy_timeout"] >= 20_000
    assert pragma["synchronous"] == 1, "NORMAL"


# ------------------------------------------------------------------------------------------------
# Round trips (hypothesis): what the learner writes is what analysis reads, +-inf included.

floats = st.floats(allow_nan=False, width=64)


@pytest.fixture(scope="module")
def roundtrip_store(tmp_path_factory: pytest.TempPathFactory):
    url = f"sqlite:///{tmp_path_factory.mktemp('roundtrip') / 'rt.db'}"
    with Store.open(url) as store:
        store.queue(specs(1))
        c = claim(store, size=1)
        assert c is not None
        yield url, store, c.token


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(returns=st.lists(floats, min_size=1, max_size=5), jerk=floats, repeat=st.booleans())
def test_records_round_trip(roundtrip_store, returns: list[float], jerk: float, repeat: bool) -> None:
    url, store, token = roundtrip_store
    recs = [Rec(0, i, return_=r, jerk=jerk, learning_time=0.5 * i) for i, r in enumerate(returns)]
    store.write_records(token, {1: recs})
    if repeat:
        store.write_records(token, {1: recs})  # a resumed run writes the same episodes again
    eps = test_episodes_frame(url)
    eps = eps[eps["test_index"] < len(returns)]
    assert list(eps["return"]) == returns
    assert list(eps["jerk"]) == [jerk] * len(returns)
    assert list(eps["learning_time"]) == [0.5 * i for i in range(len(returns))]
    assert not test_episodes_frame(url).duplicated(["run_id", "test_index"]).any()


@pytest.mark.postgres
def test_infinities_round_trip_on_postgresql(pg_url: str) -> None:
    with Store.open(pg_url) as store:
        store.queue(specs(1))
        c = claim(store, size=1)
        assert c is not None
        store.write_records(c.token, {1: [Rec(0, 0, return_=float("-inf"), jerk=float("inf"))]})
        assert store.write_trace(c.token, 1, 0, {"reward": [float("-inf"), 1e308], "obs": [[0.0, 1.0]]})
        assert store.write_diagnostics(c.token, 1, {"residual": float("nan"), "k": [1, 2]})
    eps = test_episodes_frame(pg_url)
    assert eps.loc[0, "return"] == float("-inf") and eps.loc[0, "jerk"] == float("inf")
    tr = traces(pg_url)
    assert list(tr["reward"]) == [float("-inf"), 1e308] and list(tr["obs_1"])[:1] == [1.0]

"""``lqrrepro export`` and ``lqrrepro import`` on real databases: round trip, idempotence, conflicts.

The source database is filled through the store's own API (claims, fenced writes, complete, fail,
release, cancel), so it holds every run state and every kind of record a worker writes.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path
from typing import Any

import pytest
from sqlalchemy import func, select, update
from typer.testing import CliRunner

from lqrrepro.cli import app
from lqrrepro.store import Provenance, Store
from lqrrepro.store.frames import ExportResults
from lqrrepro.store.models import AttemptModel, DiagnosticModel, RunModel, TestEpisodeModel, TraceModel
from lqrrepro.store.transfer import IMPORTED

PROV = Provenance(lqrrepro_version="0.test", python_version="3.x", device="cpu", git_commit="abc123",
                  git_dirty=False, torch_version="2.13.0", numpy_version="2.0")  # fmt: skip


def cli(url: str, *args: str):
    return CliRunner().invoke(app, ["--db", url, *args])


class Rec:
    def __init__(self, seed: int, i: int, ret: float) -> None:
        self.seed, self.test_index = seed, i
        self.learning_episodes, self.learning_steps = i + 1, 100 * (i + 1)
        self.learning_time = 0.03 * self.learning_steps
        self.return_, self.steps = ret, 100
        self.jerk = math.nan if i == 0 else 0.1 + 0.2 * i  # NaN is stored as NULL
        self.wall_time = 1.0 / 3.0 * (i + 1)


def claim(store: Store, size: int = 2):
    c = store.claim(worker="host-a:1", host="host-a", cohort_size=size, lease_s=600, provenance=PROV)
    assert c is not None
    return c


def train(store: Store, c, tests: int, offset: float = 0.0) -> None:  # noqa: ANN001
    recs = {r.run_id: [Rec(r.seed, i, -123.456789012345678 * (i + 1) / 7 + r.seed + offset)
                       for i in range(tests)] for r in c.runs}  # fmt: skip
    assert store.write_records(c.token, recs).accepted == set(recs)
    for r in c.runs:
        assert store.write_trace(
            c.token, r.run_id, tests - 1, {"obs": [[0.1, -0.2]] * 3, "action": [[1e-17]] * 3}
        )
        assert store.write_diagnostics(c.token, r.run_id, {"lqr": {"K": [[1.0, 2.5]]}, "nan": math.nan})


def fill(url: str) -> None:
    """8 runs of the smoke recipe in every state: 2 done, 1 failed, 2 queued (1 released), 2 running,
    1 cancelled."""
    r = cli(url, "queue", "--recipe", "smoke", "--variant", "DQN", "--variant", "DDPG", "--env", "pendulum",
            "--env", "flyer")  # fmt: skip
    assert r.exit_code == 0, r.output
    with Store.open(url) as store:
        c = claim(store)  # DQN pendulum
        train(store, c, 3)
        store.complete(c.token, [r.run_id for r in c.runs])
        c = claim(store)  # DQN flyer
        train(store, c, 1)
        store.fail(c.token, [c.runs[0].run_id], "Traceback (most recent call last):\nRuntimeError: diverged")
        store.release(c.token, [c.runs[1].run_id])
        c = claim(store)  # DDPG pendulum: left running
        train(store, c, 2)
    assert cli(url, "cancel", "--variant", "DDPG", "--env", "flyer", "--seeds", "1").exit_code == 0


def snapshot(url: str) -> dict[str, Any]:
    """Every row of every table, keyed by run key, without local ids; the import's own attempts apart."""
    out: dict[str, Any] = {}
    with Store.open(url, create=False) as store, store.session(write=False) as s:
        runs = s.execute(select(RunModel.__table__)).mappings().all()
        key = {r["run_id"]: r["run_key"] for r in runs}
        out["runs"] = {r["run_key"]: {k: v for k, v in r.items() if k != "run_id"} for r in runs}
        for name, model, id_col in (("test_episodes", TestEpisodeModel, "test_episode_id"),
                                    ("traces", TraceModel, "trace_id"),
                                    ("diagnostics", DiagnosticModel, "diagnostic_id"),
                                    ("attempts", AttemptModel, "attempt_id")):  # fmt: skip
            rows = s.execute(select(model.__table__)).mappings().all()
            skip = (id_col, "run_id")
            out[name] = sorted(
                (key[r["run_id"]], tuple(sorted((k, repr(v)) for k, v in r.items() if k not in skip)))
                for r in rows
            )
    out["imported"] = [a for a in out["attempts"] if ("outcome", repr(IMPORTED)) in a[1]]
    out["attempts"] = [a for a in out["attempts"] if ("outcome", repr(IMPORTED)) not in a[1]]
    return out


def as_imported(snap: dict[str, Any]) -> dict[str, Any]:
    """What an import makes of ``snap``: running runs arrive queued, without the source's lease."""
    out = json.loads(json.dumps({k: v for k, v in snap.items() if k != "runs"}, default=str))
    runs = {}
    running = set()
    for k, r in snap["runs"].items():
        r = dict(r)
        if r["state"].value == "running":
            running.add(k)
            r.update(state=type(r["state"])("queued"), worker=None, host=None, heartbeat_at=None)
        r.update(lease_token=None, lease_expires=None)
        runs[k] = r
    out["attempts"] = [
        [k, [[n, "'lost'" if n == "outcome" and k in running and v == "'running'" else v] for n, v in a]]
        for k, a in out["attempts"]
    ]
    out["runs"] = runs
    out.pop("imported")
    return out


def comparable(snap: dict[str, Any]) -> dict[str, Any]:
    out = json.loads(
        json.dumps({k: v for k, v in snap.items() if k not in ("runs", "imported")}, default=str)
    )
    out["runs"] = {k: dict(r, lease_token=None, lease_expires=None) for k, r in snap["runs"].items()}
    return out


@pytest.mark.postgres
def test_round_trip_sqlite_postgresql_sqlite_keeps_every_row(tmp_path: Path, pg_url: str) -> None:
    a, c = f"sqlite:///{tmp_path / 'a.db'}", f"sqlite:///{tmp_path / 'c.db'}"
    fill(a)
    before = snapshot(a)
    assert {r["state"].value for r in before["runs"].values()} == {"done", "failed", "queued", "running",
                                                                    "cancelled"}  # fmt: skip
    r = cli(a, "export", str(tmp_path / "one"))
    assert r.exit_code == 0 and "(8 runs)" in r.stdout, r.output
    r = cli(pg_url, "import", str(tmp_path / "one"))
    assert r.exit_code == 0, r.output
    assert r.stdout.startswith(
        "Imported 8 new runs, filled in 0 queued here but never started, and replaced 0"
    ), r.stdout
    assert cli(pg_url, "export", str(tmp_path / "two")).exit_code == 0
    assert cli(c, "import", str(tmp_path / "two")).exit_code == 0
    after = snapshot(c)
    assert comparable(after) == as_imported(before)
    assert after["runs"].keys() == before["runs"].keys()
    # floats survive exactly, NaN diagnostics too
    ret = [v for _, row in after["test_episodes"] for n, v in row if n == "return"]
    assert repr(-123.456789012345678 * 3 / 7) in ret
    # provenance: every run that brought records has one "imported" attempt per import, naming its source
    with_records = {
        k for k, r in before["runs"].items() if r["state"].value != "queued" or r["test_index"] is not None
    }
    assert sorted(k for k, _ in after["imported"]) == sorted(list(with_records) * 2)
    sources = {v for _, row in after["imported"] for n, v in row if n == "error"}
    assert any("exported from sqlite:///" in e for e in sources) and any("postgresql" in e for e in sources)


def test_import_is_idempotent_and_leaves_live_runs_alone(tmp_path: Path) -> None:
    a, b = f"sqlite:///{tmp_path / 'a.db'}", f"sqlite:///{tmp_path / 'b.db'}"
    fill(a)
    assert cli(a, "export", str(tmp_path / "x")).exit_code == 0
    # b already has the two DDPG pendulum runs queued (and one of them is being worked); the export has
    # neither started, so there is nothing to fill in
    assert cli(b, "queue", "--recipe", "smoke", "--variant", "DDPG", "--env", "pendulum").exit_code == 0
    with Store.open(b) as store:
        claim(store, size=1)
    live_before = {k: r for k, r in snapshot(b)["runs"].items()}
    r = cli(b, "import", str(tmp_path / "x"))
    assert r.exit_code == 0, r.output
    assert "Imported 6 new runs, filled in 0" in r.stdout and "2 queued or running here" in r.stdout, r.stdout
    first = snapshot(b)
    for k, row in live_before.items():
        assert first["runs"][k] == row, "a queued or running run is never overwritten"
    assert not [e for e in first["test_episodes"] if e[0] in live_before]
    r = cli(b, "import", str(tmp_path / "x"))
    assert r.exit_code == 0, r.output
    assert "Imported 0 new runs, filled in 0 queued here but never started, and replaced 0" in r.stdout
    assert "skipped 2 identical" in r.stdout, r.stdout
    assert snapshot(b) == first, "a second import changes nothing"


def test_a_queued_sweep_keeps_its_order_when_the_done_runs_come_in(tmp_path: Path) -> None:
    """Queue first, import second (make campaign): the done runs of the export fill the queued rows in place,
    so the queue's order holds for what is left, and nothing is run twice."""
    a, b = f"sqlite:///{tmp_path / 'a.db'}", f"sqlite:///{tmp_path / 'b.db'}"
    fill(a)
    assert cli(a, "export", str(tmp_path / "x")).exit_code == 0
    args = ["queue", "--recipe", "smoke", "--variant", "DDPG", "--variant", "DQN", "--env", "flyer", "--env",
            "pendulum"]  # fmt: skip
    assert cli(b, *args).exit_code == 0
    order = [r["run_key"] for r in _run_ids(b)]
    r = cli(b, "import", str(tmp_path / "x"))
    assert r.exit_code == 0 and "Imported 0 new runs, filled in 3 queued here" in r.stdout, r.output
    assert [r["run_key"] for r in _run_ids(b)] == order
    snap, src = snapshot(b), snapshot(a)
    # the 2 done runs and the running one with its tests so far came in (as queued, with those tests); the
    # failed, cancelled and never-started ones of the export leave b's queued rows as they were
    state = {k: v["state"].value for k, v in snap["runs"].items()}
    assert sorted(state[k] for k, v in src["runs"].items() if v["state"].value == "done") == ["done", "done"]
    assert list(state.values()).count("queued") == 6
    running = next(k for k, v in src["runs"].items() if v["state"].value == "running")
    assert state[running] == "queued"
    assert [e for e in snap["test_episodes"] if e[0] == running] == [
        e for e in src["test_episodes"] if e[0] == running
    ]
    for k, v in src["runs"].items():
        if v["state"].value in ("failed", "cancelled") or not [e for e in src["test_episodes"] if e[0] == k]:
            assert state[k] == "queued" and not [e for e in snap["test_episodes"] if e[0] == k]


def _run_ids(url: str) -> list[dict[str, Any]]:
    with Store.open(url, create=False) as store, store.session(write=False) as s:
        return list(s.execute(select(RunModel.run_id, RunModel.run_key).order_by(RunModel.run_id)).mappings())


def test_failed_run_is_replaced_by_a_done_one(tmp_path: Path) -> None:
    a, b = f"sqlite:///{tmp_path / 'a.db'}", f"sqlite:///{tmp_path / 'b.db'}"
    fill(a)
    assert cli(a, "export", str(tmp_path / "x")).exit_code == 0
    assert cli(b, "queue", "--recipe", "smoke", "--variant", "DQN", "--env", "pendulum").exit_code == 0
    with Store.open(b) as store:
        c = claim(store)
        train(store, c, 1, offset=5.0)
        store.fail(c.token, [r.run_id for r in c.runs], "RuntimeError: out of memory")
    r = cli(b, "import", str(tmp_path / "x"))
    assert r.exit_code == 0 and "replaced 2 failed or cancelled" in r.stdout, r.output
    snap, src = snapshot(b), snapshot(a)
    dqn = [k for k, v in src["runs"].items() if v["variant"] == "DQN" and v["env"] == "pendulum"]
    for k in dqn:
        assert snap["runs"][k]["state"].value == "done"
        assert [e for e in snap["test_episodes"] if e[0] == k] == [
            e for e in src["test_episodes"] if e[0] == k
        ]
        outcomes = [dict(a)["outcome"] for key, a in snap["attempts"] if key == k]
        assert outcomes == ["'failed'", "'done'"], "the failed attempt stays as history"


def test_conflicting_done_run_refuses_the_whole_import(tmp_path: Path) -> None:
    a, b = f"sqlite:///{tmp_path / 'a.db'}", f"sqlite:///{tmp_path / 'b.db'}"
    fill(a)
    assert cli(a, "export", str(tmp_path / "x")).exit_code == 0
    assert cli(b, "import", str(tmp_path / "x")).exit_code == 0
    # b's copy of one done run now has a different return; the export also brings a new run (DQN cartpole)
    with Store.open(b) as store, store.session() as s:
        s.execute(update(TestEpisodeModel).where(TestEpisodeModel.test_episode_id == 1).values(return_=-1.0))
    assert cli(a, "queue", "--recipe", "smoke", "--variant", "DQN", "--env", "cartpole").exit_code == 0
    assert cli(a, "export", str(tmp_path / "y")).exit_code == 0
    before = snapshot(b)
    r = cli(b, "import", str(tmp_path / "y"))
    assert r.exit_code == 2
    assert (
        r.stderr.startswith("Error: DQN pendulum seed 0 of recipe smoke (run key ")
        and r.stderr.count("\n") == 1
    )
    assert "with different test episodes than in" in r.stderr and "nothing was imported" in r.stderr
    assert snapshot(b) == before, "nothing written"


@pytest.mark.parametrize(
    ("make", "message"),
    [
        (lambda d: None, "is not a directory"),
        (lambda d: d.mkdir(), "has no manifest.json: not written by lqrrepro export"),
        (
            lambda d: (
                d.mkdir(),
                (d / "manifest.json").write_text('{"format": "lqrrepro-export", "version": 99}'),
            ),
            "export format version 99; this lqrrepro reads up to 2",
        ),
        (
            lambda d: (
                d.mkdir(),
                (d / "manifest.json").write_text('{"format": "lqrrepro-export", "version": 1}'),
            ),
            "recipes.jsonl is missing: the export is incomplete",
        ),
    ],
)
def test_bad_export_directory_is_refused_in_one_line(tmp_path: Path, make, message: str) -> None:  # noqa: ANN001
    d = tmp_path / "exp"
    make(d)
    b = f"sqlite:///{tmp_path / 'b.db'}"
    r = cli(b, "import", str(d))
    assert r.exit_code == 2 and message in r.stderr and r.stderr.count("\n") == 1, r.stderr


def test_bad_value_in_runs_csv_names_file_line_and_column(tmp_path: Path) -> None:
    a = f"sqlite:///{tmp_path / 'a.db'}"
    fill(a)
    d = tmp_path / "x"
    assert cli(a, "export", str(d)).exit_code == 0
    rows = list(csv.reader((d / "runs.csv").open()))
    rows[3][rows[0].index("seed")] = "three"
    with (d / "runs.csv").open("w", newline="") as f:
        csv.writer(f).writerows(rows)
    b = f"sqlite:///{tmp_path / 'b.db'}"
    r = cli(b, "import", str(d))
    assert r.exit_code == 2 and f"{d / 'runs.csv'}:4: 'three' is not a valid seed" in r.stderr, r.stderr


def test_export_traces_last_keeps_each_runs_last_trace_only(tmp_path: Path) -> None:
    """``export --traces last``: the trace of each run's last stored test (what figures draw), nothing
    else of the traces; everything else as a full export; the manifest says which; import reads it."""
    url = f"sqlite:///{tmp_path / 'a.db'}"
    fill(url)
    with Store.open(url) as store, store.session() as s:  # a second, earlier trace for every traced run
        first: dict[int, int] = {}
        for row in s.execute(select(TraceModel.__table__)).mappings().all():
            first[row["run_id"]] = min(first.get(row["run_id"], row["test_index"]), row["test_index"])
        for run_id, index in first.items():
            s.add(TraceModel(run_id=run_id, test_index=index - 1, data=json.dumps({"obs": [], "action": []})))
    full, small = tmp_path / "full", tmp_path / "small"
    assert cli(url, "export", str(full)).exit_code == 0
    r = cli(url, "export", "--traces", "last", str(small))
    assert r.exit_code == 0, r.output
    every = [json.loads(line) for line in (full / "traces.jsonl").read_text().splitlines()]
    kept = [json.loads(line) for line in (small / "traces.jsonl").read_text().splitlines()]
    last = {}
    for t in every:
        last[t["run_key"]] = max(last.get(t["run_key"], -1), t["test_index"])
    assert len(kept) < len(every)
    assert sorted((t["run_key"], t["test_index"]) for t in kept) == sorted(last.items())
    assert all(json.loads(t["data"])["obs"] for t in kept)  # the real (last) ones, not the placeholders
    for name in ("runs.csv", "test_episodes.csv", "attempts.csv"):
        assert (full / name).read_text() == (small / name).read_text(), name
    assert json.loads((small / "manifest.json").read_text())["traces"] == "last"
    other = f"sqlite:///{tmp_path / 'b.db'}"
    assert cli(other, "import", str(small)).exit_code == 0
    with Store.open(other) as store, store.session(write=False) as s:
        assert s.execute(select(func.count()).select_from(TraceModel)).scalar() == len(kept)
    bad = cli(url, "export", "--traces", "some", str(tmp_path / "x"))
    assert bad.exit_code == 2 and "--traces 'some'" in bad.stderr and "valid: all, last" in bad.stderr
    assert not (tmp_path / "x").exists()


def test_export_compress_gzips_the_json_files_and_import_reads_them_as_plain(tmp_path: Path) -> None:
    """``export --compress``: traces.jsonl and diagnostics.jsonl gzipped (their plain forms removed, the
    CSVs as before), the same bytes when nothing changed (so a re-export leaves git nothing to commit);
    an import of it restores the same rows as one of the plain export; a plain export over it takes the
    .gz files away again, so a directory never holds both forms."""
    import gzip

    url = f"sqlite:///{tmp_path / 'a.db'}"
    fill(url)
    plain, packed = tmp_path / "plain", tmp_path / "packed"
    assert cli(url, "export", str(plain)).exit_code == 0
    r = cli(url, "export", "--compress", str(packed))
    assert r.exit_code == 0, r.output
    for name in ("traces.jsonl", "diagnostics.jsonl"):
        assert not (packed / name).exists()
        assert gzip.decompress((packed / f"{name}.gz").read_bytes()) == (plain / name).read_bytes(), name
    for name in ("runs.csv", "test_episodes.csv", "attempts.csv", "recipes.jsonl"):
        assert (packed / name).read_bytes() == (plain / name).read_bytes(), name
    manifest = json.loads((packed / "manifest.json").read_text())
    assert manifest["version"] == 2 and manifest["compressed"] == ["traces.jsonl.gz", "diagnostics.jsonl.gz"]
    assert json.loads((plain / "manifest.json").read_text())["version"] == 1  # older lqrrepro reads it
    before = (packed / "diagnostics.jsonl.gz").read_bytes()
    assert cli(url, "export", "--compress", str(packed)).exit_code == 0
    assert (packed / "diagnostics.jsonl.gz").read_bytes() == before
    from_plain, from_packed = f"sqlite:///{tmp_path / 'b.db'}", f"sqlite:///{tmp_path / 'c.db'}"
    assert cli(from_plain, "import", str(plain)).exit_code == 0
    assert cli(from_packed, "import", str(packed)).exit_code == 0
    a, b = comparable(snapshot(from_plain)), comparable(snapshot(from_packed))
    assert a["traces"] and a["diagnostics"] and a == b
    traces = ExportResults(plain).traces()  # --from-export reads the traces of either form
    assert len(traces) and traces.equals(ExportResults(packed).traces())
    assert cli(url, "export", str(packed)).exit_code == 0
    assert sorted(p.name for p in packed.iterdir()) == sorted(p.name for p in plain.iterdir())

"""The queue / status / export / retry / cancel commands on real databases, and their error lines."""

from __future__ import annotations

import csv
import sqlite3
import tomllib
from pathlib import Path

import pytest
from sqlalchemy import create_engine, text, update
from typer.testing import CliRunner

from lqrrepro.cli import app
from lqrrepro.recipe import RECIPES_DIR, load_recipe
from lqrrepro.store import Provenance, Store
from lqrrepro.store.frames import runs_frame
from lqrrepro.store.models import SCHEMA_REVISION, SCHEMA_VERSION, SchemaVersionModel

runner = CliRunner()
PROV = Provenance(lqrrepro_version="test", python_version="3", device="cpu")


def cli(url: str, *args: str):
    return runner.invoke(app, ["--db", url, *args], catch_exceptions=False)


def dump(db: Path) -> list[str]:
    """Every row of a SQLite file, for "the database is unchanged"."""
    con = sqlite3.connect(db)
    try:
        return list(con.iterdump())
    finally:
        con.close()


def assert_one_line_error(result, *fragments: str) -> None:
    assert result.exit_code == 2, result.output
    lines = result.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("Error: "), result.stderr
    for f in fragments:
        assert f in lines[0], lines[0]


def _claim_and_complete(url: str, size: int) -> None:
    """One worker's claim of ``size`` runs, reported done without training (the queue's bookkeeping only)."""
    with Store.open(url) as store:
        c = store.claim(worker="w", host="h", cohort_size=size, lease_s=60, provenance=PROV)
        assert c is not None
        store.complete(c.token, [run.run_id for run in c.runs])


def test_queue_all_is_idempotent(any_db_url: str) -> None:
    r = cli(any_db_url, "queue", "--all", "--recipe", "smoke")
    assert r.exit_code == 0, r.output
    assert "Queued 72 new runs of recipe smoke (12 variants x 3 tasks x 2 seeds = 72 runs)" in r.stdout
    _claim_and_complete(any_db_url, 2)
    r = cli(any_db_url, "queue", "--all", "--recipe", "smoke")
    assert r.exit_code == 0
    assert "Queued 0 new runs" in r.stdout
    assert "Already in the database, left as they are: 2 done, 70 queued" in r.stdout
    r = cli(any_db_url, "queue", "--recipe", "smoke", "--variant", "dqn", "--env", "flyer", "--seeds", "0-3")
    assert "Queued 2 new runs" in r.stdout and "2 queued" in r.stdout
    runs = runs_frame(any_db_url)
    assert len(runs) == 74 and runs["run_key"].is_unique


def test_queue_paper_sweep_size_and_dry_run(tmp_path: Path) -> None:
    db = tmp_path / "dry.db"
    r = cli(f"sqlite:///{db}", "queue", "--all", "--dry-run", "--calibrate-s", "0")
    assert r.exit_code == 0, r.output
    assert "Would queue recipe paper" in r.stdout and "= 720 runs" in r.stdout
    assert "Compute: 123,120,000 learning steps" in r.stdout
    # no database and no calibration: no rate, and no number pretending to be one
    assert "DQN pendulum (400x300, fp32, 4 x 16 per step): none" in r.stdout
    assert "Wall time: no estimate" in r.stdout
    assert not db.exists(), "a dry run does not touch the database"
    r = cli(f"sqlite:///{db}", "queue", "--all")
    assert "Queued 720 new runs" in r.stdout


def test_queue_overrides_make_new_runs(sqlite_url: str) -> None:
    cli(sqlite_url, "queue", "--recipe", "smoke", "--variant", "DQN", "--env", "pendulum")
    r = cli(sqlite_url, "queue", "--recipe", "smoke", "--variant", "DQN", "--env", "pendulum",
            "--set", "dqn.epsilon=0.1")  # fmt: skip
    assert "Queued 2 new runs" in r.stdout, "a changed parameter is a different run"


def test_status_retry_cancel_export(sqlite_url: str, tmp_path: Path) -> None:
    cli(sqlite_url, "queue", "--recipe", "smoke", "--variant", "DQN", "--variant", "DDPG")
    with Store.open(sqlite_url) as store:
        c = store.claim(worker="w", host="h", cohort_size=2, lease_s=60, provenance=PROV)
        assert c is not None
        store.fail(c.token, [c.runs[0].run_id], "Traceback (most recent call last):\nRuntimeError: diverged")
    r = cli(sqlite_url, "status")
    assert r.exit_code == 0
    assert "RuntimeError: diverged" in r.stdout and "Running cohorts" in r.stdout
    assert r.stdout.startswith("0/12 runs done, 1 running, 10 queued, 1 failed\n"), r.stdout
    r = cli(sqlite_url, "status", "--runs")
    assert r.exit_code == 0 and "total" in r.stdout and "RuntimeError: diverged" in r.stdout
    r = cli(sqlite_url, "cancel", "--variant", "DDPG")
    assert r.stdout.strip() == "Cancelled 6 runs"
    r = cli(sqlite_url, "retry", "--failed")
    assert r.stdout.strip() == "Requeued 1 runs"
    r = cli(sqlite_url, "retry", "--failed", "--variant", "DQN")
    assert r.stdout.strip() == "Requeued 0 runs"
    r = cli(sqlite_url, "retry")
    assert r.stdout.strip() == "Requeued 6 runs", "cancelled runs come back too"

    out = tmp_path / "export"
    r = cli(sqlite_url, "export", str(out))
    assert r.exit_code == 0 and "(12 runs)" in r.stdout
    with (out / "runs.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 12
    assert {"run_id", "variant", "env", "seed", "state", "attempts"} <= set(rows[0])
    with (out / "test_episodes.csv").open() as f:
        header = next(csv.reader(f))
    assert {"run_id", "test_index", "learning_episodes", "learning_steps", "learning_time", "return",
            "steps", "jerk", "wall_time"} <= set(header)  # fmt: skip


# ------------------------------------------------------------------------------------------------
# Bad input: one line, exit code 2, the database unchanged.


@pytest.fixture
def filled(tmp_path: Path) -> Path:
    db = tmp_path / "filled.db"
    assert cli(f"sqlite:///{db}", "queue", "--recipe", "smoke", "--variant", "DQN").exit_code == 0
    return db


BAD_RECIPE = "name = 'bad'\n[sweep\nvariants = ["


def test_retry_done_requeues_only_the_selected_done_runs(sqlite_url: str) -> None:
    cli(sqlite_url, "queue", "--recipe", "smoke", "--variant", "DQN", "--env", "pendulum", "--seeds", "0-1")
    _claim_and_complete(sqlite_url, 2)
    r = cli(sqlite_url, "retry", "--done", "--seeds", "1")
    assert r.exit_code == 0
    assert r.stdout.strip() == "Requeued 1 runs (1 done ones start over, their results deleted)", r.stdout
    assert cli(sqlite_url, "retry", "--seeds", "0").stdout.strip() == "Requeued 0 runs", "done needs --done"
    with Store.open(sqlite_url) as store:
        assert store.counts()["done"] == 1 and store.counts()["queued"] == 1


@pytest.mark.parametrize(
    ("args", "fragments"),
    [
        (["queue", "--all", "--recipe", "/no/such/recipe.toml"], ["recipe '/no/such/recipe.toml' not found"]),
        (["queue", "--all", "--recipe", "{bad}"], ["not valid TOML"]),
        (["queue", "--all", "--recipe", "smoke", "--set", "dqn.epsilonn=1"], ["unknown key 'dqn.epsilonn'"]),
        (["queue", "--recipe", "smoke", "--variant", "DQN-LQR-CAPT"],
         ["recipe smoke has no variant 'DQN-LQR-CAPT'; known: DQN, DQN-LQR,"]),
        (["queue", "--recipe", "smoke", "--env", "moon"], ["no task 'moon'; known: pendulum"]),
        (["queue", "--recipe", "smoke", "--seeds", "3-1"], ["--seeds '3-1'"]),
        (["queue", "--recipe", "smoke"], ["nothing selected: pass --all"]),
        (["cancel"], ["cancel what?"]),
        (["retry", "--variant", "DQNN"], ["no variant 'DQNN'; known: DQN"]),
        (["retry", "--done"], ["retry --done without a selection would redo every done run"]),
        (["status", "--env", "moon"], ["no task 'moon'"]),
    ],
)  # fmt: skip
def test_bad_input_leaves_database_unchanged(
    filled: Path, tmp_path: Path, args: list[str], fragments: list[str]
) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text(BAD_RECIPE)
    args = [str(bad) if a == "{bad}" else a for a in args]
    before = dump(filled)
    assert_one_line_error(cli(f"sqlite:///{filled}", *args), *fragments)
    assert dump(filled) == before


@pytest.mark.parametrize(
    ("url", "fragments"),
    [
        (
            "not a url",
            ["--db 'not a url' is not a database URL; use sqlite:///PATH.db or postgresql+psycopg"],
        ),
        ("mysql://u@h/db", ["backend 'mysql' is not supported"]),
        ("sqlite://", ["in-memory SQLite database cannot be shared"]),
        ("postgresql+psycopg://postgres@127.0.0.1:1/lqrrepro", ["cannot use database", "Connection refused"]),
    ],
)
def test_bad_database_url(url: str, fragments: list[str]) -> None:
    for args in (["queue", "--recipe", "smoke", "--variant", "DQN"], ["status"], ["work", "-j", "1"]):
        assert_one_line_error(cli(url, *args), *fragments)


def test_database_in_missing_directory() -> None:
    r = cli("sqlite:////no/such/dir/x.db", "queue", "--recipe", "smoke", "--variant", "DQN")
    assert_one_line_error(
        r, "cannot create database /no/such/dir/x.db: directory /no/such/dir does not exist"
    )


def test_missing_database_is_not_created(tmp_path: Path) -> None:
    db = tmp_path / "none.db"
    for args in (["status"], ["retry"], ["cancel", "--all"], ["export", str(tmp_path / "x")], ["work"]):
        assert_one_line_error(cli(f"sqlite:///{db}", *args), f"no database at {db}", "queue runs first")
    assert not db.exists()


def test_newer_schema_refused_and_unchanged(filled: Path, tmp_path: Path) -> None:
    with Store.open(f"sqlite:///{filled}") as store:
        with store.session() as s:
            s.execute(update(SchemaVersionModel).values(version=SCHEMA_VERSION + 1))
    before = dump(filled)
    for args in (["queue", "--all", "--recipe", "smoke"], ["status"], ["work"], ["export", str(tmp_path)]):
        assert_one_line_error(
            cli(f"sqlite:///{filled}", *args),
            f"schema version {SCHEMA_VERSION + 1} (revision {SCHEMA_REVISION}",
            "newer than this lqrrepro",
            "upgrade lqrrepro",
        )
    assert dump(filled) == before


@pytest.mark.postgres
def test_newer_schema_refused_on_postgresql(pg_url: str) -> None:
    assert cli(pg_url, "queue", "--recipe", "smoke", "--variant", "DQN").exit_code == 0
    with Store.open(pg_url) as store:
        with store.session() as s:
            s.execute(update(SchemaVersionModel).values(version=7))
    engine = create_engine(pg_url)
    count = "SELECT count(*) FROM runs"
    with engine.connect() as conn:
        before = conn.execute(text(count)).scalar()
    assert_one_line_error(cli(pg_url, "queue", "--all", "--recipe", "smoke"), "schema version 7")
    with engine.connect() as conn:
        assert conn.execute(text(count)).scalar() == before == 6
    engine.dispose()


def test_smoke_recipe_is_paper_with_short_runs() -> None:
    """recipes/smoke.toml must not drift from paper.toml except where it shortens the runs."""
    allowed = {
        "name", "sweep.seeds", "network.hidden", "protocol.test_interval", "protocol.trace_every",
        "protocol.checkpoint_interval_s", "pendulum.protocol.learning_episodes",
        "cartpole.protocol.learning_episodes", "flyer.protocol.learning_steps", "ddpg.warmup_transitions",
        "learned_dynamics.memory",
    }  # fmt: skip

    def flat(d: dict, prefix: str = "") -> dict:
        out = {}
        for k, v in d.items():
            out |= flat(v, f"{prefix}{k}.") if isinstance(v, dict) else {f"{prefix}{k}": v}
        return out

    paper = flat(load_recipe("paper").to_dict())
    smoke = flat(load_recipe("smoke").to_dict())
    assert paper.keys() == smoke.keys()
    assert {k for k in paper if paper[k] != smoke[k]} <= allowed
    raw = tomllib.loads((RECIPES_DIR / "smoke.toml").read_text())
    assert len(raw["sweep"]["variants"]) == 12 and raw["sweep"]["seeds"] == 2


def test_work_refuses_unusable_device(filled: Path) -> None:
    import torch

    before = dump(filled)
    if not torch.cuda.is_available():
        assert_one_line_error(cli(f"sqlite:///{filled}", "work", "--device", "cuda"), "CUDA is not available")
    assert_one_line_error(cli(f"sqlite:///{filled}", "work", "--device", "tpu"), "is not a torch device")
    assert_one_line_error(cli(f"sqlite:///{filled}", "work", "-j", "0"), "need at least one worker")
    assert dump(filled) == before


def test_network_filesystem_refused_by_the_cli(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import lqrrepro.store.engine as engine

    monkeypatch.setattr(engine, "filesystem_type", lambda path, mounts_file="/proc/mounts": "nfs4")
    db = tmp_path / "on-nfs.db"
    r = cli(f"sqlite:///{db}", "queue", "--recipe", "smoke", "--variant", "DQN")
    assert_one_line_error(
        r, f"SQLite database {db} is on a network filesystem (nfs4)", "postgresql+psycopg://"
    )
    assert not db.exists()

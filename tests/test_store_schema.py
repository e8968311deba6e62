"""Schema versions and migrations, on real SQLite files and real PostgreSQL databases.

* the baseline migration 0001 is exactly the schema of commit 6db1fa3, and every fresh or upgraded
  database has exactly the tables of ``store/models.py`` (Alembic's own comparison finds no difference);
* a database written with the 6db1fa3 schema is refused with a line naming ``lqrrepro db upgrade``;
  ``db upgrade`` keeps every run, attempt, test episode, trace and diagnostic, and ``table`` gives the
  same numbers before and after;
* a database newer than this lqrrepro is refused, by ``db upgrade`` too, and left unchanged.
"""

from __future__ import annotations

import platform
import re
import sqlite3
import subprocess
from pathlib import Path
from typing import Any

import pytest
import schema_6db1fa3 as old
from alembic import command
from alembic.autogenerate import compare_metadata
from alembic.migration import MigrationContext
from analysis_helpers import fill_store, write_recipe
from sqlalchemy import Engine, create_engine, select, text
from sqlalchemy.pool import NullPool
from typer.testing import CliRunner

from lqrrepro.cli import app
from lqrrepro.learn.sink import TestRecord
from lqrrepro.recipe import load_recipe
from lqrrepro.store import Provenance, SchemaTooNew, SchemaTooOld, Store, sweep
from lqrrepro.store.migrate import MIGRATIONS, _alembic_config, _script
from lqrrepro.store.models import SCHEMA_REVISION, SCHEMA_VERSION, Base

REPO = Path(__file__).resolve().parent.parent
TABLES = ("runs", "attempts", "test_episodes", "traces", "diagnostics", "schema_version")
PROV = Provenance(lqrrepro_version="0.0.9", python_version=platform.python_version(), device="cpu")


def cli(url: str, *args: str) -> Any:
    return CliRunner().invoke(app, ["--db", url, *args], catch_exceptions=False)


def engine_of(url: str) -> Engine:
    return create_engine(url, poolclass=NullPool)


def schema_diff(url: str, metadata: Any = Base.metadata) -> list[Any]:
    """Alembic's comparison of the database's tables with ``metadata`` (empty: the same schema)."""
    engine = engine_of(url)
    try:
        with engine.connect() as conn:
            ctx = MigrationContext.configure(conn, opts={"compare_type": True})
            diff = compare_metadata(ctx, metadata)
    finally:
        engine.dispose()
    return [d for d in diff if not (d[0] == "remove_table" and d[1].name == "alembic_version")]


def rows(url: str) -> dict[str, list[dict[str, Any]]]:
    """Every row of the 6db1fa3 tables, in key order, by the 6db1fa3 columns."""
    engine = engine_of(url)
    out = {}
    try:
        with engine.connect() as conn:
            for name in TABLES:
                table = old.Base.metadata.tables[name]
                pk = list(table.primary_key.columns)
                out[name] = [dict(r._mapping) for r in conn.execute(select(table).order_by(*pk))]
    finally:
        engine.dispose()
    return out


def returns(variant: str, env: str, seed: int) -> list[tuple[float, float]]:
    base = {"pendulum": -1500.0, "cartpole": -800.0, "flyer": -50.0}[env] * (1 + 0.1 * seed)
    bonus = 0.5 if "LQR" in variant else 0.2
    return [(10.0 * (i + 1), base * (1 - bonus * i / 9)) for i in range(10)]


def source_database(tmp_path: Path) -> tuple[str, Path]:
    """A database full of what a sweep leaves: finished runs with records, traces and diagnostics,
    plus runs that are queued, running, failed and released, with their attempts."""
    recipe_path = write_recipe(tmp_path, "upgrade", ["DQN", "DQN-LQR"], 3)
    url = f"sqlite:///{tmp_path / 'source.db'}"
    fill_store(url, load_recipe(recipe_path), returns, trace=lambda v, e, s: {"x": [0.0, 1.5, float(s)]})
    smoke = load_recipe("smoke")
    with Store.open(url) as store:
        with store.session() as s:  # the done runs' diagnostics, one per run
            run_ids = [r for (r,) in s.execute(text("SELECT run_id FROM runs ORDER BY run_id"))]
        store.queue(sweep.expand(smoke, sweep.select(smoke, ["DQN"], ["pendulum", "cartpole"])))
        a = store.claim(worker="w1", host="h", cohort_size=2, lease_s=600, provenance=PROV)
        b = store.claim(worker="w2", host="h", cohort_size=2, lease_s=600, provenance=PROV)
        assert a is not None and b is not None
        rec = [TestRecord(r.seed, 0, 1, 200, 6.0, -900.5, 200, 0.25, 3.0) for r in a.runs]
        store.write_records(a.token, {r.run_id: [x] for r, x in zip(a.runs, rec, strict=True)})
        store.fail(a.token, [a.runs[0].run_id], "Traceback ...\nRuntimeError: boom")
        store.release(b.token, [b.runs[0].run_id])
        store.note_attempts(b.token, [b.runs[1].run_id], "seed 1: checkpoint not written")
    with Store.open(url) as store, store.session() as s:  # diagnostics of the done runs, as a learner's
        s.execute(
            text("INSERT INTO diagnostics (run_id, attempt, data, written_at) VALUES (:r, 1, :d, :t)"),
            [{"r": r, "d": f'{{"td_error": {r / 7!r}}}', "t": 1.7e9 + r / 3} for r in run_ids],
        )
    return url, recipe_path


def make_6db1fa3_database(url: str, source: str) -> None:
    """The tables of commit 6db1fa3 (its frozen models), holding every row of ``source``."""
    data = rows(source)
    data["schema_version"] = [{"schema_version_id": 1, "version": 1, "created_by": "0.1.0"}]
    engine = engine_of(url)
    try:
        old.Base.metadata.create_all(engine)
        with engine.begin() as conn:
            for name in TABLES:
                if data[name]:
                    conn.execute(old.Base.metadata.tables[name].insert(), data[name])
            if engine.dialect.name == "postgresql":  # as after inserts without explicit keys
                for name in TABLES:
                    table = old.Base.metadata.tables[name]
                    (pk,) = table.primary_key.columns
                    if name != "schema_version":
                        conn.execute(
                            text(f"SELECT setval(pg_get_serial_sequence('{name}', '{pk.name}'), "
                                 f"(SELECT max({pk.name}) FROM {name}))")
                        )  # fmt: skip
    finally:
        engine.dispose()


def table_csv(url: str, recipe: Path) -> str:
    r = cli(url, "table", "--recipe", str(recipe), "--format", "csv")
    assert r.exit_code == 0, r.output
    return r.stdout


def test_upgrade_from_the_6db1fa3_schema_keeps_everything(any_db_url: str, tmp_path: Path) -> None:
    """A database with the 6db1fa3 tables and a sweep's rows in every state: opening it names
    ``db upgrade`` (and writes nothing); ``db version`` says 1, then 2; after ``db upgrade`` every row of
    every table is as it was, ``grid_point`` is null, the schema is exactly the models', ``table``
    prints the same CSV, and the store works on (a queued run is claimed and completed)."""
    source, recipe = source_database(tmp_path)
    expected_table = table_csv(source, recipe)
    make_6db1fa3_database(any_db_url, source)
    before = rows(any_db_url)
    assert {k: v for k, v in before.items() if k != "schema_version"} == {
        k: v for k, v in rows(source).items() if k != "schema_version"
    }
    assert len(before["runs"]) == 18 + 4 and len(before["attempts"]) == 22 and len(before["traces"]) == 18

    r = cli(any_db_url, "status")
    assert r.exit_code == 2 and r.stderr.count("\n") == 1, r.output
    assert "has schema version 1 (made before migrations" in r.stderr, r.stderr
    assert "db upgrade" in r.stderr and f"needs schema version {SCHEMA_VERSION}" in r.stderr
    with pytest.raises(SchemaTooOld):
        Store.open(any_db_url)
    assert rows(any_db_url) == before, "refusing wrote nothing"
    r = cli(any_db_url, "db", "version")
    assert r.exit_code == 0 and "schema version 1 (no revision: made before migrations" in r.stdout, r.output

    r = cli(any_db_url, "db", "upgrade")
    assert r.exit_code == 0, r.output
    assert (
        "from schema version 1" in r.stdout
        and f"to schema version {SCHEMA_VERSION} (revision {SCHEMA_REVISION}" in r.stdout
    )
    if any_db_url.startswith("sqlite"):
        (backup,) = tmp_path.glob("lqrrepro.db.schema1-*.bak")
        assert f"kept as {backup}" in r.stdout
        assert rows(f"sqlite:///{backup}") == before
        with sqlite3.connect(backup) as con:
            assert "grid_point" not in {c[1] for c in con.execute("PRAGMA table_info(runs)")}
    r = cli(any_db_url, "db", "version")
    current = f"schema version {SCHEMA_VERSION} (revision {SCHEMA_REVISION}"
    assert r.exit_code == 0 and current in r.stdout, r.output
    assert "current for lqrrepro" in r.stdout

    after = rows(any_db_url)
    assert after["schema_version"] == [{**before["schema_version"][0], "version": SCHEMA_VERSION}]
    for name in TABLES[:-1]:
        assert after[name] == before[name], name
    assert schema_diff(any_db_url) == []
    engine = engine_of(any_db_url)
    with engine.connect() as conn:
        assert conn.execute(text("SELECT count(*) FROM runs WHERE grid_point IS NULL")).scalar() == 22
    engine.dispose()
    assert table_csv(any_db_url, recipe) == expected_table
    assert "DQN-LQR" in expected_table and expected_table.count("\n") == 7  # header + 2 variants x 3 tasks

    r = cli(any_db_url, "db", "upgrade")
    assert r.exit_code == 0 and f"already at schema version {SCHEMA_VERSION}" in r.stdout, r.output
    with Store.open(any_db_url) as store:
        c = store.claim(worker="w3", host="h", cohort_size=1, lease_s=60, provenance=PROV)
        assert c is not None
        assert store.complete(c.token, [c.runs[0].run_id]).accepted == {c.runs[0].run_id}
        assert store.counts()["done"] == 19


def test_fresh_database_is_the_models_schema(any_db_url: str) -> None:
    """A database created by lqrrepro runs the migrations: it has exactly the models' tables, the
    newest revision, and ``db version`` says it is current."""
    assert cli(any_db_url, "queue", "--recipe", "smoke", "--variant", "DQN").exit_code == 0
    assert schema_diff(any_db_url) == []
    r = cli(any_db_url, "db", "version")
    assert r.exit_code == 0, r.output
    assert f"schema version {SCHEMA_VERSION} (revision {SCHEMA_REVISION}, created by lqrrepro" in r.stdout
    assert "current for lqrrepro" in r.stdout


def test_baseline_migration_is_the_6db1fa3_schema(any_db_url: str) -> None:
    """Migration 0001 alone makes exactly the tables of the frozen 6db1fa3 models; upgrading to the
    head and downgrading again gives them back (version 1)."""
    engine = engine_of(any_db_url)

    def migrate(step: str, target: str) -> None:
        with engine.begin() as conn:
            getattr(command, step)(_alembic_config(conn), target)

    try:
        migrate("upgrade", "0001")
        assert schema_diff(any_db_url, old.Base.metadata) == []
        assert rows(any_db_url)["schema_version"][0]["version"] == 1
        migrate("upgrade", "head")
        assert schema_diff(any_db_url) == []
        migrate("downgrade", "0001")
        assert schema_diff(any_db_url, old.Base.metadata) == []
        assert rows(any_db_url)["schema_version"][0]["version"] == 1
    finally:
        engine.dispose()


def test_frozen_models_are_those_of_6db1fa3() -> None:
    """tests/schema_6db1fa3.py is byte for byte lqrrepro/store/models.py at commit 6db1fa3."""
    try:
        out = subprocess.run(
            ["git", "-C", str(REPO), "show", "6db1fa3:lqrrepro/store/models.py"],
            capture_output=True, text=True, check=True, timeout=30,
        )  # fmt: skip
    except (OSError, subprocess.CalledProcessError) as e:
        pytest.skip(f"commit 6db1fa3 is not in this checkout (a shallow clone?): {e}")
    frozen = (Path(__file__).parent / "schema_6db1fa3.py").read_text()
    assert frozen.split("\n", 2)[2] == out.stdout


def test_every_migration_numbers_the_schema() -> None:
    """Revisions are 0001, 0002, ... in one line; the newest is models.SCHEMA_REVISION, their count is
    SCHEMA_VERSION, and each after the baseline sets schema_version.version to its number."""
    script = _script()
    chain = list(reversed(list(script.walk_revisions())))
    assert [s.revision for s in chain] == [f"{i:04d}" for i in range(1, len(chain) + 1)]
    assert script.get_current_head() == SCHEMA_REVISION and len(chain) == SCHEMA_VERSION
    for s in chain[1:]:
        source = Path(s.path).read_text()
        assert f"UPDATE schema_version SET version = {int(s.revision)}" in source, s.path
    assert (MIGRATIONS / "versions").is_dir()


def test_newer_database_is_refused_and_unchanged(sqlite_url: str, tmp_path: Path) -> None:
    """A revision this lqrrepro does not know (a newer lqrrepro's) is refused by every command,
    ``db upgrade`` included, with a line saying to upgrade lqrrepro; the file is unchanged."""
    assert cli(sqlite_url, "queue", "--recipe", "smoke", "--variant", "DQN").exit_code == 0
    db = Path(sqlite_url.removeprefix("sqlite:///"))
    with sqlite3.connect(db) as con:
        con.execute("UPDATE alembic_version SET version_num = '0042'")
    with sqlite3.connect(db) as con:
        dump = list(con.iterdump())
    for args in (["status"], ["queue", "--all", "--recipe", "smoke"], ["db", "upgrade"], ["work"]):
        r = cli(sqlite_url, *args)
        assert r.exit_code == 2, (args, r.output)
        assert re.fullmatch(
            rf"Error: database .* has schema version {SCHEMA_VERSION} \(revision 0042, created by lqrrepro "
            rf".*\), newer than this lqrrepro .* understands \({SCHEMA_VERSION}\); upgrade lqrrepro .*\n",
            r.stderr,
        ), r.stderr
    with pytest.raises(SchemaTooNew):
        Store.open(sqlite_url)
    with sqlite3.connect(db) as con:
        assert list(con.iterdump()) == dump
    assert not list(tmp_path.glob("*.bak")), "no backup of a database that is not upgraded"
    r = cli(sqlite_url, "db", "version")
    assert r.exit_code == 0 and "newer than lqrrepro" in r.stdout and "upgrade lqrrepro" in r.stdout


def test_upgrade_of_a_version_1_database_that_already_has_grid_point(any_db_url: str, tmp_path: Path) -> None:
    """lqrrepro at commit 2994d63 added ``runs.grid_point`` to the 6db1fa3 tables without a migration
    (still schema version 1): ``db upgrade`` keeps that column and its values, and ends at the models."""
    source, recipe = source_database(tmp_path)
    make_6db1fa3_database(any_db_url, source)
    engine = engine_of(any_db_url)
    with engine.begin() as conn:
        conn.execute(text("ALTER TABLE runs ADD COLUMN grid_point TEXT"))
        conn.execute(text("""UPDATE runs SET grid_point = '{"ddpg.tau": 0.1}' WHERE run_id <= 3"""))
    before = rows(any_db_url)
    r = cli(any_db_url, "db", "upgrade")
    assert r.exit_code == 0 and f"to schema version {SCHEMA_VERSION}" in r.stdout, r.output
    after = rows(any_db_url)
    assert all(after[name] == before[name] for name in TABLES[:-1])
    assert schema_diff(any_db_url) == []
    with engine.connect() as conn:
        points = conn.execute(text("SELECT run_id, grid_point FROM runs WHERE grid_point IS NOT NULL")).all()
    engine.dispose()
    assert [tuple(p) for p in points] == [(i, '{"ddpg.tau": 0.1}') for i in (1, 2, 3)]
    assert table_csv(any_db_url, recipe) == table_csv(source, recipe)

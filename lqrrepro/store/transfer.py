"""Export a database to a directory of plain files, and import such a directory into any database.

``export_dir`` writes, from one consistent read of the database:

============================  =====================================================================
``runs.csv``                  one row per run: the columns of ``frames.RUN_FRAME_COLUMNS`` (``recipe`` is
                              the recipe's name), then ``recipe_sha`` (the key into recipes.jsonl)
                              and every other column of the ``runs`` table but the lease
``test_episodes.csv``         one row per test episode: ``frames.EPISODE_FRAME_COLUMNS``, ``run_key``,
                              ``attempt``
``attempts.csv``              provenance, one row per claim (``run_key`` and the ``attempts`` columns)
``recipes.jsonl``             each distinct recipe content once: ``recipe_sha``, ``recipe_name``,
                              ``content`` (the JSON the runs were queued with)
``traces.jsonl``              ``run_key``, ``test_index``, ``data`` (the stored trace JSON)
``diagnostics.jsonl``         ``run_key``, ``attempt``, ``written_at``, ``data``
``manifest.json``             written last: format, source, lqrrepro and git version, row counts
============================  =====================================================================

``export_dir(compress=True)`` (``lqrrepro export --compress``) writes ``traces.jsonl`` and
``diagnostics.jsonl`` gzipped, as ``traces.jsonl.gz`` and ``diagnostics.jsonl.gz`` (format version 2, so
an lqrrepro that cannot read them says so); every reader takes either form (``export_files.find``).

Numbers are written exactly (Python's shortest round-trip ``repr``), so an import restores every
value bit for bit; an empty CSV field is NULL.

``import_dir`` merges such a directory into a database, by run key, in one transaction:

* a run the database lacks is inserted with its records (a run that was running in the source comes
  in as queued: its lease belongs to the source database);
* a run done in both with identical test episodes is skipped, so importing twice changes nothing;
* a run done in both with different test episodes is a **conflict**: the whole import is refused
  with a one-line error and nothing is written;
* a run that is queued in the database and was never started there (no attempt, no test episode) takes
  the export's records where the export has done it or has part of it (its tests so far), keeping its
  place in the queue: queueing a sweep and then importing what is done of it gives the queue's order;
* any other run that is queued or running in the database is never touched (a worker may hold it);
* a run that failed or was cancelled in the database is replaced by a done run of the export (its
  partial test episodes, traces and diagnostics give way; its attempts stay, as history);
* otherwise (the export's run is not done and the database has the run) it is skipped.

Provenance: the export's attempts rows come along unchanged, and every run whose records were
brought in gets one more ``attempts`` row with outcome ``imported``, the importing host and versions,
``lease_token`` ``import-<export id>`` and, in ``error``, where the records came from.
"""

from __future__ import annotations

import csv
import hashlib
import json
import math
import platform
import secrets
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sqlalchemy import Boolean, Column, Enum, Float, Integer, delete, func, insert, select, update

from lqrrepro import __version__
from lqrrepro.paths import make_dir
from lqrrepro.provenance import Provenance
from lqrrepro.provenance import collect as collect_provenance
from lqrrepro.store import export_files
from lqrrepro.store.errors import BadExport, StoreError
from lqrrepro.store.frames import EPISODE_FRAME_COLUMNS, RUN_FRAME_COLUMNS
from lqrrepro.store.models import (
    SCHEMA_VERSION,
    AttemptModel,
    DiagnosticModel,
    RunModel,
    RunState,
    TestEpisodeModel,
    TraceModel,
)
from lqrrepro.store.store import Store

EXPORT_FORMAT = "lqrrepro-export"
EXPORT_VERSION = 2
"""the newest format this lqrrepro reads and writes (2: gzipped JSON-lines files, ``--compress``; a plain
export is written as 1, which older lqrrepro reads); bump when a file or column changes meaning; import
refuses a newer version"""
IMPORTED = "imported"
"the ``attempts.outcome`` of the row an import adds to each run it brought in"

_RUN_SKIP = {"run_id", "recipe_content", "lease_token", "lease_expires"}
"runs columns that are not exported: local ids, the recipe (recipes.jsonl), the lease"
_RENAMED = {"recipe": "recipe_name"}
"runs.csv column -> runs table column"
_CHUNK = 500


class ImportConflict(StoreError):
    """A run is done in both the database and the export, with different test episodes."""


@dataclass(frozen=True)
class ExportReport:
    directory: Path
    counts: dict[str, int]
    "file name -> rows written"


@dataclass
class ImportReport:
    inserted: int = 0
    "runs the database did not have"
    replaced: int = 0
    "failed or cancelled runs of the database replaced by done runs of the export"
    identical: int = 0
    "runs done in both with identical test episodes (skipped)"
    filled: int = 0
    "runs queued but never started in the database that took the export's records"
    live: int = 0
    "runs queued or running in the database (never touched)"
    kept: int = 0
    "runs the export has not done while the database has them (skipped)"
    test_episodes: int = 0
    "test-episode rows written"
    by_state: dict[str, int] = field(default_factory=dict)
    "inserted or replaced runs by their state after the import"


# ------------------------------------------------------------------------------------------------
# Values <-> text, exactly.


def _text(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, RunState):
        return value.value
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    return str(value)


def _value(column: Column, text: str, where: str) -> Any:
    """The Python value of one CSV field for ``column``; ``where`` names it in errors."""
    if text == "":
        return None
    kind = column.type
    try:
        if isinstance(kind, Enum):
            return RunState(text)
        if isinstance(kind, Boolean):
            if text not in ("true", "false"):
                raise ValueError(text)
            return text == "true"
        if isinstance(kind, Integer):
            return int(text)
        if isinstance(kind, Float):
            return float(text)
    except ValueError:
        raise BadExport(f"{where}: {text!r} is not a valid {column.name}") from None
    return text


def recipe_sha(content: str) -> str:
    """The key of a recipe content in ``recipes.jsonl``."""
    return hashlib.sha256(content.encode()).hexdigest()[:16]


def _run_columns() -> list[Column]:
    return [c for c in RunModel.__table__.columns if c.name not in _RUN_SKIP]


def _csv_run_names() -> list[str]:
    """The runs.csv header: RUN_FRAME_COLUMNS, recipe_sha, then the rest of the runs table."""
    names = list(RUN_FRAME_COLUMNS) + ["recipe_sha"]
    known = {_RENAMED.get(n, n) for n in names}
    return names + [c.name for c in _run_columns() if c.name not in known]


_EPISODE_FIELDS = ["test_index", "learning_episodes", "learning_steps", "learning_time", "return", "steps",
                   "jerk", "wall_time", "attempt"]  # fmt: skip
_ATTEMPT_SKIP = {"attempt_id", "run_id"}


# ------------------------------------------------------------------------------------------------
# Export.


def _write_csv(directory: Path, name: str, header: list[str], rows: Iterable[list[Any]]) -> int:
    n = 0
    with export_files.create_text(directory, name, compress=False) as f:
        w = csv.writer(f)
        w.writerow(header)
        for row in rows:
            w.writerow([_text(v) for v in row])
            n += 1
    return n


def _write_jsonl(directory: Path, name: str, rows: Iterable[dict[str, Any]], *, compress: bool = False
                 ) -> int:  # fmt: skip
    n = 0
    with export_files.create_text(directory, name, compress=compress) as f:
        for row in rows:
            f.write(json.dumps(row, separators=(",", ":")) + "\n")
            n += 1
    return n


EXPORT_TRACES = ("all", "last")
"``export_dir(traces=)``: every stored trace, or only each run's last one (what ``figures`` draws)"


def export_dir(url: str, directory: Path, *, traces: str = "all", compress: bool = False) -> ExportReport:
    """Write the whole database into ``directory`` (see the module docstring); manifest.json last.

    ``traces="last"`` keeps only each run's last stored trace, the one the figures draw (a campaign's
    export stays small: a full-length flyer run stores dozens). ``compress`` gzips the JSON-lines files
    of ``export_files.COMPRESSIBLE`` (a quarter of their size) and removes their plain forms."""
    if traces not in EXPORT_TRACES:
        raise StoreError(f"--traces {traces!r}: valid: {', '.join(EXPORT_TRACES)}")
    counts: dict[str, int] = {}
    with Store.open(url, create=False) as store, store.session(write=False) as s:
        make_dir(directory, f"export {directory}")  # after the database opened: no directory for nothing
        if store.dialect == "postgresql":  # one snapshot for every file
            s.connection(execution_options={"isolation_level": "REPEATABLE READ"})
        exported_at = float(s.execute(select(store._now())).scalar_one())
        runs = s.execute(select(RunModel.__table__).order_by(RunModel.run_id)).mappings().all()
        key_of = {r["run_id"]: r["run_key"] for r in runs}
        recipes: dict[str, dict[str, str]] = {}
        header = _csv_run_names()

        def run_rows() -> Iterator[list[Any]]:
            for r in runs:
                sha = recipe_sha(r["recipe_content"])
                recipes.setdefault(sha, {"recipe_sha": sha, "recipe_name": r["recipe_name"],
                                         "content": r["recipe_content"]})  # fmt: skip
                values = dict(r, recipe=r["recipe_name"], recipe_sha=sha)
                yield [values[n] for n in header]

        counts[export_files.RUNS] = _write_csv(directory, export_files.RUNS, header, run_rows())
        counts[export_files.RECIPES] = _write_jsonl(directory, export_files.RECIPES, recipes.values())

        t = TestEpisodeModel.__table__
        run_cols = {r["run_id"]: r for r in runs}
        episode_header = list(EPISODE_FRAME_COLUMNS) + ["run_key", "attempt"]

        def episode_rows() -> Iterator[list[Any]]:
            for e in s.execute(select(t).order_by(t.c.run_id, t.c.test_index)).mappings():
                r = run_cols[e["run_id"]]
                values = dict(e, recipe=r["recipe_name"], variant=r["variant"], env=r["env"], seed=r["seed"],
                              state=r["state"], run_key=r["run_key"])  # fmt: skip
                yield [values[n] for n in episode_header]

        counts[export_files.TEST_EPISODES] = _write_csv(
            directory, export_files.TEST_EPISODES, episode_header, episode_rows()
        )

        a = AttemptModel.__table__
        attempt_header = ["run_key"] + [c.name for c in a.columns if c.name not in _ATTEMPT_SKIP]
        counts[export_files.ATTEMPTS] = _write_csv(
            directory,
            export_files.ATTEMPTS,
            attempt_header,
            ([key_of[row["run_id"]]] + [row[n] for n in attempt_header[1:]]
             for row in s.execute(select(a).order_by(a.c.attempt_id)).mappings()),
        )  # fmt: skip
        tr = TraceModel.__table__
        chosen = select(tr)
        if traces == "last":
            last = (
                select(tr.c.run_id, func.max(tr.c.test_index).label("last")).group_by(tr.c.run_id).subquery()
            )
            chosen = chosen.join(last, (tr.c.run_id == last.c.run_id) & (tr.c.test_index == last.c.last))
        counts[export_files.TRACES] = _write_jsonl(
            directory,
            export_files.TRACES,
            ({"run_key": key_of[row.run_id], "test_index": row.test_index, "data": row.data}
             for row in s.execute(chosen.order_by(tr.c.run_id, tr.c.test_index))),
            compress=compress,
        )  # fmt: skip
        d = DiagnosticModel.__table__
        counts[export_files.DIAGNOSTICS] = _write_jsonl(
            directory,
            export_files.DIAGNOSTICS,
            ({"run_key": key_of[row.run_id], "attempt": row.attempt, "written_at": row.written_at,
              "data": row.data} for row in s.execute(select(d).order_by(d.c.run_id))),
            compress=compress,
        )  # fmt: skip
        source = store.url
    prov = collect_provenance("cpu")
    manifest = {
        "format": EXPORT_FORMAT,
        "version": EXPORT_VERSION if compress else 1,
        "export_id": secrets.token_hex(8),
        "source": source,
        "schema_version": SCHEMA_VERSION,
        "exported_at": exported_at,
        "host": platform.node(),
        "lqrrepro_version": prov.lqrrepro_version,
        "git_commit": prov.git_commit,
        "git_dirty": prov.git_dirty,
        "traces": traces,
        "compressed": [f"{n}{export_files.GZIP_SUFFIX}" for n in export_files.COMPRESSIBLE if compress],
        "files": counts,
    }
    (directory / export_files.MANIFEST).write_text(json.dumps(manifest, indent=2) + "\n")
    return ExportReport(directory, counts)


# ------------------------------------------------------------------------------------------------
# Import.


@dataclass
class _SourceRun:
    values: dict[str, Any]
    "runs table columns"
    episodes: list[dict[str, Any]] = field(default_factory=list)
    attempts: list[dict[str, Any]] = field(default_factory=list)
    traces: list[dict[str, Any]] = field(default_factory=list)
    diagnostics: list[dict[str, Any]] = field(default_factory=list)


def _read_csv(path: Path) -> Iterator[tuple[int, dict[str, str]]]:
    if not path.exists():
        raise BadExport(f"{path} is missing: the export is incomplete")
    with export_files.open_text(path) as f:
        yield from enumerate(csv.DictReader(f), start=2)


def _read_jsonl(path: Path) -> Iterator[dict[str, Any]]:
    if not path.exists():
        raise BadExport(f"{path} is missing: the export is incomplete")
    with export_files.open_text(path) as f:
        for i, line in enumerate(f, start=1):
            try:
                yield json.loads(line)
            except json.JSONDecodeError as e:
                raise BadExport(f"{path}:{i}: not JSON ({e.msg})") from None


def read_manifest(directory: Path) -> dict[str, Any]:
    """The export's manifest.json, checked; one-line errors for what is not an importable export."""
    if not directory.is_dir():
        raise BadExport(f"{directory} is not a directory (give the directory lqrrepro export wrote)")
    path = directory / export_files.MANIFEST
    if not path.exists():
        raise BadExport(f"{directory} has no manifest.json: not written by lqrrepro export (or unfinished)")
    try:
        manifest = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise BadExport(f"{path}: not JSON ({e.msg})") from None
    if not isinstance(manifest, dict) or manifest.get("format") != EXPORT_FORMAT:
        raise BadExport(f"{path}: not an lqrrepro export manifest")
    if not isinstance(manifest.get("version"), int) or manifest["version"] > EXPORT_VERSION:
        raise BadExport(
            f"{path}: export format version {manifest.get('version')!r}; this lqrrepro reads up to "
            f"{EXPORT_VERSION} (upgrade lqrrepro)"
        )
    return manifest


def read_export(directory: Path) -> tuple[dict[str, Any], dict[str, _SourceRun]]:
    """The manifest and the export's runs by run key, with their records."""
    manifest = read_manifest(directory)
    recipes = {r["recipe_sha"]: r["content"] for r in _read_jsonl(directory / export_files.RECIPES)}
    columns = {c.name: c for c in _run_columns()}
    runs: dict[str, _SourceRun] = {}
    for line, row in _read_csv(directory / export_files.RUNS):
        where = f"{directory / 'runs.csv'}:{line}"
        values: dict[str, Any] = {}
        for name, text in row.items():
            name = _RENAMED.get(name, name)
            if name == "recipe_sha":
                if text not in recipes:
                    raise BadExport(f"{where}: recipe_sha {text!r} is not in recipes.jsonl")
                values["recipe_content"] = recipes[text]
            elif name in columns:
                values[name] = _value(columns[name], text, where)
            elif text != "" and name not in _RUN_SKIP:  # run_id: the source's local id
                raise BadExport(
                    f"{where}: column {name!r} is not in this database's runs table (upgrade lqrrepro)"
                )
        for required in ("run_key", "cohort_key", "recipe_name", "variant", "env", "seed", "state"):
            if values.get(required) is None:
                raise BadExport(f"{where}: {required} is empty")
        runs[values["run_key"]] = _SourceRun(values)

    def owner(key: str, where: str) -> _SourceRun:
        if key not in runs:
            raise BadExport(f"{where}: run_key {key!r} is not in runs.csv")
        return runs[key]

    t = TestEpisodeModel.__table__.columns
    for line, row in _read_csv(directory / export_files.TEST_EPISODES):
        where = f"{directory / 'test_episodes.csv'}:{line}"
        owner(row["run_key"], where).episodes.append(
            {n: _value(t[n], row[n], where) for n in _EPISODE_FIELDS}
        )  # fmt: skip
    a = AttemptModel.__table__.columns
    for line, row in _read_csv(directory / export_files.ATTEMPTS):
        where = f"{directory / 'attempts.csv'}:{line}"
        owner(row["run_key"], where).attempts.append(
            {n: _value(a[n], v, where) for n, v in row.items() if n != "run_key" and n in a}
        )
    for row in _read_jsonl(export_files.find(directory, export_files.TRACES)):
        owner(row["run_key"], export_files.TRACES).traces.append(
            {"test_index": int(row["test_index"]), "data": row["data"]}
        )
    for row in _read_jsonl(export_files.find(directory, export_files.DIAGNOSTICS)):
        owner(row["run_key"], export_files.DIAGNOSTICS).diagnostics.append(
            {"attempt": int(row["attempt"]), "written_at": float(row["written_at"]), "data": row["data"]}
        )
    return manifest, runs


def _episode_key(e: Mapping[str, Any]) -> tuple:
    def same(v: Any) -> Any:  # NaN == NaN for the comparison
        return "nan" if isinstance(v, float) and math.isnan(v) else v

    return tuple(same(e[n]) for n in _EPISODE_FIELDS if n != "attempt")


def _describe(v: Mapping[str, Any]) -> str:
    return (f"{v['variant']} {v['env']} seed {v['seed']} of recipe {v['recipe_name']} "
            f"(run key {v['run_key'][:12]})")  # fmt: skip


def import_dir(url: str, directory: Path, *, provenance: Provenance | None = None) -> ImportReport:
    """Merge the export in ``directory`` into the database at ``url`` (rules: the module docstring)."""
    manifest, source = read_export(directory)
    if provenance is None:
        provenance = collect_provenance("cpu")
    report = ImportReport()
    live = {RunState.queued, RunState.running}
    with Store.open(url) as store, store.session() as s:
        keys = list(source)
        target: dict[str, tuple[int, RunState]] = {}
        for i in range(0, len(keys), _CHUNK):
            sel = RunModel.run_key.in_(keys[i : i + _CHUNK])
            store._lock(s, sel)
            for run_id, key, state in s.execute(
                select(RunModel.run_id, RunModel.run_key, RunModel.state).where(sel)
            ):
                target[key] = (run_id, state)
        fresh = _never_started(s, [run_id for run_id, state in target.values() if state is RunState.queued])
        t = TestEpisodeModel.__table__
        # Decide every run before writing anything: a conflict refuses the whole import.
        insert_keys: list[str] = []
        replace: list[tuple[str, int]] = []
        fill: list[tuple[str, int]] = []
        for key, run in source.items():
            done = run.values["state"] is RunState.done
            if key not in target:
                insert_keys.append(key)
                continue
            run_id, state = target[key]
            if run_id in fresh and (done or (run.values["state"] in live and run.episodes)):
                fill.append((key, run_id))
            elif state in live:
                report.live += 1
            elif state is RunState.done and done:
                rows = s.execute(select(t).where(t.c.run_id == run_id).order_by(t.c.test_index)).mappings()
                mine = sorted(_episode_key(e) for e in rows)
                if mine != sorted(_episode_key(e) for e in run.episodes):
                    raise ImportConflict(
                        f"{_describe(run.values)} is done in {store.url} with different test episodes "
                        f"than in {directory}; nothing was imported"
                    )
                report.identical += 1
            elif done and state in (RunState.failed, RunState.cancelled):
                replace.append((key, run_id))
            else:
                report.kept += 1
        now = float(s.execute(select(store._now())).scalar_one())
        mark = {
            "lease_token": f"import-{manifest.get('export_id', 'unknown')}"[:64],
            "outcome": IMPORTED,
            "worker": "lqrrepro import",
            "host": platform.node()[:255],
            "device": "-",
            "cohort_size": 1,
            "resumed": False,
            "lqrrepro_version": provenance.lqrrepro_version or __version__,
            "git_commit": provenance.git_commit,
            "git_dirty": provenance.git_dirty,
            "python_version": provenance.python_version,
            "torch_version": provenance.torch_version,
            "numpy_version": provenance.numpy_version,
            "cpu_model": provenance.cpu_model,
            "cpu_isa": provenance.cpu_isa,
            "kernels": provenance.kernels,
            "started_at": now,
            "finished_at": now,
            "error": (f"imported from {directory.resolve()}: exported from {manifest.get('source')} on "
                      f"{manifest.get('host')} by lqrrepro {manifest.get('lqrrepro_version')} "
                      f"({manifest.get('git_commit') or 'no git commit'})"),
        }  # fmt: skip
        for key in insert_keys:
            run = source[key]
            values = _arriving(run)
            run_id = s.execute(
                insert(RunModel.__table__).values(**values).returning(RunModel.run_id)
            ).scalar_one()
            report.inserted += 1
            report.test_episodes += _write_records(s, run_id, source[key], values["state"], mark)
            report.by_state[values["state"].value] = report.by_state.get(values["state"].value, 0) + 1
        for key, run_id in replace:
            run = source[key]
            for model in (TestEpisodeModel, TraceModel, DiagnosticModel):
                s.execute(delete(model.__table__).where(model.__table__.c.run_id == run_id))
            values = {k: v for k, v in run.values.items() if k != "run_key"}
            values.update(lease_token=None, lease_expires=None)
            s.execute(update(RunModel.__table__).where(RunModel.run_id == run_id).values(**values))
            report.replaced += 1
            report.test_episodes += _write_records(s, run_id, run, RunState.done, mark)
            report.by_state["done"] = report.by_state.get("done", 0) + 1
        for key, run_id in fill:
            run = source[key]
            values = {k: v for k, v in _arriving(run).items() if k != "run_key"}
            values.update(lease_token=None, lease_expires=None)
            s.execute(update(RunModel.__table__).where(RunModel.run_id == run_id).values(**values))
            report.filled += 1
            report.test_episodes += _write_records(s, run_id, run, values["state"], mark)
            report.by_state[values["state"].value] = report.by_state.get(values["state"].value, 0) + 1
    return report


def _arriving(run: _SourceRun) -> dict[str, Any]:
    """The run's values as they arrive here: a run running in the source comes in queued (its lease is the
    source database's), its running attempt marked lost (in place on ``run``)."""
    values = dict(run.values)
    if values["state"] is RunState.running:
        values.update(state=RunState.queued, worker=None, host=None, heartbeat_at=None)
        run.attempts = [dict(a, outcome="lost") if a["outcome"] == "running" else a for a in run.attempts]
    return values


def _never_started(s: Any, run_ids: list[int]) -> set[int]:
    """Of ``run_ids``, those with no attempt row and no test episode (queued here, never claimed)."""
    out: set[int] = set()
    for i in range(0, len(run_ids), _CHUNK):
        chunk = run_ids[i : i + _CHUNK]
        started = set(s.execute(
            select(AttemptModel.run_id).where(AttemptModel.run_id.in_(chunk)).union(
                select(TestEpisodeModel.run_id).where(TestEpisodeModel.run_id.in_(chunk)))
        ).scalars())  # fmt: skip
        out.update(r for r in chunk if r not in started)
    return out


def _write_records(s: Any, run_id: int, run: _SourceRun, state: RunState, mark: dict[str, Any]) -> int:
    """Insert one run's episodes, traces, diagnostics and attempts (and the import's own attempt)."""
    for model, rows in ((TestEpisodeModel, run.episodes), (TraceModel, run.traces),
                        (DiagnosticModel, run.diagnostics), (AttemptModel, run.attempts)):  # fmt: skip
        for i in range(0, len(rows), _CHUNK):
            s.execute(insert(model.__table__), [dict(r, run_id=run_id) for r in rows[i : i + _CHUNK]])
    if state is not RunState.queued or run.episodes:
        attempt = run.values.get("attempts") or 0
        s.execute(insert(AttemptModel.__table__).values(**mark, run_id=run_id, attempt=attempt))
    return len(run.episodes)

"""The experiment database: queueing, claims, leases, fenced writes, status. Every SQL statement lives here.

Concurrency model
-----------------
* A **claim** is one statement: an ``UPDATE ... RETURNING`` over up to S claimable runs of one cohort
  (queued, or running with an expired lease and attempts left). On SQLite the transaction is
  ``BEGIN IMMEDIATE`` (one writer at a time); on PostgreSQL the sub-selects use
  ``FOR UPDATE SKIP LOCKED`` so concurrent claims pass each other by. Expiry is judged by the database's
  clock. Each claim gets a fresh random lease token.
* Every later write names the token, and its first statement is a conditional ``UPDATE`` of the run
  ``WHERE run_id = ? AND lease_token = ? AND state = 'running'``. If that touches no row the lease was
  lost (expired and reclaimed, or cancelled) and the write changes nothing; the method reports it in its
  return value.
* Test-episode rows are upserted on ``(run_id, test_index)``: a run resumed from a checkpoint re-writes
  the episodes after the checkpoint instead of duplicating them.
"""

from __future__ import annotations

import json
import math
import re
import secrets
from collections.abc import Collection, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from sqlalchemy import (
    ColumnElement,
    and_,
    case,
    delete,
    func,
    literal_column,
    or_,
    select,
    true,
    update,
)
from sqlalchemy.dialects import postgresql, sqlite
from sqlalchemy.engine import URL
from sqlalchemy.orm import Session, defer, sessionmaker

from lqrrepro.provenance import Provenance
from lqrrepro.records import FLOAT_FIELDS, RECORD_FIELDS, TestRecord, column_name
from lqrrepro.store.engine import display_url, make_engine, parse_url, session_scope
from lqrrepro.store.errors import StoreError
from lqrrepro.store.migrate import prepare_database
from lqrrepro.store.models import (
    AttemptModel,
    DiagnosticModel,
    RunModel,
    RunState,
    TestEpisodeModel,
    TraceModel,
)

ERROR_TAIL_CHARS = 4000
_CHUNK = 500


@dataclass(frozen=True)
class RunSpec:
    """One run to queue."""

    run_key: str
    cohort_key: str
    recipe_name: str
    recipe_content: str
    variant: str
    env: str
    seed: int
    max_attempts: int
    grid_point: str | None = None
    "JSON {dotted recipe key: value} of a sensitivity-grid run (``queue --grid``); None otherwise"


@dataclass(frozen=True)
class QueueResult:
    queued: int
    "new rows"
    existing: dict[str, int]
    "runs of the selection already in the database, by state"


@dataclass(frozen=True)
class ClaimedRun:
    run_id: int
    run_key: str
    seed: int
    attempt: int
    "the run's attempt number of this claim (1 for the first)"
    reclaimed: bool
    "the previous holder's lease had expired"


@dataclass(frozen=True)
class Claim:
    """A cohort claimed by one worker: runs of one recipe content, variant and task."""

    token: str
    cohort_key: str
    recipe_name: str
    recipe_content: str
    variant: str
    env: str
    runs: tuple[ClaimedRun, ...]


@dataclass(frozen=True)
class ClaimableRun:
    run_key: str
    seed: int
    learning_steps: int
    "learning steps stored at its last test episode (0 before the first): how far a resume starts"


@dataclass(frozen=True)
class ClaimableCohort:
    """What a claim of this cohort would take now (:meth:`Store.claimable_cohorts`)."""

    cohort_key: str
    recipe_content: str
    variant: str
    env: str
    runs: tuple[ClaimableRun, ...]
    "in claim order, at most the cohort size asked for"
    grid_point: str | None = None
    "the ``queue --grid`` point of its runs (JSON, as stored), None outside a grid"


@dataclass(frozen=True)
class RunFilter:
    """A selection of runs for status, retry and cancel; empty fields select everything."""

    recipe_name: str | None = None
    variants: tuple[str, ...] = ()
    envs: tuple[str, ...] = ()
    seeds: tuple[int, ...] = ()

    def clause(self) -> ColumnElement[bool]:
        parts: list[ColumnElement[bool]] = []
        if self.recipe_name:
            parts.append(RunModel.recipe_name == self.recipe_name)
        if self.variants:
            parts.append(RunModel.variant.in_(self.variants))
        if self.envs:
            parts.append(RunModel.env.in_(self.envs))
        if self.seeds:
            parts.append(RunModel.seed.in_(self.seeds))
        return and_(True, *parts)


@dataclass(frozen=True)
class ClaimScope:
    """Which queued runs ``work`` claims: only those ``runs`` selects, or (``then_rest``) those first and
    then the rest of the queue. Either way a partly done run goes before a fresh one
    (:meth:`Store._claim_order`); with ``then_rest`` that includes one outside the selection, whose
    checkpoint holds sunk work. With ``then_rest`` a claim whose cohort has room left takes the same
    cohort's runs outside the selection too (a cohort is one variant, task and recipe: its next seeds).
    The default scope is the whole queue in queue order."""

    runs: RunFilter = RunFilter()
    then_rest: bool = False

    @property
    def restricts(self) -> bool:
        """Whether some queued runs are out of reach (a selection without ``then_rest``)."""
        return not self.then_rest and self.runs != RunFilter()

    def where(self) -> ColumnElement[bool]:
        """The runs a claim may take."""
        return true() if self.then_rest else self.runs.clause()

    def first(self) -> ColumnElement[int]:
        """0 for a run of the selection, 1 for the rest (an order term)."""
        return case((self.runs.clause(), 0), else_=1)


@dataclass(frozen=True)
class FailedRun:
    run_id: int
    variant: str
    env: str
    seed: int
    attempts: int
    max_attempts: int
    error_line: str


@dataclass(frozen=True)
class StatusReport:
    counts: dict[tuple[str, str], dict[str, int]]
    "(variant, env) -> state -> runs"
    failed: list[FailedRun]

    def totals(self) -> dict[str, int]:
        out = {s.value: 0 for s in RunState}
        for by_state in self.counts.values():
            for state, n in by_state.items():
                out[state] += n
        return out


@dataclass(frozen=True)
class CohortRate:
    """How fast ``work`` trained one cohort (one claim, one lease token) from scratch to done."""

    variant: str
    env: str
    cohort_size: int
    "runs (seeds) in the cohort"
    seed_steps: int
    "learning steps of all its runs"
    wall_s: float
    "from the claim to the last run's completion, on the database's clock"
    host: str
    worker: str
    started_at: float
    finished_at: float
    recipe_content: str
    "the runs' recipe as JSON (what decides their cost: networks, precision, minibatches)"

    @property
    def seed_steps_per_s(self) -> float:
        return self.seed_steps / self.wall_s if self.wall_s > 0 else math.nan


@dataclass(frozen=True)
class RetryResult:
    requeued: int
    exhausted: int
    "runs of the selection that used all their attempts (not requeued)"
    redone: int = 0
    "done runs among the requeued, whose results gave way"


@dataclass
class WriteReport:
    """The outcome of a fenced batch write: which runs accepted it, which had lost their lease."""

    accepted: set[int] = field(default_factory=set)
    rejected: set[int] = field(default_factory=set)


def _json(value: Any) -> str:
    return json.dumps(value, default=_json_default, separators=(",", ":"))


def _json_default(o: Any) -> Any:
    if hasattr(o, "tolist"):  # numpy arrays and scalars, torch tensors
        return o.tolist()
    if hasattr(o, "item"):
        return o.item()
    raise TypeError(f"cannot store a {type(o).__name__} as JSON")


def _float(x: Any) -> float | None:
    if x is None:
        return None
    v = float(x)
    return None if math.isnan(v) else v


def _record_row(record: TestRecord) -> dict[str, Any]:
    """A ``test_episodes`` row from a record's fields by their stored names, NaN floats as NULL (any object
    with the :class:`TestRecord` fields will do); the seed is the run's, not a column here."""
    return {
        column_name(f): _float(getattr(record, f)) if f in FLOAT_FIELDS else int(getattr(record, f))
        for f in RECORD_FIELDS
        if f != "seed"
    }


def _first_line(text: str | None) -> str:
    """The line that says what went wrong: a traceback's last line, without the exception's module."""
    lines = [ln for ln in (text or "").strip().splitlines() if ln.strip()]
    line = lines[-1].strip() if lines else ""
    return re.sub(r"^(?:[A-Za-z_]\w*\.)+(?=[A-Za-z_]\w*: )", "", line)


def first_claims(rows: Sequence[Any], cohort_size: int) -> list[list[Any]]:
    """The runs a claim of each cohort key would take from ``rows`` (claimable runs, in claim order):
    its first ``cohort_size``, the keys in the order of their first run."""
    by_key: dict[str, list[Any]] = {}
    for r in rows:
        group = by_key.setdefault(r.cohort_key, [])
        if len(group) < cohort_size:
            group.append(r)
    return list(by_key.values())


def successive_claims(rows: Sequence[Any], cohort_size: int) -> list[list[Any]]:
    """The claims that drain ``rows`` (claimable runs, in claim order), one after another: each takes the
    key of the first run left and that key's first ``cohort_size`` runs left, as :meth:`Store.claim`."""
    left = list(rows)
    claims: list[list[Any]] = []
    while left:
        key = left[0].cohort_key
        taken = [r for r in left if r.cohort_key == key][:cohort_size]
        claims.append(taken)
        ids = {id(r) for r in taken}
        left = [r for r in left if id(r) not in ids]
    return claims


class Store:
    """One experiment database (SQLite file or PostgreSQL database)."""

    def __init__(self, url: URL) -> None:
        self._url = url
        self.url = display_url(url)
        self.engine = make_engine(url)
        self.dialect = self.engine.dialect.name
        self._sessions = sessionmaker(self.engine, expire_on_commit=False)
        self._read_sessions = sessionmaker(
            self.engine.execution_options(sqlite_begin="DEFERRED"), expire_on_commit=False
        )

    @classmethod
    def open(cls, url: str, *, create: bool = True) -> Store:
        """Open ``url``; with ``create`` make the schema if absent. Refuses a newer schema, a bad URL,
        an unreachable server and a SQLite file on a network filesystem, each with a one-line error."""
        u = parse_url(url)
        store = cls(u)
        try:
            prepare_database(u, store.engine, create=create)
        except BaseException:
            store.close()
            raise
        return store

    def close(self) -> None:
        self.engine.dispose()

    def __enter__(self) -> Store:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def session(self, *, write: bool = True) -> Any:
        return session_scope(self._sessions if write else self._read_sessions, self.url)

    # ----------------------------------------------------------------------------------------
    # Clock and dialect helpers.

    def _now(self) -> ColumnElement[float]:
        """Unix seconds on the database's clock."""
        if self.dialect == "sqlite":
            return literal_column("((julianday('now') - 2440587.5) * 86400.0)")
        return literal_column("CAST(EXTRACT(EPOCH FROM clock_timestamp()) AS DOUBLE PRECISION)")

    def now(self) -> float:
        with self.session(write=False) as s:
            return float(s.execute(select(self._now())).scalar_one())

    def _insert(self, model: Any) -> Any:
        return (sqlite.insert if self.dialect == "sqlite" else postgresql.insert)(model)

    def _upsert(self, s: Session, model: Any, rows: list[dict[str, Any]], keys: list[str]) -> None:
        if not rows:
            return
        stmt = self._insert(model.__table__)  # keys are column names ("return", not return_)
        cols = [c for c in rows[0] if c not in keys]
        stmt = stmt.on_conflict_do_update(
            index_elements=keys, set_={c: getattr(stmt.excluded, c) for c in cols}
        )
        s.execute(stmt, rows)

    def _lock(self, s: Session, where: ColumnElement[bool]) -> None:
        """PostgreSQL: lock the matching runs in run_id order before a multi-row update.

        Every multi-run write takes its row locks in the same order, so a worker's heartbeat and its
        record writes (or a cancel) cannot deadlock. SQLite needs nothing: a writer holds the file.
        """
        if self.dialect == "postgresql":
            s.execute(select(RunModel.run_id).where(where).order_by(RunModel.run_id).with_for_update())

    def _fence(self, s: Session, token: str, run_id: int, **values: Any) -> int | None:
        """Touch run ``run_id`` if ``token`` still holds it; its attempt number, else None."""
        values.setdefault("heartbeat_at", self._now())
        stmt = (
            update(RunModel)
            .where(
                RunModel.run_id == run_id,
                RunModel.lease_token == token,
                RunModel.state == RunState.running,
            )
            .values(**values)
            .returning(RunModel.attempts)
        )
        return s.execute(stmt).scalar_one_or_none()

    # ----------------------------------------------------------------------------------------
    # Queue.

    def queue(self, specs: Sequence[RunSpec]) -> QueueResult:
        """Insert the runs that are not in the database yet; report the others by state."""
        existing: dict[str, int] = {}
        queued = 0
        with self.session() as s:
            known: set[str] = set()
            keys = [sp.run_key for sp in specs]
            for i in range(0, len(keys), _CHUNK):
                chunk = keys[i : i + _CHUNK]
                for key, state in s.execute(
                    select(RunModel.run_key, RunModel.state).where(RunModel.run_key.in_(chunk))
                ):
                    known.add(key)
                    existing[state.value] = existing.get(state.value, 0) + 1
            now = s.execute(select(self._now())).scalar_one()
            rows = [
                {
                    "run_key": sp.run_key,
                    "cohort_key": sp.cohort_key,
                    "recipe_name": sp.recipe_name,
                    "recipe_content": sp.recipe_content,
                    "grid_point": sp.grid_point,
                    "variant": sp.variant,
                    "env": sp.env,
                    "seed": sp.seed,
                    "state": RunState.queued,
                    "attempts": 0,
                    "max_attempts": sp.max_attempts,
                    "created_at": now,
                }
                for sp in specs
                if sp.run_key not in known
            ]
            for i in range(0, len(rows), _CHUNK):
                chunk_rows = rows[i : i + _CHUNK]
                stmt = self._insert(RunModel).on_conflict_do_nothing(index_elements=["run_key"])
                s.execute(stmt, chunk_rows)
            queued = len(rows)
        return QueueResult(queued=queued, existing=existing)

    # ----------------------------------------------------------------------------------------
    # Claims and leases.

    def _claimable(self, scope: ClaimScope | None = None) -> ColumnElement[bool]:
        """Runs a claim may take now (queued, or running under a lapsed lease with attempts left), of those
        ``scope`` selects."""
        claimable = or_(
            RunModel.state == RunState.queued,
            and_(
                RunModel.state == RunState.running,
                RunModel.lease_expires < self._now(),
                RunModel.attempts < RunModel.max_attempts,
            ),
        )
        return claimable if scope is None else and_(claimable, scope.where())

    @staticmethod
    def _claim_order(scope: ClaimScope | None = None) -> tuple[ColumnElement[Any], ...]:
        """Partly done runs first, then the scope's selection (``work --then-rest``), then queue order. A
        run released mid-way (Ctrl-C, ``work --for``'s deadline, a lost lease) holds sunk work in its
        checkpoint: finishing it first costs only its rest, frees the checkpoint, and does not leave it to
        a machine reset; a budget then goes to it before a fresh cohort."""
        started = case((func.coalesce(RunModel.learning_steps, 0) > 0, 0), else_=1)
        if scope is None:
            return started, RunModel.run_id
        return started, scope.first(), RunModel.run_id

    def claim(
        self,
        *,
        worker: str,
        host: str,
        cohort_size: int,
        lease_s: float,
        provenance: Provenance,
        cohort_keys: Collection[str] | None = None,
        scope: ClaimScope | None = None,
    ) -> Claim | None:
        """Atomically claim up to ``cohort_size`` runs of one cohort; None if nothing is claimable.

        ``cohort_keys``: claim only a cohort of these keys (``work --for`` passes the cohorts that fit
        its time left); None: the first claimable cohort. ``scope``: which runs, in which order
        (:class:`ClaimScope`); None: the whole queue in queue order."""
        if cohort_keys is not None and not cohort_keys:
            return None
        token = secrets.token_hex(16)
        pg = self.dialect == "postgresql"
        claimable = self._claimable(scope)
        order = self._claim_order(scope)
        with self.session() as s:
            self._fail_exhausted(s)
            pick = select(RunModel.cohort_key).where(claimable).order_by(*order).limit(1)
            if cohort_keys is not None:
                pick = pick.where(RunModel.cohort_key.in_(sorted(cohort_keys)))
            if pg:
                pick = pick.with_for_update(skip_locked=True)
            targets = (
                select(RunModel.run_id)
                .where(claimable, RunModel.cohort_key == pick.scalar_subquery())
                .order_by(*order)
                .limit(cohort_size)
            )
            if pg:
                targets = targets.with_for_update(skip_locked=True)
            now = self._now()
            stmt = (
                update(RunModel)
                .where(RunModel.run_id.in_(targets))
                .values(
                    state=RunState.running,
                    lease_token=token,
                    lease_expires=now + lease_s,
                    heartbeat_at=now,
                    attempts=RunModel.attempts + 1,
                    worker=worker,
                    host=host,
                    started_at=now,
                    finished_at=None,
                )
                .returning(
                    RunModel.run_id,
                    RunModel.run_key,
                    RunModel.seed,
                    RunModel.attempts,
                    RunModel.cohort_key,
                    RunModel.recipe_name,
                    RunModel.recipe_content,
                    RunModel.variant,
                    RunModel.env,
                )
            )
            rows = sorted(s.execute(stmt).all(), key=lambda r: r.seed)
            if not rows:
                return None
            ids = [r.run_id for r in rows]
            # The holders of reclaimed runs lost them: close their attempts.
            lost = self._close_attempts(s, ids, "lost", now)
            started = s.execute(select(now)).scalar_one()
            s.execute(
                AttemptModel.__table__.insert(),
                [
                    {
                        "run_id": r.run_id,
                        "attempt": r.attempts,
                        "lease_token": token,
                        "outcome": "running",
                        "worker": worker,
                        "host": host,
                        "device": provenance.device,
                        "cohort_size": len(rows),
                        "resumed": False,
                        "lqrrepro_version": provenance.lqrrepro_version,
                        "git_commit": provenance.git_commit,
                        "git_dirty": provenance.git_dirty,
                        "python_version": provenance.python_version,
                        "torch_version": provenance.torch_version,
                        "numpy_version": provenance.numpy_version,
                        "cpu_model": provenance.cpu_model,
                        "cpu_isa": provenance.cpu_isa,
                        "kernels": provenance.kernels,
                        "started_at": started,
                    }
                    for r in rows
                ],
            )
            first = rows[0]
            return Claim(
                token=token,
                cohort_key=first.cohort_key,
                recipe_name=first.recipe_name,
                recipe_content=first.recipe_content,
                variant=first.variant,
                env=first.env,
                runs=tuple(
                    ClaimedRun(r.run_id, r.run_key, r.seed, r.attempts, r.run_id in lost) for r in rows
                ),
            )

    def claimable_cohorts(
        self, cohort_size: int, *, every: bool = False, scope: ClaimScope | None = None
    ) -> list[ClaimableCohort]:
        """Every cohort claimable now (within ``scope``, as :meth:`claim`), in the order claims take them,
        each with the (at most ``cohort_size``) runs a claim would take; for pricing a claim before making
        it (``work --for``).

        ``every``: the claims that would drain the queue, one after another (``work --dry-run``): a
        cohort key with more claimable runs than ``cohort_size`` comes as several cohorts, each where
        the claim after the one before would take it."""
        with self.session(write=False) as s:
            rows = s.execute(
                select(RunModel.cohort_key, RunModel.recipe_content, RunModel.variant, RunModel.env)
                .add_columns(RunModel.run_key, RunModel.seed, RunModel.learning_steps, RunModel.grid_point)
                .where(self._claimable(scope))
                .order_by(*self._claim_order(scope))
            ).all()
        groups = successive_claims(rows, cohort_size) if every else first_claims(rows, cohort_size)
        return [
            ClaimableCohort(
                cohort_key=g[0].cohort_key,
                recipe_content=g[0].recipe_content,
                variant=g[0].variant,
                env=g[0].env,
                runs=tuple(ClaimableRun(r.run_key, r.seed, int(r.learning_steps or 0)) for r in g),
                grid_point=g[0].grid_point,
            )
            for g in groups
        ]

    @staticmethod
    def _close_attempts(s: Session, ids: Sequence[int], outcome: str, now: Any) -> set[int]:
        """Close the still-running attempts of runs ``ids`` as ``outcome``; the run ids they belonged to."""
        if not ids:
            return set()
        return set(
            s.execute(
                update(AttemptModel)
                .where(AttemptModel.run_id.in_(ids), AttemptModel.outcome == "running")
                .values(outcome=outcome, finished_at=now)
                .returning(AttemptModel.run_id)
            ).scalars()
        )

    def _fail_exhausted(self, s: Session) -> None:
        """Runs whose holder stopped heartbeating on their last allowed attempt end as failed."""
        now = self._now()
        exhausted = and_(
            RunModel.state == RunState.running,
            RunModel.lease_expires < now,
            RunModel.attempts >= RunModel.max_attempts,
        )
        self._lock(s, exhausted)
        ids = list(
            s.execute(
                update(RunModel)
                .where(exhausted)
                .values(
                    state=RunState.failed,
                    finished_at=now,
                    last_error=literal_column("'lease expired on the last allowed attempt (worker '")
                    + func.coalesce(RunModel.worker, "?")
                    + literal_column("' on '")
                    + func.coalesce(RunModel.host, "?")
                    + literal_column("' stopped heartbeating)'"),
                )
                .returning(RunModel.run_id)
            ).scalars()
        )
        self._close_attempts(s, ids, "lost", now)

    def heartbeat(self, token: str, lease_s: float) -> set[int]:
        """Extend the lease of every run ``token`` still holds; the run ids still held."""
        now = self._now()
        held = and_(RunModel.lease_token == token, RunModel.state == RunState.running)
        with self.session() as s:
            self._lock(s, held)
            return set(
                s.execute(
                    update(RunModel)
                    .where(held)
                    .values(lease_expires=now + lease_s, heartbeat_at=now)
                    .returning(RunModel.run_id)
                ).scalars()
            )

    def mark_resumed(self, token: str, resumed: Mapping[int, bool]) -> None:
        """Record in provenance whether each run of the claim continued from a checkpoint."""
        with self.session() as s:
            for flag in (True, False):
                ids = [run_id for run_id, r in resumed.items() if bool(r) is flag]
                if ids:
                    s.execute(
                        update(AttemptModel)
                        .where(AttemptModel.lease_token == token, AttemptModel.run_id.in_(ids))
                        .values(resumed=flag)
                    )

    def note_attempts(self, token: str, run_ids: Iterable[int], message: str) -> None:
        """Append ``message`` (a problem that did not stop the run) to the ``error`` of the attempts of
        ``run_ids`` under ``token``; the outcome stays what it is."""
        ids = sorted(run_ids)
        if not ids:
            return
        line = message.splitlines()[0] if message else ""
        with self.session() as s:
            s.execute(
                update(AttemptModel)
                .where(AttemptModel.lease_token == token, AttemptModel.run_id.in_(ids))
                .values(error=func.coalesce(AttemptModel.error + "\n", "") + line)
            )

    # ----------------------------------------------------------------------------------------
    # Fenced writes.

    def write_records(self, token: str, records: Mapping[int, Sequence[TestRecord]]) -> WriteReport:
        """Upsert test-episode records, ``{run_id: [records]}``, in one transaction, fenced per run."""
        report = WriteReport()
        with self.session() as s:
            for run_id, recs in sorted(records.items()):
                if not recs:
                    continue
                last = max(recs, key=lambda r: r.test_index)
                attempt = self._fence(
                    s,
                    token,
                    run_id,
                    test_index=int(last.test_index),
                    learning_episodes=int(last.learning_episodes),
                    learning_steps=int(last.learning_steps),
                    learning_time=float(last.learning_time),
                )
                if attempt is None:
                    report.rejected.add(run_id)
                    continue
                report.accepted.add(run_id)
                rows = [{**_record_row(r), "run_id": run_id, "attempt": attempt} for r in recs]
                self._upsert(s, TestEpisodeModel, rows, ["run_id", "test_index"])
        return report

    def write_trace(self, token: str, run_id: int, test_index: int, trace: Mapping[str, Any]) -> bool:
        """Store the trace of one test episode (fenced); False if the lease was lost."""
        with self.session() as s:
            if self._fence(s, token, run_id) is None:
                return False
            row = {"run_id": run_id, "test_index": int(test_index), "data": _json(dict(trace))}
            self._upsert(s, TraceModel, [row], ["run_id", "test_index"])
        return True

    def write_diagnostics(self, token: str, run_id: int, diagnostics: Mapping[str, Any]) -> bool:
        """Store the run's diagnostics (fenced, latest wins); False if the lease was lost."""
        with self.session() as s:
            attempt = self._fence(s, token, run_id)
            if attempt is None:
                return False
            now = s.execute(select(self._now())).scalar_one()
            row = {"run_id": run_id, "attempt": attempt, "data": _json(dict(diagnostics)), "written_at": now}
            self._upsert(s, DiagnosticModel, [row], ["run_id"])
        return True

    def _finish(
        self,
        token: str,
        run_ids: Iterable[int],
        state: RunState,
        outcome: str,
        error: str | None = None,
    ) -> WriteReport:
        report = WriteReport()
        now = self._now()
        values: dict[str, Any] = {"state": state}
        if state is RunState.queued:
            values |= {
                "attempts": RunModel.attempts - 1,
                "lease_token": None,
                "lease_expires": None,
                "worker": None,
                "host": None,
            }
        else:
            values |= {"finished_at": now, "lease_expires": None}
        if error is not None:
            values["last_error"] = error[-ERROR_TAIL_CHARS:]
        with self.session() as s:
            for run_id in sorted(run_ids):
                if self._fence(s, token, run_id, **values) is None:
                    report.rejected.add(run_id)
                    continue
                report.accepted.add(run_id)
            if report.accepted:
                s.execute(
                    update(AttemptModel)
                    .where(AttemptModel.lease_token == token, AttemptModel.run_id.in_(report.accepted))
                    .values(
                        outcome=outcome,
                        finished_at=now,
                        # notes of the attempt (note_attempts) stay in front of a failure's error
                        **(
                            {}
                            if error is None
                            else {
                                "error": func.coalesce(AttemptModel.error + "\n", "")
                                + error[-ERROR_TAIL_CHARS:]
                            }
                        ),
                    )
                )
        return report

    def complete(self, token: str, run_ids: Iterable[int]) -> WriteReport:
        """Mark runs done (fenced)."""
        return self._finish(token, run_ids, RunState.done, "done")

    def fail(self, token: str, run_ids: Iterable[int], error: str) -> WriteReport:
        """Mark runs failed with the tail of ``error`` (fenced)."""
        return self._finish(token, run_ids, RunState.failed, "failed", error)

    def release(self, token: str, run_ids: Iterable[int]) -> WriteReport:
        """Give runs back to the queue (fenced); the attempt does not count."""
        return self._finish(token, run_ids, RunState.queued, "released")

    # ----------------------------------------------------------------------------------------
    # Status, retry, cancel.

    def work_left(self, scope: ClaimScope | None = None) -> tuple[int, int]:
        """(runs claimable now, runs running under a live lease), of those ``scope`` may claim."""
        within = scope.where() if scope is not None else true()
        with self.session(write=False) as s:
            claimable = s.execute(select(func.count()).where(self._claimable(scope))).scalar_one()
            running = s.execute(
                select(func.count()).where(
                    RunModel.state == RunState.running, RunModel.lease_expires >= self._now(), within
                )
            ).scalar_one()
        return int(claimable), int(running)

    def counts(self, flt: RunFilter | None = None) -> dict[str, int]:
        """Runs by state."""
        out = {s.value: 0 for s in RunState}
        with self.session(write=False) as s:
            q = select(RunModel.state, func.count()).group_by(RunModel.state)
            if flt is not None:
                q = q.where(flt.clause())
            for state, n in s.execute(q):
                out[state.value] = int(n)
        return out

    def status(self, flt: RunFilter | None = None, *, max_failed: int = 50) -> StatusReport:
        where = (flt or RunFilter()).clause()
        with self.session(write=False) as s:
            counts: dict[tuple[str, str], dict[str, int]] = {}
            for variant, env, state, n in s.execute(
                select(RunModel.variant, RunModel.env, RunModel.state, func.count())
                .where(where)
                .group_by(RunModel.variant, RunModel.env, RunModel.state)
            ):
                counts.setdefault((variant, env), {})[state.value] = int(n)
            failed = [
                FailedRun(
                    r.run_id, r.variant, r.env, r.seed, r.attempts, r.max_attempts, _first_line(r.last_error)
                )
                for r in s.execute(
                    select(RunModel)
                    .options(defer(RunModel.recipe_content))  # a recipe's JSON per row: not needed here
                    .where(where, RunModel.state == RunState.failed)
                    .order_by(RunModel.run_id)
                    .limit(max_failed)
                ).scalars()
            ]
        return StatusReport(counts=counts, failed=failed)

    def retry(
        self, flt: RunFilter, *, states: Sequence[RunState], max_attempts: int | None = None
    ) -> RetryResult:
        """Requeue runs in ``states`` that have attempts left (optionally raising their limit first).

        A done run among them starts over: its test episodes, traces and diagnostics are deleted and its
        progress is cleared, so the next claim trains it from scratch and nothing of the old run mixes
        with the new one; its ``attempts`` rows stay, as history (what made the old numbers)."""
        if max_attempts is not None and max_attempts < 1:
            raise StoreError(f"--max-attempts {max_attempts}: a run needs at least one attempt")
        with self.session() as s:
            sel = and_(flt.clause(), RunModel.state.in_(states))
            self._lock(s, sel)
            if max_attempts is not None:
                s.execute(update(RunModel).where(sel).values(max_attempts=max_attempts))
            redo = list(s.execute(
                select(RunModel.run_id).where(
                    sel, RunModel.state == RunState.done, RunModel.attempts < RunModel.max_attempts
                )
            ).scalars())  # fmt: skip
            for i in range(0, len(redo), _CHUNK):
                ids = redo[i : i + _CHUNK]
                for model in (TestEpisodeModel, TraceModel, DiagnosticModel):
                    s.execute(delete(model).where(model.run_id.in_(ids)))
                s.execute(update(RunModel).where(RunModel.run_id.in_(ids)).values(
                    test_index=None, learning_episodes=None, learning_steps=None, learning_time=None,
                    started_at=None, finished_at=None, last_error=None,
                ))  # fmt: skip
            requeued = s.execute(
                update(RunModel)
                .where(sel, RunModel.attempts < RunModel.max_attempts)
                .values(state=RunState.queued, lease_token=None, lease_expires=None, worker=None, host=None)
                .returning(RunModel.run_id)
            ).all()
            exhausted = s.execute(select(func.count()).where(sel)).scalar_one()
        return RetryResult(requeued=len(requeued), exhausted=int(exhausted), redone=len(redo))

    def cancel(self, flt: RunFilter) -> int:
        """Cancel queued and running runs; a running run's worker loses its lease at its next write."""
        now = self._now()
        cancellable = and_(flt.clause(), RunModel.state.in_([RunState.queued, RunState.running]))
        with self.session() as s:
            self._lock(s, cancellable)
            ids = list(
                s.execute(
                    update(RunModel)
                    .where(cancellable)
                    .values(state=RunState.cancelled, finished_at=now, lease_expires=None)
                    .returning(RunModel.run_id)
                ).scalars()
            )
            self._close_attempts(s, ids, "cancelled", now)
        return len(ids)

    def partly_done(self) -> list[str]:
        """The run keys of queued runs that learned some steps before they were released (a resume
        continues them where their checkpoint is on the resuming machine; elsewhere they start over)."""
        with self.session(write=False) as s:
            keys = s.execute(
                select(RunModel.run_key)
                .where(RunModel.state == RunState.queued, RunModel.learning_steps > 0)
                .order_by(RunModel.run_id)
            ).scalars()
            return list(keys)

    # ----------------------------------------------------------------------------------------
    # Reads for frames and tests.

    def cohort_rates(self) -> list[CohortRate]:
        """The real-path rate of every cohort ``work`` trained here from scratch to done, oldest first.

        Read from what ``work`` writes anyway: the ``attempts`` of one lease token (its claim) and the
        learning steps of their runs. A cohort with a resumed or unfinished run says nothing about a whole
        run's cost and is left out, and so are imported runs (no wall time here)."""
        with self.session(write=False) as s:
            rows = s.execute(
                select(
                    AttemptModel.lease_token,
                    AttemptModel.outcome,
                    AttemptModel.resumed,
                    AttemptModel.cohort_size,
                    AttemptModel.host,
                    AttemptModel.worker,
                    AttemptModel.started_at,
                    AttemptModel.finished_at,
                    RunModel.variant,
                    RunModel.env,
                    RunModel.learning_steps,
                    RunModel.recipe_content,
                )  # fmt: skip
                .join(RunModel, RunModel.run_id == AttemptModel.run_id)
                .where(AttemptModel.outcome != "imported")
                .order_by(AttemptModel.attempt_id)
            ).all()
        by_token: dict[str, list[Any]] = {}
        for row in rows:
            by_token.setdefault(row.lease_token, []).append(row)
        out = []
        for group in by_token.values():
            first = group[0]
            whole = len(group) == first.cohort_size and all(
                r.outcome == "done" and not r.resumed and r.finished_at is not None and r.learning_steps
                for r in group
            )
            if not whole:
                continue
            finished = max(r.finished_at for r in group)
            out.append(
                CohortRate(
                    variant=first.variant,
                    env=first.env,
                    cohort_size=first.cohort_size,
                    seed_steps=sum(int(r.learning_steps) for r in group),
                    wall_s=finished - first.started_at,
                    host=first.host,
                    worker=first.worker,
                    started_at=first.started_at,
                    finished_at=finished,
                    recipe_content=first.recipe_content,
                )  # fmt: skip
            )
        return sorted(out, key=lambda c: c.finished_at)

    def attempts(self, run_id: int | None = None) -> list[dict[str, Any]]:
        """Provenance rows, oldest first."""
        with self.session(write=False) as s:
            q = select(AttemptModel).order_by(AttemptModel.attempt_id)
            if run_id is not None:
                q = q.where(AttemptModel.run_id == run_id)
            return [
                {c.key: getattr(a, c.key) for c in AttemptModel.__mapper__.column_attrs}
                for a in s.execute(q).scalars()
            ]

"""The worker pool: a parent process and N worker processes that drain the run queue.

Each worker (a ``spawn``-ed process, one torch thread) loops: claim a cohort (up to S runs of one recipe
content, variant and task), train it with :func:`lqrrepro.learn.cohort.train_cohort` writing through a
:class:`FencedSink`, then mark each run done, or failed with its error tail, or release it back to the
queue when stopping. A heartbeat thread extends the cohort's lease; a lost lease (the run was
reclaimed after an expiry, or cancelled) makes every later write of that run a no-op, and when all runs
of the cohort are lost the worker abandons it.

Stopping: the first SIGINT/SIGTERM of the parent writes to each worker's stop pipe; workers checkpoint
(``should_stop``), release their runs (which go back to ``queued`` without using up an attempt) and
exit. A second signal terminates them. A worker whose parent died stops the same way. SIGUSR1 and
SIGUSR2 stop the pool like SIGTERM: they are what batch schedulers send as a warning before a time limit
or a preemption (Slurm's ``--signal``, submitit's USR2), and their default action would kill the
process without a checkpoint. A worker that receives one of these signals itself stops the same way.

Outages: every database call of a worker goes through :func:`retry_db` (a bounded retry, about 30 s);
a worker whose database stays unavailable past it gives its runs back if it still can and stops with
one line (it is not restarted: no crash loop). A checkpoint that cannot be written (a full disk) is
a warning, noted on the attempt; training goes on from memory.

Time budget (``work --for`` / ``--until``, :attr:`WorkOptions.deadline`): before each claim a worker
prices the claimable cohorts with the rates ``queue --dry-run`` reads (:func:`budget_fit`) and claims
only one that finishes before the deadline (a cost key with no measured rate is priced by a short
calibration, ``WorkOptions.calibrate_s``; with 0, such a cohort is claimed); at the deadline the parent
stops the workers as a first Ctrl-C does (checkpoint, release, exit).

The pool reports to its caller through :class:`PoolEvent` callbacks; it never prints.
"""

from __future__ import annotations

import functools
import heapq
import math
import multiprocessing as mp
import os
import pickle
import platform
import signal
import threading
import time
import traceback
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from multiprocessing.connection import Connection
from multiprocessing.connection import wait as wait_connections
from pathlib import Path
from typing import Any

from lqrrepro import provenance
from lqrrepro.duration import parse_duration, parse_until
from lqrrepro.errors import LqrreproError
from lqrrepro.paths import DEFAULT_CHECKPOINT_DIR, checkpoint_path, make_dir
from lqrrepro.recipe import Recipe, recipe_from_content, run_length
from lqrrepro.records import LearnerWarning
from lqrrepro.store import Claim, ClaimableCohort, ClaimScope, Store, sweep
from lqrrepro.store.errors import DatabaseUnavailable, StoreError
from lqrrepro.store.progress import SweepProgress, sweep_progress

DEFAULT_LEASE_S = 60.0
PROGRESS_EVERY_S = 15.0
"how often the pool's live display re-reads the queue's rate and ETA (a query over the running runs' tests)"
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGUSR1, signal.SIGUSR2)
"signals that make the pool checkpoint, release its runs and exit (a second one kills the workers)"
DB_RETRY_DELAYS_S = (1.0, 2.0, 4.0, 8.0, 15.0)
"waits between tries of a write while the database is unreachable (about 30 s in all)"


def retry_db(call: Callable[[], Any], on_warning: Callable[[str], None]) -> Any:
    """Run ``call``; while the database is unavailable, warn, wait and try again, a bounded number of times.

    Every database call of a worker goes through here, so an outage shorter than the retries (a
    PostgreSQL restart, a SQLite lock held a while) costs a pause, not a run. Each call must be safe to
    repeat: a transaction that failed was rolled back, and the store's writes are idempotent upserts or
    fenced updates. After the last try the :class:`DatabaseUnavailable` is raised.
    """
    for delay in DB_RETRY_DELAYS_S:
        try:
            return call()
        except DatabaseUnavailable as e:
            on_warning(f"{e}; retrying in {delay:.0f} s")
            time.sleep(delay)
    return call()


class WorkError(LqrreproError):
    """A worker pool option that cannot work (no such device, no workers)."""


class WorkerStopped(LqrreproError):
    """A worker gave up: the database stayed unavailable through every retry."""


DEFAULT_COHORT = 10
"""``work --cohort``'s default: most runs (seeds) a worker trains in lockstep. Measured, not assumed:
``bench/bench_learn.py --paths real,bare --procs 2`` on this project's 2-core machine, quiet, gave the most
seed-steps per second of the whole machine at S = 10 for both algorithms (DQN 2.59x the plain learner at
S = 10 against 2.18x at S = 20; DDPG 2.41x against 2.25x; S = 1, 3, 5 lower still):
``bench/results/cohort-size.md`` (why is not measured: presumably two workers' networks at S = 20 no
longer fit the caches they share). A paper cell of 20 seeds is then 2 cohorts."""


@dataclass(frozen=True)
class WorkOptions:
    url: str
    jobs: int = 1
    cohort_size: int = DEFAULT_COHORT
    device: str = "cpu"
    checkpoint_dir: Path = DEFAULT_CHECKPOINT_DIR
    forever: bool = False
    lease_s: float = DEFAULT_LEASE_S
    "a run whose worker has not heartbeated for this long may be claimed by another"
    poll_s: float = 2.0
    "how often an idle worker looks for work"
    keep_checkpoints: bool = False
    "keep a run's checkpoint after it is done (they hold the replay memory: tens of MB each)"
    deadline: float | None = None
    "Unix time to stop at (checkpoint, release, exit); no cohort is claimed that would end after it"
    calibrate_s: float = sweep.DEFAULT_CALIBRATE_S
    """with a deadline: seconds of a calibration (``queue --dry-run``'s) that price a cohort of a cost key
    with no measured rate (0: such a cohort is claimed unpriced); the default is ``work --calibrate-s``'s"""
    scope: ClaimScope = ClaimScope()
    "which queued runs the workers claim, in which order (``work --variant ... [--then-rest]``)"

    @property
    def heartbeat_s(self) -> float:
        return max(0.2, self.lease_s / 4)


@dataclass(frozen=True)
class PoolEvent:
    """Something a worker did. ``kind``: started, claimed, progress, finished, failed, lost, warning,
    idle, calibrating (pricing a cohort with no measured rate), over_budget (a cohort it will not claim:
    it would not finish in the time left), exited (from the worker), died (the parent saw it exit
    abnormally); stopping (worker -1: the pool stops, after a signal or at its deadline)."""

    worker: int
    pid: int
    kind: str
    data: dict[str, Any] = field(default_factory=dict)


@dataclass
class WorkerView:
    """The parent's picture of one worker, kept up to date from its events."""

    index: int
    pid: int = 0
    state: str = "starting"
    variant: str = ""
    env: str = ""
    seeds: tuple[int, ...] = ()
    learning_time: float = 0.0
    "simulated seconds of learning of the cohort's slowest unfinished run"
    fraction: float = 0.0
    "of the run length, for that run"


# ------------------------------------------------------------------------------------------------
# Time budget
# ------------------------------------------------------------------------------------------------


def budget_deadline(for_: str | None, until: str | None, now: float) -> float | None:
    """The Unix time ``work --for DURATION`` or ``--until TIME`` stops at, from ``now``; None for neither.
    A bad value, or both, is a :class:`WorkError` naming it (:func:`lqrrepro.duration.parse_duration`,
    :func:`duration.parse_until`)."""
    if for_ is not None and until is not None:
        raise WorkError(f"--for {for_} --until {until}: give one of them (a duration or a time to stop at)")
    if for_ is not None:
        return now + parse_duration(for_, "--for")
    if until is not None:
        return parse_until(until, now, "--until")
    return None


@dataclass(frozen=True)
class OverBudget:
    """A claimable cohort that the measured rate says cannot finish in the time left."""

    cohort: ClaimableCohort
    seconds: float
    "its estimate"
    left_s: float
    "the time that was left"
    seeds_that_fit: int = 0
    "how many of its runs a smaller cohort could train in the time left (0: not even one)"


def partly_done_line(run_keys: Sequence[str], checkpoint_dir: Path) -> str:
    """What ``work`` says of the queued runs that learned some steps (``Store.partly_done``'s keys). A
    checkpoint lives on the machine that wrote it: a work elsewhere starts those runs over (with the same
    numbers; stored tests are upserted by index), so it says which the next work here resumes."""
    partly = len(run_keys)
    resumable = sum(checkpoint_path(checkpoint_dir, key).is_file() for key in run_keys)
    if resumable == partly:
        return f"{partly} of the queued runs are partly done (the next work here resumes them)"
    return (
        f"{partly} of the queued runs are partly done, {resumable} with a checkpoint in {checkpoint_dir} "
        "(the next work here resumes those; the others start over)"
    )


@dataclass(frozen=True)
class CohortPrice:
    """What a claimable cohort costs one worker, at the rates ``queue --dry-run`` reads."""

    rate: sweep.Rate | None
    "its rate (:func:`sweep.rate_for`); None: nothing prices it here (or this lqrrepro cannot read it)"
    steps_left: int
    "the learning steps its furthest-behind run has left (from its checkpoint here, else from the start)"
    resumes: int
    "its runs with a checkpoint here"
    runs: int

    @property
    def seconds(self) -> float | None:
        if self.rate is None or not self.rate.seed_steps_per_s > 0:
            return None
        return sweep.cohort_seconds(self.rate, self.runs, self.steps_left)


@functools.lru_cache(maxsize=64)
def _stored_recipe(content: str) -> Recipe:
    """:func:`recipe_from_content`, once per content: a budget prices every claimable cohort before each
    claim, and a queue holds few recipe contents (a Recipe is frozen)."""
    return recipe_from_content(content)


def price_cohort(
    cohort: ClaimableCohort,
    rates: Mapping[sweep.CostKey | sweep.VariantCostKey, sweep.Rate],
    checkpoint_dir: Path,
) -> CohortPrice:
    """:class:`CohortPrice` of ``cohort`` (:meth:`Store.claimable_cohorts`): its rate in ``rates``
    (:func:`sweep.rate_for` of what ``queue --dry-run`` uses: :func:`sweep.measured_rates` of the
    database's finished cohorts, its variant's own where measured, else its algorithm's) for the steps its
    furthest-behind run has left (a run with a checkpoint on disk resumes from its stored progress, any
    other from the start)."""
    with_checkpoint = [checkpoint_path(checkpoint_dir, r.run_key).exists() for r in cohort.runs]
    try:
        recipe = _stored_recipe(cohort.recipe_content)
        rate = sweep.rate_for(rates, recipe, cohort.variant, cohort.env)
        whole = run_length(recipe.task(cohort.env)).expected_steps
    except (LqrreproError, KeyError, ValueError):
        return CohortPrice(None, 0, sum(with_checkpoint), len(cohort.runs))  # the learner says why
    steps = max(
        whole - (r.learning_steps if ck else 0) for r, ck in zip(cohort.runs, with_checkpoint, strict=True)
    )
    return CohortPrice(rate, max(steps, 0), sum(with_checkpoint), len(cohort.runs))


def budget_fit(
    cohorts: Sequence[ClaimableCohort],
    rates: Mapping[sweep.CostKey | sweep.VariantCostKey, sweep.Rate],
    seconds_left: float,
    checkpoint_dir: Path,
) -> tuple[list[str], list[OverBudget]]:
    """Which of ``cohorts`` (:meth:`Store.claimable_cohorts`) a worker with ``seconds_left`` may claim,
    each priced by :func:`price_cohort`. A cohort with no rate is claimed: the stop at the deadline
    checkpoints it anyway. -> (the cohort keys to claim from, the cohorts that do not fit)."""
    fit: list[str] = []
    over: list[OverBudget] = []
    for c in cohorts:
        price = price_cohort(c, rates, checkpoint_dir)
        seconds = price.seconds
        if seconds is None or seconds <= seconds_left:
            fit.append(c.cohort_key)
            continue
        assert price.rate is not None
        # How many of its runs would fit as a smaller cohort (a run's numbers do not depend on its
        # cohort). The rate per seed-step is taken as the whole cohort's: optimistic for fewer seeds,
        # which batch less; the stop at the deadline checkpoints whatever does not finish.
        fits = [
            k
            for k in range(1, len(c.runs))
            if sweep.cohort_seconds(price.rate, k, price.steps_left) <= seconds_left
        ]
        over.append(OverBudget(c, seconds, seconds_left, max(fits, default=0)))
    return fit, over


@dataclass(frozen=True)
class WorkPlan:
    """``work --dry-run``: the claims that would drain the queue, priced, on ``jobs`` workers."""

    cohorts: tuple[tuple[ClaimableCohort, CohortPrice], ...]
    "in the order the claims take them (:meth:`Store.claimable_cohorts` with ``every``)"
    seconds: float
    "wall seconds of ``work -j jobs`` for the priced cohorts"
    worker_seconds: float
    "their sum (what one worker alone would take)"

    @property
    def unpriced(self) -> int:
        return sum(1 for _, p in self.cohorts if p.seconds is None)


def plan_work(
    cohorts: Sequence[ClaimableCohort],
    rates: Mapping[sweep.CostKey | sweep.VariantCostKey, sweep.Rate],
    jobs: int,
    checkpoint_dir: Path,
) -> WorkPlan:
    """The wall time of ``work -j jobs`` for ``cohorts`` (every claim that drains the queue, in order):
    each priced by :func:`price_cohort`, handed in order to the first free worker (as
    :func:`sweep.wall_estimate` does for ``queue --dry-run``). A cohort with no rate is left out."""
    priced = tuple((c, price_cohort(c, rates, checkpoint_dir)) for c in cohorts)
    free = [0.0] * max(1, jobs)
    seconds = [p.seconds for _, p in priced if p.seconds is not None]
    for t in seconds:
        heapq.heapreplace(free, free[0] + t)  # the first worker to become free takes it
    return WorkPlan(priced, max(free), math.fsum(seconds))


def calibrate_cohorts(
    cohorts: Sequence[ClaimableCohort],
    rates: Mapping[sweep.CostKey | sweep.VariantCostKey, sweep.Rate],
    seconds: float,
    device: str,
    calibrated: dict[sweep.CostKey, sweep.Rate],
    on_calibrate: Callable[[ClaimableCohort], None],
) -> dict[sweep.CostKey, sweep.Rate]:
    """Rates for the cost keys of ``cohorts`` that ``rates`` and ``calibrated`` lack, each measured once
    (``queue --dry-run``'s calibration of the plain algorithm at the cohort's size, ``seconds`` long) and
    added to ``calibrated``, which is returned: on a fresh database, or one whose finished cohorts were
    imported or resumed (no whole-run rate), a budget would otherwise claim cohorts it cannot price."""
    from lqrrepro.learn.calibrate import calibrate

    for c in cohorts:
        try:
            recipe = recipe_from_content(c.recipe_content)
            key = sweep.cost_key(recipe, c.variant, c.env)
        except (LqrreproError, KeyError, ValueError):
            continue  # priced as unpriced by price_cohort
        if key in rates or key in calibrated:
            continue
        on_calibrate(c)
        try:
            measured = calibrate(recipe, key[0], c.env, len(c.runs), seconds, device)
        except ValueError:
            continue  # runs too short to calibrate on: cheap anyway, claimed unpriced
        calibrated[key] = sweep.Rate(measured, len(c.runs), sweep.CALIBRATION_SOURCE.format(seconds=seconds))
    return dict(calibrated)


# ------------------------------------------------------------------------------------------------
# The worker side
# ------------------------------------------------------------------------------------------------


class FencedSink:
    """The learner's :class:`~lqrrepro.learn.sink.Sink`, writing to the store under the claim's token.

    Writes of a run whose lease was lost are discarded by the store and reported once through
    ``on_lost``; the sink then drops that run's later writes without asking the database.
    """

    def __init__(
        self,
        store: Store,
        claim: Claim,
        on_lost: Callable[[set[int]], None],
        on_warning: Callable[[str], None] = lambda _: None,
    ) -> None:
        self.store = store
        self.token = claim.token
        self.run_of_seed = {r.seed: r.run_id for r in claim.runs}
        self.lost: set[int] = set()
        self._on_lost = on_lost
        self._on_warning = on_warning
        self._lock = threading.Lock()

    def _retry(self, write: Callable[[], Any]) -> Any:
        return retry_db(write, self._on_warning)

    def lose(self, run_ids: set[int]) -> None:
        """The leases of ``run_ids`` are lost (a write was refused, or the heartbeat no longer holds them):
        report each once through ``on_lost``, and write nothing more for them."""
        with self._lock:  # the heartbeat thread and the learner both call this: report each run once
            new = run_ids - self.lost
            self.lost |= new
        if new:
            self._on_lost(new)

    def write_records(self, records: Sequence[Any]) -> None:
        by_run: dict[int, list[Any]] = {}
        for r in records:
            run_id = self.run_of_seed[r.seed]
            if run_id not in self.lost:
                by_run.setdefault(run_id, []).append(r)
        if by_run:
            self.lose(self._retry(lambda: self.store.write_records(self.token, by_run)).rejected)

    def write_diagnostics(self, seed: int, diag: dict[str, Any]) -> None:
        run_id = self.run_of_seed[seed]
        if run_id not in self.lost and not self._retry(
            lambda: self.store.write_diagnostics(self.token, run_id, diag)
        ):
            self.lose({run_id})

    def write_trace(self, seed: int, test_index: int, trace: dict[str, list]) -> None:
        run_id = self.run_of_seed[seed]
        if run_id not in self.lost and not self._retry(
            lambda: self.store.write_trace(self.token, run_id, test_index, trace)
        ):
            self.lose({run_id})


class _Worker:
    def __init__(self, index: int, opts: WorkOptions, events: Connection, stop: Connection) -> None:
        self.index = index
        self.opts = opts
        self.events = events
        self.stop = stop
        self._send_lock = threading.Lock()  # the heartbeat thread emits too; a Connection is not thread-safe
        self.pid = os.getpid()
        self.parent = os.getppid()
        self.local_stop = threading.Event()
        self.host = platform.node()
        self.name = f"{self.host}:{self.pid}"
        self.reported_over: set[str] = set()
        self.calibrated: dict[sweep.CostKey, sweep.Rate] = {}

    def emit(self, kind: str, **data: Any) -> None:
        try:
            with self._send_lock:
                self.events.send(PoolEvent(self.index, self.pid, kind, data))
        except (OSError, ValueError):  # the parent is gone
            self.local_stop.set()

    def stopping(self) -> bool:
        if os.getppid() != self.parent:
            self.local_stop.set()
        if not self.local_stop.is_set():
            try:
                if self.stop.poll():  # the parent's stop byte, or its end closed (the parent is gone)
                    self.local_stop.set()
            except OSError:
                self.local_stop.set()
        return self.local_stop.is_set()

    def run(self) -> None:
        import torch

        torch.set_num_threads(1)
        self.store = self.db(lambda: Store.open(self.opts.url))
        self.prov = provenance.collect(self.opts.device)
        self.opts.checkpoint_dir.mkdir(parents=True, exist_ok=True)
        self.emit("started")
        try:
            while not self.stopping():
                keys: list[str] | None = None
                size = self.opts.cohort_size
                if self.opts.deadline is not None:
                    keys, over = self.db(self.budget)
                    self.report_over(over)
                    split = [o for o in over if o.seeds_that_fit > 0]
                    if over and not keys and split:  # none fits whole: fewer seeds of the first that can
                        keys, size = [split[0].cohort.cohort_key], split[0].seeds_that_fit
                    elif over and not keys:  # runs are claimable, none would finish in the time left
                        if not self.opts.forever:
                            break
                        self._sleep(self.opts.poll_s)
                        continue
                claim = self.db(
                    lambda keys=keys, size=size: self.store.claim(
                        worker=self.name,
                        host=self.host,
                        cohort_size=size,
                        lease_s=self.opts.lease_s,
                        provenance=self.prov,
                        cohort_keys=keys,
                        scope=self.opts.scope,
                    )
                )
                if claim is None:
                    claimable, running = self.db(lambda: self.store.work_left(self.opts.scope))
                    if claimable == 0 and running == 0 and not self.opts.forever:
                        break
                    self.emit("idle", claimable=claimable, running=running)
                    self._sleep(self.opts.poll_s)
                    continue
                self.run_claim(claim)
        finally:
            self.store.close()
            self.emit("exited")

    def budget(self) -> tuple[list[str], list[OverBudget]]:
        """:func:`budget_fit` of what is claimable now, at the rates measured on the database."""
        assert self.opts.deadline is not None
        rates = sweep.measured_rates(self.store.cohort_rates())
        cohorts = self.store.claimable_cohorts(self.opts.cohort_size, scope=self.opts.scope)
        if self.opts.calibrate_s > 0:
            rates = {**self.calibrations(cohorts, rates), **rates}
        left = self.opts.deadline - time.time()
        return budget_fit(cohorts, rates, left, self.opts.checkpoint_dir)

    def calibrations(
        self,
        cohorts: Sequence[ClaimableCohort],
        rates: Mapping[sweep.CostKey | sweep.VariantCostKey, sweep.Rate],
    ) -> dict[sweep.CostKey, sweep.Rate]:
        """:func:`calibrate_cohorts`, each cost key once per worker."""

        def say(c: ClaimableCohort) -> None:
            self.emit("calibrating", variant=c.variant, env=c.env, seconds=self.opts.calibrate_s)

        return calibrate_cohorts(
            cohorts, rates, self.opts.calibrate_s, self.opts.device, self.calibrated, say
        )

    def report_over(self, over: Sequence[OverBudget]) -> None:
        for o in over:
            if o.cohort.cohort_key not in self.reported_over:
                self.reported_over.add(o.cohort.cohort_key)
                c = o.cohort
                self.emit("over_budget", variant=c.variant, env=c.env, seeds=[r.seed for r in c.runs],
                          seconds=o.seconds, left_s=o.left_s, seeds_that_fit=o.seeds_that_fit)  # fmt: skip

    def db(self, call: Callable[[], Any]) -> Any:
        """``call`` (a store method) through the worker's bounded retry."""
        return retry_db(call, lambda msg: self.emit("warning", message=msg))

    def _sleep(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end and not self.stopping():
            time.sleep(0.1)

    def run_claim(self, claim: Claim) -> None:
        from lqrrepro.learn.cohort import train_cohort

        ids = [r.run_id for r in claim.runs]
        seeds = [r.seed for r in claim.runs]
        ckpt = self.opts.checkpoint_dir
        found = {r.run_id: checkpoint_path(ckpt, r.run_key).exists() for r in claim.runs}
        self.db(lambda: self.store.mark_resumed(claim.token, found))
        self.emit(
            "claimed",
            variant=claim.variant,
            env=claim.env,
            seeds=seeds,
            run_ids=ids,
            reclaimed=[r.run_id for r in claim.runs if r.reclaimed],
            checkpoints=[i for i, f in found.items() if f],
        )

        def on_lost(run_ids: set[int]) -> None:
            self.emit("lost", run_ids=sorted(run_ids))

        sink = FencedSink(self.store, claim, on_lost, lambda msg: self.emit("warning", message=msg))
        run_of_seed = sink.run_of_seed
        noted: set[tuple[int, str]] = set()

        def on_learner_warning(w: LearnerWarning) -> None:
            # A learner warning (a checkpoint that could not be read or written) is shown and recorded
            # once on the attempt of the run of its seed, or of every run of the cohort.
            msg = str(w)
            self.emit("warning", message=msg)
            targets = [run_of_seed[w.seed]] if w.seed in run_of_seed else ids
            targets = [i for i in targets if (i, msg) not in noted and i not in sink.lost]
            if targets:
                noted.update((i, msg) for i in targets)
                self.db(lambda: self.store.note_attempts(claim.token, targets, msg))

        beat_stop = threading.Event()

        def heartbeat() -> None:
            while not beat_stop.wait(self.opts.heartbeat_s):
                try:
                    held = self.store.heartbeat(claim.token, self.opts.lease_s)
                except StoreError as e:  # the database is briefly unreachable: keep trying
                    self.emit("warning", message=f"heartbeat failed: {e}")
                    continue
                sink.lose(set(ids) - held)

        beater = threading.Thread(target=heartbeat, name="heartbeat", daemon=True)
        beater.start()
        last_progress = [0.0]

        def on_progress(p: Any) -> None:
            now = time.monotonic()
            if now - last_progress[0] < 0.5:
                return
            last_progress[0] = now
            active = [i for i, f in enumerate(p.finished) if not f] or list(range(len(p.seeds)))
            lt = min((float(p.learning_time[i]) for i in active), default=0.0)
            steps = min((int(p.learning_steps[i]) for i in active), default=0)
            self.emit("progress", learning_time=lt, fraction=steps / max(int(p.run_steps), 1))

        def should_stop() -> bool:
            return self.stopping() or sink.lost >= set(ids)

        try:
            recipe = recipe_from_content(claim.recipe_content)
            result = train_cohort(
                recipe,
                claim.variant,
                claim.env,
                seeds,
                sink,
                checkpoint_dir=ckpt,
                device=self.opts.device,
                should_stop=should_stop,
                on_progress=on_progress,
                checkpoint_interval_s=recipe.protocol.checkpoint_interval_s,
                on_warning=on_learner_warning,
            )
        except StoreError as e:
            # The database stayed unavailable through the retries: not the runs' fault. Give them back
            # if it answers now (else their leases expire and another worker resumes them), and stop.
            beat_stop.set()
            held = [i for i in ids if i not in sink.lost]
            try:
                self.store.release(claim.token, held)
            except StoreError:
                pass
            raise WorkerStopped(f"stopped: {e}") from None
        except Exception as e:  # noqa: BLE001 - any failure of the learner fails these runs, not the worker
            beat_stop.set()
            held = [i for i in ids if i not in sink.lost]
            tb = traceback.format_exc()
            self.db(lambda: self.store.fail(claim.token, held, tb))
            self.emit("failed", run_ids=held, error=f"{type(e).__name__}: {e}".splitlines()[0])
            return
        finally:
            beat_stop.set()
            beater.join(timeout=5)

        resumed = {run_of_seed[s]: bool(v) for s, v in result.resumed.items()}
        self.db(lambda: self.store.mark_resumed(claim.token, resumed))
        finished = [run_of_seed[s] for s, f in result.finished.items() if f]
        unfinished = [run_of_seed[s] for s, f in result.finished.items() if not f]
        done = self.db(lambda: self.store.complete(claim.token, finished))
        released = self.db(lambda: self.store.release(claim.token, unfinished))
        if not self.opts.keep_checkpoints:
            keys = {r.run_id: r.run_key for r in claim.runs}
            for run_id in done.accepted:
                checkpoint_path(ckpt, keys[run_id]).unlink(missing_ok=True)
        self.emit(
            "finished",
            done=sorted(done.accepted),
            released=sorted(released.accepted),
            lost=sorted(done.rejected | released.rejected),
        )


def _worker_main(index: int, opts: WorkOptions, events: Connection, stop: Connection) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C reaches the whole group: the parent decides
    worker = _Worker(index, opts, events, stop)
    for signum in STOP_SIGNALS[1:]:  # SIGTERM, and a scheduler's warning may reach every process of the job
        signal.signal(signum, lambda *_: worker.local_stop.set())
    try:
        worker.run()
    except Exception as e:  # noqa: BLE001 - report, then exit nonzero
        why = (
            str(e)
            if isinstance(e, LqrreproError)
            else f"{type(e).__name__}: {e}"
            if str(e)
            else type(e).__name__
        )
        worker.emit("died", error=why.splitlines()[0])
        raise SystemExit(1) from None


# ------------------------------------------------------------------------------------------------
# The parent side
# ------------------------------------------------------------------------------------------------


def check_device(device: str) -> None:
    """Refuse a torch device this host cannot use, before any run is claimed (and failed) on it."""
    import torch

    try:
        dev = torch.device(device)
    except (RuntimeError, ValueError):
        raise WorkError(f"--device {device!r} is not a torch device; use cpu, cuda or cuda:N") from None
    if dev.type == "cuda":
        if not torch.cuda.is_available():
            raise WorkError(
                f"--device {device}: CUDA is not available on this host (torch {torch.__version__}); "
                "use --device cpu"
            )
        if dev.index is not None and dev.index >= torch.cuda.device_count():
            raise WorkError(f"--device {device}: this host has {torch.cuda.device_count()} CUDA devices")
    elif dev.type != "cpu":
        raise WorkError(f"--device {device}: only cpu and cuda devices are supported")


class Pool:
    """Start ``opts.jobs`` workers and relay their events until all have exited."""

    def __init__(self, opts: WorkOptions) -> None:
        check_device(opts.device)
        if opts.jobs < 1:
            raise WorkError(f"-j {opts.jobs}: need at least one worker")
        if opts.lease_s <= 0:
            raise WorkError(f"--lease {opts.lease_s:g}: a lease must last some seconds (default 60)")
        if opts.cohort_size < 1:
            raise WorkError(f"--cohort {opts.cohort_size}: need at least one run per cohort")
        if opts.calibrate_s < 0:
            raise WorkError(
                f"--calibrate-s {opts.calibrate_s:g}: give 0 (claim unpriced cohorts) or more seconds"
            )
        self.opts = opts
        # Refuse a bad database before any worker starts; only --forever may wait on an empty one.
        self.store = Store.open(opts.url, create=opts.forever)
        try:
            make_dir(opts.checkpoint_dir, f"--checkpoint-dir {opts.checkpoint_dir}")  # else every worker dies
        except LqrreproError:
            self.store.close()
            raise
        self.views = [WorkerView(i) for i in range(opts.jobs)]
        self._counts: dict[str, int] | None = None
        self._progress: SweepProgress | None = None
        self._progress_at = 0.0
        # the bar counts what the workers may take: a restricted scope's runs, else the whole queue
        self._shown = opts.scope.runs if opts.scope.restricts else None
        self.counts()  # a database that cannot be read fails here, before any worker starts
        self._signals = 0

    def counts(self) -> dict[str, int]:
        """Runs by state (of the scope's selection when it restricts the claims); while the database is
        unavailable, the last counts that could be read."""
        try:
            self._counts = self.store.counts(self._shown)
        except DatabaseUnavailable:
            if self._counts is None:
                raise
        return self._counts

    def progress(self, max_age_s: float = PROGRESS_EVERY_S) -> SweepProgress | None:
        """The queue's seed-step rate and ETA, as ``lqrrepro status`` computes them
        (:func:`~lqrrepro.store.progress.sweep_progress`), read at most every ``max_age_s`` or when the
        runs' counts (:meth:`counts`) changed; while the database is unavailable, the last that could be
        read (None before the first)."""
        now = time.monotonic()
        stale = self._progress is None or self._progress.counts != self._counts
        if stale or now - self._progress_at >= max_age_s:
            try:
                self._progress = sweep_progress(self.store, self._shown, max_failed=0)
                self._progress_at = now
            except DatabaseUnavailable:
                pass
        return self._progress

    def _update(self, ev: PoolEvent) -> None:
        v = self.views[ev.worker]
        v.pid = ev.pid
        d = ev.data
        if ev.kind == "claimed":
            v.state, v.variant, v.env, v.seeds = "training", d["variant"], d["env"], tuple(d["seeds"])
            v.learning_time, v.fraction = 0.0, 0.0
        elif ev.kind == "progress":
            v.learning_time, v.fraction = d["learning_time"], d["fraction"]
        elif ev.kind in ("finished", "failed"):
            v.state = "between cohorts"
        elif ev.kind == "idle":
            v.state, v.variant, v.env, v.seeds = "waiting", "", "", ()
        elif ev.kind in ("exited", "died"):
            v.state, v.variant, v.env, v.seeds = ev.kind, "", "", ()

    def run(self, on_event: Callable[[PoolEvent], None], on_tick: Callable[[], None]) -> None:
        # One pipe each way per worker, nothing shared: a worker SIGKILLed while it holds a lock shared by
        # all (a multiprocessing Queue's write lock, an Event's condition) would hang every other worker
        # at its next event or at exit. A dead worker's pipe only reads EOF.
        ctx = mp.get_context("spawn")
        events = [ctx.Pipe(duplex=False) for _ in range(self.opts.jobs)]  # (parent reads, worker writes)
        stops = [ctx.Pipe(duplex=False) for _ in range(self.opts.jobs)]  # (worker polls, parent writes)
        procs = [
            ctx.Process(
                target=_worker_main,
                args=(i, self.opts, events[i][1], stops[i][0]),
                name=f"lqrrepro-worker-{i}",
            )
            for i in range(self.opts.jobs)
        ]

        def stop_workers() -> None:
            for _, writer in stops:
                try:
                    writer.send_bytes(b"stop")
                except OSError:  # that worker is gone
                    pass

        def request_stop(why: dict[str, Any]) -> None:
            self._signals += 1
            stop_workers()
            on_event(PoolEvent(-1, os.getpid(), "stopping", {**why, "count": self._signals}))
            if self._signals >= 2:
                for p in procs:
                    if p.is_alive() and p.pid is not None:
                        os.kill(p.pid, signal.SIGKILL)

        def on_signal(signum: int, _frame: Any) -> None:
            request_stop({"signal": signum})

        old = {s: signal.signal(s, on_signal) for s in STOP_SIGNALS}
        reading: dict[Connection, int] = {}
        try:
            for i, (view, p) in enumerate(zip(self.views, procs, strict=True)):
                p.start()
                view.pid = p.pid or 0
                events[i][1].close()  # the worker holds the only write end: its death reads as EOF
                stops[i][0].close()
                reading[events[i][0]] = i
            reported: set[int] = set()
            next_tick = 0.0
            while reading or any(p.is_alive() for p in procs):
                for conn in wait_connections(list(reading), timeout=0.2) if reading else ():
                    try:
                        ev = conn.recv()
                    except (EOFError, OSError, pickle.UnpicklingError):  # exited, or killed mid-message
                        del reading[conn]
                        conn.close()
                        continue
                    if ev.worker >= 0:
                        self._update(ev)
                    on_event(ev)
                if not reading:
                    time.sleep(0.05)
                open_workers = set(reading.values())
                for i, p in enumerate(procs):
                    # its pipe drained first, so a worker's own "died" event comes before this one
                    if i in open_workers or p.is_alive() or i in reported or p.exitcode in (0, None):
                        continue
                    reported.add(i)
                    if self.views[i].state != "died":
                        self.views[i].state = "died"
                        on_event(PoolEvent(i, p.pid or 0, "died", {"exitcode": p.exitcode}))
                if self.opts.deadline is not None and not self._signals and time.time() >= self.opts.deadline:
                    request_stop({"deadline": True})  # the time is up: as a first Ctrl-C
                if time.monotonic() >= next_tick:
                    on_tick()
                    next_tick = time.monotonic() + 1.0
            on_tick()
        finally:
            for s, h in old.items():
                signal.signal(s, h)
            for p in procs:
                p.join(timeout=1)
            for conn in reading:
                conn.close()
            for _, writer in stops:
                writer.close()
            self.store.close()

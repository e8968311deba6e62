"""Sweep progress for people: one row per running cohort and a summary line, from what workers write.

Nothing here asks the workers anything: progress comes from the rows they already write.

* A **cohort** is the runs one worker claimed together (one lease token): one variant and task, some
  seeds, trained in lockstep.
* **Progress** of a run is its learning steps at its last test episode (``runs.learning_steps``, set by
  every fenced record write) out of the run length of its recipe (``learning_episodes`` x
  ``steps_per_episode``, or ``learning_steps``). A cohort shows its slowest seed, in learning time
  (steps x control step) and, for episode-counted tasks, in episodes.
* The **recent rate** of a run is the learning steps per second of training wall time between its
  test episodes within the last ``window_s`` of that wall time (``test_episodes.wall_time`` is the
  learner's own clock of the seed; the two latest tests when fewer fall inside the window). The seeds
  of a cohort step in lockstep, so the cohort's per-seed rate is the median over its seeds; its rate
  is that times its seeds, its ETA the slowest seed's steps left over the per-seed rate. Before a
  run's second test there is no rate.
* The **sweep** rate is the sum of the running cohorts' rates (seed-steps per second now); its ETA is the
  seed-steps left (queued runs' whole length, running runs' rest) over that rate, and no sooner than the
  slowest running cohort's ETA.
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from sqlalchemy import and_, func, select

from lqrrepro.recipe import RunLength, recipe_from_content, run_length
from lqrrepro.store.models import RunModel, RunState, TestEpisodeModel
from lqrrepro.store.store import FailedRun, RunFilter, Store

WINDOW_S = 300.0
"the recent-rate window: the last 5 minutes of training"
_TESTS_BACK = 50
"test episodes read per running run, at most (the rate needs the last few)"


@dataclass(frozen=True)
class RunProgress:
    run_id: int
    seed: int
    attempts: int
    learning_steps: int
    learning_episodes: int
    learning_time: float
    tests: int
    "test episodes written"
    rate: float | None
    "learning steps per second, recently"
    heartbeat_age_s: float | None
    lease_left_s: float | None


@dataclass(frozen=True)
class RunningCohort:
    recipe_name: str
    variant: str
    env: str
    seeds: tuple[int, ...]
    worker: str
    host: str
    length: RunLength
    runs: tuple[RunProgress, ...]
    started_s_ago: float | None
    "since the claim, on the database's clock"

    @property
    def slowest(self) -> RunProgress:
        return min(self.runs, key=lambda r: (r.learning_steps, r.run_id))

    @property
    def fraction(self) -> float:
        return min(self.slowest.learning_steps / max(self.length.expected_steps, 1), 1.0)

    @property
    def seed_rate(self) -> float | None:
        """Learning steps per second of one seed: the median over the seeds (they step in lockstep, so
        their rates differ only by when each was last tested)."""
        rates = sorted(r.rate for r in self.runs if r.rate is not None)
        if not rates:
            return None
        mid = len(rates) // 2
        return rates[mid] if len(rates) % 2 else (rates[mid - 1] + rates[mid]) / 2

    @property
    def rate(self) -> float | None:
        """Seed-steps per second of the cohort (None before any seed has a rate)."""
        per_seed = self.seed_rate
        return None if per_seed is None else per_seed * len(self.runs)

    @property
    def eta_s(self) -> float | None:
        """The slowest seed's steps left over the seeds' rate."""
        per_seed = self.seed_rate
        if not per_seed:
            return None
        return max(self.length.expected_steps - self.slowest.learning_steps, 0) / per_seed

    @property
    def steps_left(self) -> int:
        return sum(max(self.length.expected_steps - r.learning_steps, 0) for r in self.runs)


@dataclass(frozen=True)
class SweepProgress:
    where: str
    counts: dict[str, int]
    "runs by state"
    cohorts: list[RunningCohort]
    failed: list[FailedRun]
    queued_steps: int
    "seed-steps of the queued runs"
    window_s: float

    @property
    def rate(self) -> float | None:
        rates = [c.rate for c in self.cohorts if c.rate is not None]
        return sum(rates) if rates else None

    @property
    def steps_left(self) -> int:
        return self.queued_steps + sum(c.steps_left for c in self.cohorts)

    @property
    def eta_s(self) -> float | None:
        """Seed-steps left over the rate, and no sooner than the slowest running cohort ends."""
        rate = self.rate
        if not self.steps_left:
            return 0.0
        if not rate:
            return None
        cohorts = [c.eta_s for c in self.cohorts]
        return max([self.steps_left / rate] + [e for e in cohorts if e is not None])

    def to_dict(self) -> dict[str, Any]:
        """Plain data for ``--json``."""
        return {
            "database": self.where,
            "counts": self.counts,
            "seed_steps_per_s": self.rate,
            "window_s": self.window_s,
            "seed_steps_left": self.steps_left,
            "eta_s": self.eta_s,
            "cohorts": [
                {
                    "recipe": c.recipe_name,
                    "variant": c.variant,
                    "env": c.env,
                    "seeds": list(c.seeds),
                    "worker": c.worker,
                    "host": c.host,
                    "run_steps": c.length.expected_steps,
                    "run_episodes": c.length.episodes or None,  # None: the run is counted in steps
                    "run_time_s": c.length.learning_time,
                    "learning_steps": c.slowest.learning_steps,
                    "learning_episodes": c.slowest.learning_episodes,
                    "learning_time_s": c.slowest.learning_time,
                    "fraction": c.fraction,
                    "seed_steps_per_s": c.rate,
                    "eta_s": c.eta_s,
                    "started_s_ago": c.started_s_ago,
                    "runs": [r.__dict__ for r in c.runs],
                }
                for c in self.cohorts
            ],  # fmt: skip
            "failed": [f.__dict__ for f in self.failed],
        }


def recent_rate(tests: Sequence[tuple[int, float | None]], window_s: float = WINDOW_S) -> float | None:
    """Learning steps per wall second over the tests ``(learning_steps, wall_time)`` in test order that
    fall within the last ``window_s`` of wall time (at least the last two).

    >>> recent_rate([(100, 10.0), (200, 20.0), (400, 30.0)], window_s=15)
    15.0
    """
    pts = [(s, w) for s, w in tests if w is not None]
    if len(pts) < 2:
        return None
    last_steps, last_wall = pts[-1]
    inside = [p for p in pts if p[1] >= last_wall - window_s]
    first_steps, first_wall = inside[0] if len(inside) >= 2 else pts[-2]
    if last_wall <= first_wall or last_steps <= first_steps:
        return None
    return (last_steps - first_steps) / (last_wall - first_wall)


def sweep_progress(store: Store, flt: RunFilter | None = None, *, window_s: float = WINDOW_S,
                   max_failed: int = 50) -> SweepProgress:  # fmt: skip
    """The whole picture of the runs ``flt`` selects (default: every run)."""
    where = (flt or RunFilter()).clause()
    lengths: dict[tuple[str, str], RunLength] = {}
    with store.session(write=False) as s:
        now = float(s.execute(select(store._now())).scalar_one())
        counts = {st.value: 0 for st in RunState}
        for state, n in s.execute(select(RunModel.state, func.count()).where(where).group_by(RunModel.state)):
            counts[state.value] = int(n)
        # one stored recipe per cohort key that is queued or running: the run lengths
        live = and_(where, RunModel.state.in_([RunState.queued, RunState.running]))
        per_cohort = s.execute(
            select(RunModel.cohort_key, RunModel.env, RunModel.state, func.count(), func.min(RunModel.run_id))
            .where(live)
            .group_by(RunModel.cohort_key, RunModel.env, RunModel.state)
        ).all()
        first_ids = sorted({row[4] for row in per_cohort})
        contents = dict(
            s.execute(
                select(RunModel.run_id, RunModel.recipe_content).where(RunModel.run_id.in_(first_ids))
            ).all()
        )
        length_of_cohort: dict[str, RunLength] = {}
        queued_steps = 0
        for cohort_key, env, state, n, first in per_cohort:
            content = contents[first]
            key = (hashlib.sha256(content.encode()).hexdigest(), env)
            if key not in lengths:
                lengths[key] = run_length(recipe_from_content(content).task(env))
            length_of_cohort[cohort_key] = lengths[key]
            if state is RunState.queued:
                queued_steps += int(n) * lengths[key].expected_steps
        running = s.execute(
            select(
                RunModel.run_id, RunModel.run_key, RunModel.cohort_key, RunModel.recipe_name,
                RunModel.variant, RunModel.env, RunModel.seed, RunModel.attempts, RunModel.worker,
                RunModel.host, RunModel.lease_token, RunModel.learning_steps, RunModel.learning_episodes,
                RunModel.learning_time, RunModel.test_index, RunModel.heartbeat_at, RunModel.lease_expires,
                RunModel.started_at,
            )
            .where(where, RunModel.state == RunState.running)
            .order_by(RunModel.run_id)
        ).all()  # fmt: skip
        t = TestEpisodeModel
        tests: dict[int, list[tuple[int, float | None]]] = {}
        for run_id, steps, wall in s.execute(
            select(t.run_id, t.learning_steps, t.wall_time)
            .join(RunModel, RunModel.run_id == t.run_id)
            .where(where, RunModel.state == RunState.running,
                   t.test_index >= func.coalesce(RunModel.test_index, 0) - _TESTS_BACK)
            .order_by(t.run_id, t.test_index)
        ):  # fmt: skip
            tests.setdefault(run_id, []).append((int(steps), wall))
    failed = store.status(flt, max_failed=max_failed).failed
    groups: dict[str, list[Any]] = {}
    for r in running:
        groups.setdefault(r.lease_token or f"run {r.run_id}", []).append(r)
    cohorts = []
    for rows in groups.values():
        first = rows[0]
        cohorts.append(
            RunningCohort(
                recipe_name=first.recipe_name, variant=first.variant, env=first.env,
                seeds=tuple(sorted(r.seed for r in rows)), worker=first.worker or "?", host=first.host or "?",
                length=length_of_cohort[first.cohort_key],
                runs=tuple(
                    RunProgress(
                        run_id=r.run_id, seed=r.seed, attempts=r.attempts,
                        learning_steps=r.learning_steps or 0, learning_episodes=r.learning_episodes or 0,
                        learning_time=r.learning_time or 0.0,
                        tests=0 if r.test_index is None else r.test_index + 1,
                        rate=recent_rate(tests.get(r.run_id, []), window_s),
                        heartbeat_age_s=None if r.heartbeat_at is None else now - r.heartbeat_at,
                        lease_left_s=None if r.lease_expires is None else r.lease_expires - now,
                    )
                    for r in rows
                ),
                started_s_ago=None if first.started_at is None else now - first.started_at,
            )
        )  # fmt: skip
    cohorts.sort(key=lambda c: (c.variant, c.env, c.seeds))
    return SweepProgress(store.url, counts, cohorts, failed, queued_steps, window_s)

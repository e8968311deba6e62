"""Train S seeds of one (recipe, variant, task) in lockstep: the paper's protocol, resumable bit for bit.

The loop (one iteration = one control step of every unfinished seed), per seed:

1. at a learning-episode start: draw the start state from the seed's ``starts`` stream, reset OU noise;
2. act (epsilon-greedy over the candidate set, or mu(s) + OU noise), step the task, store the
   transition (the applied action; a timeout or the flyer's exit is *not* absorbing: it bootstraps);
3. if the seed's memory holds at least ``warmup_transitions``: ``updates_per_step`` minibatches of
   ``batch_size`` (GRL's replay loop; skipped warm-up updates are not caught up). The update mask is
   per seed: a seed that must not learn keeps every learner tensor bit-identical;
4. at an episode end (timeout or termination): after every ``test_interval``-th learning episode, a
   greedy test episode (:mod:`lqrrepro.learn.evaluate`), which is not learning time;
5. when the run length is reached (learning episodes or learning steps), a final test episode if the
   last test was not just run, then the seed is finished.

What the variant changes comes through the seam (:mod:`lqrrepro.learn.algorithm`): the algorithm's act
and update, and the embedding's hooks (what is stored, who learns, a refit at an episode start).

Randomness: every seed has its own streams (``init``, ``starts``, ``explore``, ``ou``, ``replay``) derived
from ``(variant, env, seed)`` alone, so a run's results do not depend on its cohort.

Checkpoints (:mod:`lqrrepro.learn.checkpoint`): one file per run, written at step boundaries after an
episode end once ``checkpoint_interval_s`` has passed, when ``should_stop()`` becomes true, and when the
run finishes.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

import numpy as np
import torch
from torch import Tensor

from lqrrepro.envs import Task, make_task
from lqrrepro.errors import LqrreproError
from lqrrepro.learn.algorithm import Algorithm, CohortState, StepData, new_cohort_state
from lqrrepro.learn.build import build_algorithm
from lqrrepro.learn.checkpoint import CohortCheckpoints
from lqrrepro.learn.evaluate import TestEpisode, run_test_episodes
from lqrrepro.learn.sink import Sink, TestRecord
from lqrrepro.learn.variants import parse_variant
from lqrrepro.recipe import Recipe, ReplayConfig, RunLength, run_length
from lqrrepro.records import LearnerWarning

__all__ = ["CohortProgress", "CohortResult", "flush_denormals", "train_cohort"]


@dataclass
class CohortResult:
    finished: dict[int, bool]
    "seed -> reached its run length"
    resumed: dict[int, bool]
    "seed -> continued from a checkpoint"
    warnings: list[str] = field(default_factory=list)
    """checkpoints that could not be used (the run restarted from scratch) or written, and why: the text
    of each LearnerWarning ``on_warning`` received"""
    last_return: dict[int, float] = field(default_factory=dict)
    "seed -> return of its latest test episode (nan if none)"


class CohortProgress(NamedTuple):
    seeds: list[int]
    learning_steps: np.ndarray
    "(S,) int64"
    run_steps: int
    "expected learning steps of a run (episodes x steps per episode for episode-limited runs)"
    learning_time: np.ndarray
    "(S,) seconds"
    last_return: np.ndarray
    "(S,) latest test return per seed (nan if none yet)"
    finished: np.ndarray


@contextmanager
def flush_denormals() -> Iterator[None]:
    """Denormals flushed to zero, as TF1's CPU executor did: tiny Adam moments otherwise cost 10x time.

    The flag is process-wide CPU state, so it is switched back off for the caller afterwards. Used as a
    decorator, it covers a whole call (network init and resume included)."""
    torch.set_flush_denormal(True)
    try:
        yield
    finally:
        torch.set_flush_denormal(False)


@flush_denormals()
def train_cohort(
    recipe: Recipe,
    variant: str,
    env: str,
    seeds: Sequence[int],
    sink: Sink,
    *,
    checkpoint_dir: str | Path | None = None,
    device: str = "cpu",
    should_stop: Callable[[], bool] | None = None,
    on_progress: Callable[[CohortProgress], None] | None = None,
    checkpoint_interval_s: float | None = None,
    on_warning: Callable[[LearnerWarning], None] | None = None,
    clock: Callable[[], float] = time.monotonic,
) -> CohortResult:
    """Train ``seeds`` of (recipe, variant, env) in lockstep; see the module docstring.

    Resumes each seed from ``checkpoint_dir/<run_key>.pt`` if present (a corrupt or incompatible file
    is reported through ``on_warning`` and in ``CohortResult.warnings``, and that run starts over).
    Returns when every seed has finished or ``should_stop()`` became true (after checkpointing).
    """
    v = parse_variant(variant)
    variant = v.name
    if not seeds or len(set(seeds)) != len(seeds):
        raise LqrreproError(f"seeds must be distinct and at least one; found {list(seeds)}")
    task = make_task(recipe, env)
    shared = recipe.protocol
    interval_s = shared.checkpoint_interval_s if checkpoint_interval_s is None else checkpoint_interval_s
    length = run_length(task.config)
    if not (length.episodes or length.steps):
        raise LqrreproError(f"{env}.protocol: set learning_episodes or learning_steps (both are 0)")
    algo, hooks = build_algorithm(recipe, v, task, device)
    state = new_cohort_state(algo, task, recipe, variant, env, seeds, device)
    checkpoints = CohortCheckpoints(
        checkpoint_dir, [recipe.run_key(variant, env, s) for s in seeds], variant, env
    )
    warnings: list[str] = []

    def warn(w: LearnerWarning) -> None:
        warnings.append(str(w))
        if on_warning is not None:
            on_warning(w)

    def fresh(s: int) -> CohortState:
        return new_cohort_state(algo, task, recipe, variant, env, [seeds[s]], device)

    resumed = checkpoints.resume(state, task, recipe.replay.capacity, device, fresh, warn)
    last_return = np.array([np.nan if lt is None else lt["return"] for lt in state.last_trace])

    def progress() -> None:
        if on_progress is not None:
            on_progress(CohortProgress(list(seeds), state.learning_steps.copy(), length.expected_steps,
                                       state.learning_steps * task.control_step, last_return.copy(),
                                       state.finished.copy()))  # fmt: skip

    last_save = clock()
    stopwatch = _Stopwatch(clock)
    progress()
    while True:
        active = ~state.finished
        if not active.any():
            break
        if should_stop is not None and should_stop():
            checkpoints.save(state, active, warn)
            break

        # learning-episode starts, each seed on its own (start state, OU reset, the -LD refit)
        starting = active & (state.ep_step == 0)
        if starting.any():
            _draw_starts(state, task, starting)
            hooks.on_episode_start(state, starting)  # -LD: refit and re-solve the LQR

        # act (the variant's behaviour) and step the task
        obs = task.observe(state.env_state)  # (S, n)
        feat = _features(task, obs, device)  # (S, f)
        action, choice = algo.act(state, obs, feat, active)  # (S, m), (S,)
        result = task.step(state.env_state, action)
        next_obs = task.observe(result.next_state)
        next_feat = _features(task, next_obs, device)
        state.env_state = np.where(active[:, None], result.next_state, state.env_state)
        np.add(state.ep_return, result.reward, out=state.ep_return, where=active)  # in place, no new array
        state.ep_step += active
        state.learning_steps += active
        # a timeout or the flyer's exit ends the episode but is not absorbing: the target bootstraps
        terminated = np.asarray(result.terminated, dtype=bool)
        ended = active & (terminated | (state.ep_step >= task.steps_per_episode))

        # store (the embedding decides what), then who learns
        step = StepData(active, obs, feat, action, choice, result.reward, next_obs, next_feat, ended)
        add, rows = hooks.store(state, step)
        if task.exit_absorbing:  # flyer.exit_absorbing: a transition that leaves the area has no bootstrap
            rows["absorbing"] = rows["absorbing"] | torch.as_tensor(terminated)
        state.replay.add(torch.as_tensor(add, device=device), rows)
        learn = hooks.learn_mask(state, obs, active) & (state.replay.count.cpu().numpy() >= algo.warmup)

        # train: the minibatch updates of every learning seed past its warm-up
        if learn.any():
            _train(algo, state, learn, recipe.replay, device)

        # episode ends, test episodes, run ends, checkpoints and progress
        if ended.any():
            _log_learning_returns(state, ended)
        state.learning_episodes += ended
        state.ep_step[ended] = 0
        due, done = _due_and_done(state, active, ended, length, shared.test_interval)
        stopwatch.charge(state.wall_time, active)
        if due.any():
            idx = np.flatnonzero(due)
            policy = algo.test_nets(state.learner, torch.as_tensor(idx, device=device))
            episodes = run_test_episodes(algo, task, policy, device, len(idx))
            stopwatch.charge(state.wall_time, idx)  # test episodes are wall time, not learning time
            sink.write_records(_record_tests(state, idx, episodes, task, shared.trace_every, sink))
            last_return[idx] = [ep["return"] for ep in episodes]
        if done.any():
            state.finished |= done
            _finish(state, done, sink)
            checkpoints.save(state, done, warn)
        if ended.any():
            if clock() - last_save >= interval_s:
                checkpoints.save(state, ~state.finished, warn)
                last_save = clock()
            progress()
        elif int(state.learning_steps.max()) % 50 == 0:
            progress()

    progress()
    return CohortResult(
        finished={seed: bool(state.finished[s]) for s, seed in enumerate(seeds)},
        resumed={seed: resumed[s] for s, seed in enumerate(seeds)},
        warnings=warnings,
        last_return={seed: float(last_return[s]) for s, seed in enumerate(seeds)},
    )


class _Stopwatch:
    """Charges the wall time since its last reading to the seeds that spent it."""

    def __init__(self, clock: Callable[[], float]) -> None:
        self.clock = clock
        self.tick = clock()

    def charge(self, wall_time: np.ndarray, seeds: np.ndarray) -> None:
        """``wall_time[seeds] +=`` the seconds since the last reading (``seeds``: a mask or indices)."""
        now = self.clock()
        wall_time[seeds] += now - self.tick
        self.tick = now


def _features(task: Task, obs: np.ndarray, device: str) -> Tensor:
    """The network inputs of observations (S, n), as float32 on ``device``."""
    return torch.as_tensor(task.features(obs), dtype=torch.float32, device=device)


def _draw_starts(state: CohortState, task: Task, starting: np.ndarray) -> None:
    """A learning episode starts: its start state from the seed's ``starts`` stream, OU noise at 0."""
    idx = np.flatnonzero(starting)
    state.env_state[idx] = task.learning_start([state.rngs["starts"][s] for s in idx])
    state.ou_noise[idx] = 0.0


def _train(algo: Algorithm, state: CohortState, learn: np.ndarray, config: ReplayConfig, device: str) -> None:
    """``config.updates_per_step`` minibatches of ``config.batch_size`` for the seeds in ``learn`` (GRL's
    replay loop).

    The indices of all minibatches are drawn first, from each learning seed's ``replay`` stream; a seed
    outside ``learn`` draws nothing and its learner tensors stay bit-identical."""
    index = state.replay.sample_indices(
        state.rngs["replay"], learn, (config.updates_per_step, config.batch_size)
    )
    mask = torch.as_tensor(learn, device=device)
    for u in range(config.updates_per_step):
        algo.update(state.learner, state.replay.gather(index[:, u]), mask)


def _due_and_done(
    state: CohortState, active: np.ndarray, ended: np.ndarray, length: RunLength, test_interval: int
) -> tuple[np.ndarray, np.ndarray]:
    """-> (seeds due a test episode now, seeds whose run ends now), both (S,) bool.

    A test follows every ``test_interval``-th learning episode; a run ends at its length (learning
    episodes, or learning steps, cutting the episode in progress) with a final test unless one was just
    run at this learning step."""
    due = ended & (state.learning_episodes % test_interval == 0)
    if length.episodes:
        done = ended & (state.learning_episodes >= length.episodes)
    else:
        done = active & (state.learning_steps >= length.steps)
    due |= done & (state.tested_at != state.learning_steps)
    return due, done


def _record_tests(
    state: CohortState, idx: np.ndarray, episodes: list[TestEpisode], task: Task, trace_every: int, sink: Sink
) -> list[TestRecord]:
    """Count the test episodes of the seeds ``idx`` and turn them into records; every ``trace_every``-th
    trace goes to the sink now, and the latest one is kept until the run ends."""
    records = []
    for s, ep in zip(idx, episodes, strict=True):
        test_index = int(state.tests_done[s])
        records.append(TestRecord(
            seed=state.seeds[s], test_index=test_index, learning_episodes=int(state.learning_episodes[s]),
            learning_steps=int(state.learning_steps[s]),
            learning_time=float(state.learning_steps[s] * task.control_step), return_=ep["return"],
            steps=ep["steps"], jerk=ep["jerk"], wall_time=float(state.wall_time[s]),
        ))  # fmt: skip
        state.tests_done[s] += 1
        state.tested_at[s] = state.learning_steps[s]
        write_now = (test_index + 1) % trace_every == 0
        if write_now:
            sink.write_trace(state.seeds[s], test_index, ep["trace"])
        state.last_trace[s] = {"test_index": test_index, "written": write_now, "return": ep["return"],
                               "trace": ep["trace"]}  # fmt: skip
    return records


LEARNING_RETURN_DIGITS = 6
"significant digits a learning episode's return keeps in the run's diagnostics (they are analysis only)"


def _log_learning_returns(state: CohortState, ended: np.ndarray) -> None:
    """Append each ended learning episode's return and length (steps) to its run's
    ``diagnostics["learning_returns"]`` and ``["learning_episode_steps"]`` (one entry per learning
    episode, in order; None where a resume from a checkpoint that did not keep them lost them) and start
    the next episode's sum. Nothing the learner computes reads them."""
    for s in np.flatnonzero(ended):
        diag = state.diagnostics[s]
        returns, steps = (
            diag.setdefault("learning_returns", []),
            diag.setdefault("learning_episode_steps", []),
        )
        before = int(state.learning_episodes[s])
        returns.extend([None] * (before - len(returns)))
        steps.extend([None] * (before - len(steps)))
        r = float(state.ep_return[s])
        returns.append(None if r != r else float(f"{r:.{LEARNING_RETURN_DIGITS}g}"))
        steps.append(int(state.ep_step[s]))
    state.ep_return[ended] = 0.0


def _finish(state: CohortState, done: np.ndarray, sink: Sink) -> None:
    """A finished run keeps its last trace (if not written yet) and its diagnostics."""
    for s in np.flatnonzero(done):
        lt = state.last_trace[s]
        if lt is not None and not lt["written"]:
            sink.write_trace(state.seeds[s], lt["test_index"], lt["trace"])
            lt["written"] = True
        sink.write_diagnostics(state.seeds[s], state.diagnostics[s])

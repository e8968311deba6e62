"""One episode of a policy on a task, for every seed at once: the one test-episode runner.

The known-model rollouts (:mod:`lqrrepro.control.rollout`: the zero action, the LQR) and the learner's
greedy test episodes (:mod:`lqrrepro.learn.evaluate`) both run their policy through :func:`run_episode`.
A rollout is a loop of ``task.step`` over a batch of seeds, with the integer timeout
``task.steps_per_episode`` and the task's own (non-absorbing) termination. The reward each step
contributes is whatever ``task.step`` returns (the next state for the pendulum and cart-pole, the state
before the step for the flyer: GRL c883b9e6 ``base/src/environments/pendulum.cpp``, ``cart_pole.cpp``
and ``RegulatorTask::evaluate`` in ``base/include/grl/environment.h``).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from lqrrepro.envs.base import Task
from lqrrepro.errors import LqrreproError

Policy = Callable[[np.ndarray], np.ndarray]
"policy(obs (S, n)) -> action (S, m)"


class Episode(NamedTuple):
    """One episode of a batch of S systems."""

    return_: np.ndarray
    "(S,) undiscounted sum of rewards up to and including the last step, added in time order"
    steps: np.ndarray
    "(S,) int, steps taken (the timeout, or fewer after a termination)"
    obs: np.ndarray
    "(S, T+1, n) observation before each step, and the last one; frozen after the end"
    actions: np.ndarray
    "(S, T, m) action the policy chose (before any clipping by the task); 0 after the end"
    rewards: np.ndarray
    "(S, T) reward of each step; 0 after the end"
    terminated: np.ndarray
    "(S,) bool, the episode ended by the task's termination (not the timeout)"


def run_episode(task: Task, policy: Policy, start_state: np.ndarray, steps: int | None = None) -> Episode:
    """Run one episode of ``policy`` from ``start_state`` (S, ns) on every seed at once.

    Each seed runs until ``task.steps_per_episode`` steps (integer timeout; ``steps`` for another
    horizon, as the critic probes' long closed loops) or until ``task.step``
    reports ``terminated`` (the step that terminates counts, reward included); finished seeds are frozen.
    ``policy`` is called on every seed's observation at every step (a finished seed's is its last).

    Parameters
    ----------
    task : lqrrepro.envs Task
    policy : callable
        ``policy(obs (S, n)) -> action (S, m)``.
    start_state : (S, ns) array_like

    Returns
    -------
    Episode
    """
    state = np.array(start_state, dtype=float)
    if state.ndim != 2 or state.shape[1] != task.state_dim:
        raise LqrreproError(f"start state: expected (S, {task.state_dim}), found {state.shape}")
    S, T = state.shape[0], int(task.steps_per_episode if steps is None else steps)
    obs_trace = np.zeros((S, T + 1, task.obs_dim))
    actions = np.zeros((S, T, task.action_dim))
    rewards = np.zeros((S, T))
    return_ = np.zeros(S)
    taken = np.zeros(S, dtype=int)  # each seed's steps until its termination or the horizon
    active = np.ones(S, dtype=bool)
    obs = task.observe(state)
    obs_trace[:, 0] = obs
    for t in range(T):
        action = np.asarray(policy(obs), dtype=float).reshape(S, task.action_dim)
        result = task.step(state, action)
        actions[active, t] = action[active]
        rewards[active, t] = result.reward[active]
        # step by step, in time order (not numpy's pairwise sum): the learner's test returns are these bits
        return_ += np.where(active, result.reward, 0.0)
        taken[active] += 1
        state = np.where(active[:, None], result.next_state, state)
        obs = task.observe(state)
        obs_trace[:, t + 1] = obs
        active = active & ~np.asarray(result.terminated, dtype=bool)
        if not active.any():
            obs_trace[:, t + 2 :] = obs[:, None, :]
            break
    return Episode(
        return_=return_, steps=taken, obs=obs_trace, actions=actions, rewards=rewards, terminated=~active
    )

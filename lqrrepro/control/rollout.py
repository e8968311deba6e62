"""Fixed-controller episodes: the zero action or the known-model LQR, from a task's start.

Pure functions: a rollout is a loop of ``task.step`` over a batch of seeds, with the integer timeout
``task.steps_per_episode`` and the task's own (non-absorbing) termination. The reward each step
contributes is whatever ``task.step`` returns (the next state for the pendulum and cart-pole, the state
before the step for the flyer: GRL c883b9e6 ``base/src/environments/pendulum.cpp``, ``cart_pole.cpp``
and ``RegulatorTask::evaluate`` in ``base/include/grl/environment.h``).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np

from lqrrepro.control.lqr import LqrController, known_model_lqr, lqr_action
from lqrrepro.errors import LqrreproError
from lqrrepro.recipe import Recipe

CONTROLLERS = ("zero", "lqr")

Policy = Callable[[np.ndarray], np.ndarray]
"policy(obs (S, n)) -> action (S, m)"


class Episode(NamedTuple):
    """One episode of a batch of S systems."""

    return_: np.ndarray
    "(S,) undiscounted sum of rewards up to and including the last step"
    steps: np.ndarray
    "(S,) int, steps taken (the timeout, or fewer after a termination)"
    obs: np.ndarray
    "(S, T+1, n) observation before each step, and the last one; frozen after the end"
    actions: np.ndarray
    "(S, T, m) action the policy chose (before any clipping by the task); 0 after the end"
    rewards: np.ndarray
    "(S, T) reward of each step; 0 after the end"


class Rollout(NamedTuple):
    """A single test episode of a named controller."""

    env: str
    controller: str
    return_: float
    steps: int
    lqr: LqrController | None
    "the known-model LQR (controller 'lqr'), else None"
    episode: Episode


def run_episode(task: Any, policy: Policy, start_state: np.ndarray) -> Episode:
    """Run one episode of ``policy`` from ``start_state`` (S, ns) on every seed at once.

    Each seed runs until ``task.steps_per_episode`` steps (integer timeout) or until ``task.step``
    reports ``terminated`` (the step that terminates counts, reward included); finished seeds are frozen.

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
    S, T = state.shape[0], int(task.steps_per_episode)
    obs_trace = np.zeros((S, T + 1, task.obs_dim))
    actions = np.zeros((S, T, task.action_dim))
    rewards = np.zeros((S, T))
    steps = np.zeros(S, dtype=int)
    active = np.ones(S, dtype=bool)
    obs = task.observe(state)
    obs_trace[:, 0] = obs
    for t in range(T):
        action = np.asarray(policy(obs), dtype=float).reshape(S, task.action_dim)
        result = task.step(state, action)
        actions[active, t] = action[active]
        rewards[active, t] = result.reward[active]
        steps[active] += 1
        state = np.where(active[:, None], result.next_state, state)
        obs = task.observe(state)
        obs_trace[:, t + 1] = obs
        active = active & ~np.asarray(result.terminated, dtype=bool)
        if not active.any():
            obs_trace[:, t + 2 :] = obs[:, None, :]
            break
    return Episode(return_=rewards.sum(axis=1), steps=steps, obs=obs_trace, actions=actions, rewards=rewards)


def zero_policy(task: Any) -> Policy:
    """The do-nothing policy: action 0 (for the flyer, thrust 0.5 N per side)."""
    m = task.action_dim
    return lambda obs: np.zeros((np.shape(obs)[0], m))


def lqr_policy(task: Any, lqr: LqrController) -> Policy:
    """GRL's state-feedback policy: ``clip(u_ff + K (goal_obs - obs))``, no angle wrapping."""
    return lambda obs: lqr_action(lqr.K, lqr.u_ff, task.goal_obs, obs, task.action_low, task.action_high)


def run_test_episode(recipe: Recipe, env: str, controller: str) -> Rollout:
    """One test episode of ``controller`` ('zero' or 'lqr') on task ``env``, from its test start.

    Raises
    ------
    LqrreproError
        For an unknown environment or controller.
    """
    from lqrrepro.envs import make_task  # the envs import the recipe; keep control importable alone
    from lqrrepro.envs.registry import require_env

    require_env(recipe, env)
    if controller not in CONTROLLERS:
        raise LqrreproError(f"unknown controller {controller!r}; valid: {', '.join(CONTROLLERS)}")

    task = make_task(recipe, env)
    lqr = known_model_lqr(task) if controller == "lqr" else None
    policy = lqr_policy(task, lqr) if lqr is not None else zero_policy(task)
    episode = run_episode(task, policy, task.test_start(1))
    return Rollout(
        env=env,
        controller=controller,
        return_=float(episode.return_[0]),
        steps=int(episode.steps[0]),
        lqr=lqr,
        episode=episode,
    )

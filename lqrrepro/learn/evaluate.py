"""Greedy test episodes: the paper's measure of a policy (one per ``test_interval`` learning episodes).

A test episode starts from the task's test start, runs the algorithm's greedy policy on *copies* of the
networks (``Algorithm.test_nets``) for at most ``steps_per_episode`` control steps or until termination,
draws no learner randomness and touches no learner state, so it is not learning time.
"""

from __future__ import annotations

from typing import TypedDict

import numpy as np
import torch

from lqrrepro.envs import Task
from lqrrepro.learn.algorithm import Algorithm, TestPolicy


class Trace(TypedDict):
    """The trajectory of one test episode: obs (T+1 rows, the final one included), actions, rewards (T)."""

    obs: list[list[float]]
    action: list[list[float]]
    reward: list[float]


TestEpisode = TypedDict("TestEpisode", {"return": float, "steps": int, "jerk": float, "trace": Trace})
"""One seed's test episode: ``return`` (undiscounted, unscaled sum of rewards), ``steps`` (control steps),
``jerk`` (sum over t >= 1 of |u_t - u_{t-1}| x control step) and the ``trace``."""


def run_test_episodes(
    algo: Algorithm, task: Task, policy: TestPolicy, device: str, n_seeds: int | None = None
) -> list[TestEpisode]:
    """Greedy episodes from the test start for the ``policy.size`` (or ``n_seeds``) seeds of ``policy``."""
    x = task.test_start(n_seeds if n_seeds is not None else policy.size)  # (S', ns)
    S = x.shape[0]
    alive = np.ones(S, dtype=bool)
    ret = np.zeros(S)
    jerk = np.zeros(S)
    steps = np.zeros(S, dtype=np.int64)
    prev = None
    traces: list[Trace] = [{"obs": [], "action": [], "reward": []} for _ in range(S)]
    for t in range(task.steps_per_episode):
        obs = task.observe(x)  # (S', n)
        feat = torch.as_tensor(task.features(obs), dtype=torch.float32, device=device)
        action = algo.greedy(policy, obs, feat)  # (S', m)
        result = task.step(x, action)
        for s in np.flatnonzero(alive):
            traces[s]["obs"].append(obs[s].tolist())
            traces[s]["action"].append(action[s].tolist())
            traces[s]["reward"].append(float(result.reward[s]))
        ret += np.where(alive, result.reward, 0.0)
        if prev is not None:
            jerk += np.where(alive, np.linalg.norm(action - prev, axis=1) * task.control_step, 0.0)
        steps += alive
        prev = action
        x = np.where(alive[:, None], result.next_state, x)
        alive &= ~np.asarray(result.terminated, dtype=bool)
        if t == task.steps_per_episode - 1 or not alive.any():
            final = task.observe(x)
            for s in range(S):
                traces[s]["obs"].append(final[s].tolist())
            break
    return [
        {"return": float(ret[s]), "steps": int(steps[s]), "jerk": float(jerk[s]), "trace": traces[s]}
        for s in range(S)
    ]

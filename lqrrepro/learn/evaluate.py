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
from lqrrepro.envs.episode import run_episode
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
    """Greedy episodes from the test start for the ``policy.size`` (or ``n_seeds``) seeds of ``policy``
    (:func:`lqrrepro.envs.episode.run_episode`, the known-model rollouts' runner too)."""

    def greedy(obs: np.ndarray) -> np.ndarray:
        feat = torch.as_tensor(task.features(obs), dtype=torch.float32, device=device)
        return algo.greedy(policy, obs, feat)  # (S', m)

    ep = run_episode(task, greedy, task.test_start(n_seeds if n_seeds is not None else policy.size))
    # jerk: added step by step in time order, each seed while it runs
    jerk = np.zeros(len(ep.steps))
    for t in range(1, int(ep.steps.max())):
        change = np.linalg.norm(ep.actions[:, t] - ep.actions[:, t - 1], axis=1) * task.control_step
        jerk += np.where(t < ep.steps, change, 0.0)
    out: list[TestEpisode] = []
    for s, n in enumerate(ep.steps.tolist()):
        trace: Trace = {
            "obs": ep.obs[s, : n + 1].tolist(), "action": ep.actions[s, :n].tolist(),
            "reward": ep.rewards[s, :n].tolist(),
        }  # fmt: skip
        out.append({"return": float(ep.return_[s]), "steps": n, "jerk": float(jerk[s]), "trace": trace})
    return out

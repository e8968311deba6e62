"""What DQN and DDPG share: the bootstrapped TD target and the choice among candidate actions by value.

Both algorithms (and so every embedding) regress on the same target,

    y = reward_scale * r + gamma**tau * q_next      (no gamma term if the transition is absorbing)

where ``q_next`` is the algorithm's own max at s' (:func:`lqrrepro.learn.dqn.td_target`,
:func:`lqrrepro.learn.ddpg.ddpg_target`); both choose among candidate actions epsilon-greedily by Q
(DQN among its options, DDPG-LQR-IA between mu(s) and LQR(s)) and then apply the chosen row.
The flyer probe (:mod:`lqrrepro.analysis.probe`) recomputes the learner's targets with :func:`bootstrapped`.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from torch import Tensor


def bootstrapped(
    reward: Tensor, n_steps: Tensor, absorbing: Tensor, q_next: Tensor, gamma: float, reward_scale: float
) -> Tensor:
    """``scale r + gamma**tau q_next``, no gamma term where absorbing. All (S, B) -> (S, B).

    ``n_steps`` is tau, the control steps a transition lasted (an sMDP capture transition lasts several).
    """
    discount = torch.pow(gamma, n_steps.to(torch.float32))  # (S, B)
    bootstrap = torch.where(absorbing, 0.0, discount * q_next)
    return reward_scale * reward + bootstrap


def epsilon_greedy(
    q: np.ndarray, rngs: Sequence[np.random.Generator], epsilon: float, active: np.ndarray
) -> np.ndarray:
    """(S,) chosen option per seed from q (S, k): w.p. epsilon uniform over all k, else argmax, ties random.

    Seeds with ``active`` false choose 0 and draw nothing from their generator.
    """
    S, k = q.shape
    choice = np.zeros(S, dtype=np.int64)
    for s in range(S):
        if not active[s]:
            continue
        rng = rngs[s]
        if rng.random() < epsilon:
            choice[s] = rng.integers(k)
        else:
            best = np.flatnonzero(q[s] == q[s].max())
            choice[s] = best[0] if best.size == 1 else best[rng.integers(best.size)]
    return choice


def pick(cand: Tensor, choice: np.ndarray) -> np.ndarray:
    """cand (S, k, m), choice (S,) -> the chosen rows (S, m) f64."""
    rows = torch.arange(len(choice), device=cand.device)
    return cand[rows, torch.as_tensor(choice, device=cand.device)].cpu().numpy().astype(np.float64)

"""DQN as GRL ran it at paper time: Q(s, a) with the normalised action as an input and one output.

(grl-facts 3.1, decisions.md "Learning protocol".) Per seed, one minibatch update is

    y      = reward_scale * r + gamma**tau * max_{a' in D(s')} Q_target(s', a')   (no gamma term if absorbing)
    loss   = mean_b (Q(s_b, a_b) - y_b)**2                                       (MSE over the minibatch)
    theta <- Adam(theta, d loss / d theta), lr 1e-3
    every ``target_interval`` updates of that seed: Q_target <- Q                 (hard copy)

``D(s')`` is a *function of the state* (``candidates``), so an embedding can add LQR(s') to the discrete
set and have it recomputed at every minibatch. No double DQN. The network's action input is
``encode(action)``: by default GRL's unsigned normaliser ``(a - low) / (high - low)``.

Behaviour: epsilon-greedy over all options (the greedy one included), ties broken uniformly at random,
each seed from its own generator.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from lqrrepro.learn.nets import (
    Net,
    Params,
    clone,
    gradient_buffer,
    init_q_net,
    mlp_backward,
    mlp_forward,
    q_values,
)
from lqrrepro.learn.optim import AdamState, adam_init, adam_step
from lqrrepro.learn.replay import Transitions

Candidates = Callable[[Tensor], Tensor]
"candidates(obs (S, B, n) f64) -> (S, B, k, m) f64: the actions to max over / choose among at each state"
Encode = Callable[[Tensor], Tensor]
"encode(action (..., m)) -> (..., a_in): the network's action input"


def unsigned_encoder(low: Sequence[float], high: Sequence[float], device: str = "cpu") -> Encode:
    """GRL's DQN action normaliser, ``(a - low) / (high - low)`` in [0, 1]."""
    lo = torch.tensor(np.array(low), dtype=torch.float64, device=device)
    span = torch.tensor(np.array(high) - np.array(low), dtype=torch.float64, device=device)
    return lambda a: ((a.to(torch.float64) - lo) / span).to(torch.float32)


def discrete_candidates(actions: np.ndarray, device: str = "cpu") -> Candidates:
    """The same discrete set ``actions`` (k, m) at every state."""
    table = torch.tensor(np.array(actions), dtype=torch.float64, device=device)  # (k, m)

    def candidates(obs: Tensor) -> Tensor:
        S, B = obs.shape[:2]
        return table.expand(S, B, *table.shape)  # (S, B, k, m)

    return candidates


@dataclass
class DqnLearner:
    """The learner state of a DQN cohort."""

    q_net: Params
    q_target: Params
    adam: AdamState
    updates: Tensor
    "(S,) int64 minibatch updates done per seed (drives the target schedule)"


def dqn_init(
    input_dim: int, hidden: Sequence[int], generators: Sequence[torch.Generator], device: str
) -> DqnLearner:
    q_net = init_q_net(input_dim, hidden, generators, device)
    for p in q_net.values():
        p.requires_grad_(True)
    return DqnLearner(
        q_net=q_net,
        q_target=clone(q_net),
        adam=adam_init(q_net),
        updates=torch.zeros(len(generators), dtype=torch.int64, device=device),
    )


def td_target(
    q_target: Params,
    batch: Transitions,
    next_action_in: Tensor,
    gamma: float,
    reward_scale: float,
) -> Tensor:
    """y = scale r + gamma**tau max_k Q_target(s', a'_k), no gamma term if absorbing. -> (S, B).

    next_action_in: (S, B, k, a_in) the encoded candidate set at s'.
    """
    with torch.no_grad():
        q_next = q_values(q_target, batch.next_feat, next_action_in).max(dim=-1).values  # (S, B)
        return bootstrapped(batch, q_next, gamma, reward_scale)


def bootstrapped(batch: Transitions, q_next: Tensor, gamma: float, reward_scale: float) -> Tensor:
    """``scale r + gamma**tau q_next``, no gamma term where absorbing (DQN's and DDPG's target). -> (S, B)."""
    discount = torch.pow(gamma, batch.n_steps.to(torch.float32))  # (S, B)
    bootstrap = torch.where(batch.absorbing, torch.zeros_like(q_next), discount * q_next)
    return reward_scale * batch.reward + bootstrap


def q_loss(q_net: Params, batch: Transitions, action_in: Tensor, y: Tensor) -> Tensor:
    """Per-seed MSE, mean over the minibatch. action_in (S, B, a_in) -> (S,)."""
    q = q_values(q_net, batch.feat, action_in.unsqueeze(2)).squeeze(-1)  # (S, B)
    return ((q - y) ** 2).mean(dim=1)


def dqn_update(
    learner: DqnLearner,
    batch: Transitions,
    mask: Tensor,
    *,
    candidates: Candidates,
    encode: Encode,
    gamma: float,
    reward_scale: float,
    learning_rate: float,
    target_interval: int,
    betas: tuple[float, float] = (0.9, 0.999),
    eps: float = 1e-8,
) -> Tensor:
    """One minibatch update of every seed with ``mask`` (S,) true; the others stay bit-identical.

    Returns the per-seed loss (S,) before the step.
    """
    # ALGO LOGIC: the target, with D(s') recomputed now (an embedding's LQR(s') uses current gains)
    next_action_in = encode(candidates(batch.next_obs))  # (S, B, k, a_in)
    y = td_target(learner.q_target, batch, next_action_in, gamma, reward_scale)  # (S, B)

    # ALGO LOGIC: regression of Q(s, a) on y, one Adam step per seed (d loss / d theta by the written-out
    # backward of q_loss, autograd's formulas: d loss / d q = (1 / B) (2 (q - y)))
    with torch.no_grad():
        x = torch.cat([batch.feat, encode(batch.action)], dim=-1)  # (S, B, in), q_values with k = 1
        q, inputs = mlp_forward(learner.q_net, x)  # (S, B, 1)
        diff = q.squeeze(-1) - y  # (S, B)
        loss = (diff**2).mean(dim=1)  # (S,)
        grad_q = torch.ones((), dtype=diff.dtype, device=diff.device) / diff.shape[1] * (2.0 * diff)
        grads = gradient_buffer(learner.q_net)
        mlp_backward(learner.q_net, inputs, q, grad_q.unsqueeze(-1), grads)
    adam_step(learner.q_net, grads, learner.adam, mask, learning_rate, *betas, eps)

    # ALGO LOGIC: hard target copy every target_interval updates of that seed
    learner.updates += mask.to(torch.int64)
    copy = mask & (learner.updates % target_interval == 0)  # (S,)
    if bool(copy.any()):
        with torch.no_grad():
            if isinstance(learner.q_net, Net) and isinstance(learner.q_target, Net):
                index = torch.nonzero(copy, as_tuple=True)[0]
                learner.q_target.flat[index] = learner.q_net.flat[index]
            else:
                for k, p in learner.q_net.items():
                    keep = copy.view((-1,) + (1,) * (p.dim() - 1))
                    learner.q_target[k].copy_(torch.where(keep, p, learner.q_target[k]))
    return loss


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


def greedy_q(q_net: Params, feat: Tensor, action_in: Tensor) -> Tensor:
    """Q at each candidate for one state per seed. feat (S, f), action_in (S, k, a_in) -> (S, k)."""
    with torch.no_grad():
        return q_values(q_net, feat.unsqueeze(1), action_in.unsqueeze(1)).squeeze(1)

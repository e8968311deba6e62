"""DQN as GRL ran it at paper time: Q(s, a) with the normalised action as an input and one output.

(GRL ``predictor/critic/q``, ``base/src/predictors/advantage.cpp`` class ``QPredictor`` at commit
c883b9e6; the hyper-parameters are docs/fidelity.md's "Learning" rows.) Per seed, one minibatch update is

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
from typing import TYPE_CHECKING, Protocol

import numpy as np
import torch
from torch import Tensor

from lqrrepro.learn.algorithm import Algorithm, CohortState, TestPolicy
from lqrrepro.learn.nets import (
    Net,
    Params,
    clone,
    gradient_buffer,
    init_q_net,
    mlp_backward,
    mlp_forward,
    q_values,
    select,
)
from lqrrepro.learn.optim import AdamState, adam_init, adam_step
from lqrrepro.learn.replay import Transitions

if TYPE_CHECKING:
    from lqrrepro.envs import Task
    from lqrrepro.recipe import Recipe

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
    input_dim: int,
    hidden: Sequence[int],
    generators: Sequence[torch.Generator],
    device: str,
    precision: str = "fp32",
) -> DqnLearner:
    """The Q network and its target (an exact copy), Adam state, counters; ``precision`` is what the
    networks' matrix products compute in (``network.matmul_precision``)."""
    q_net = init_q_net(input_dim, hidden, generators, device, precision)
    for p in q_net.values():
        p.requires_grad_(True)
    return DqnLearner(
        q_net=q_net,
        q_target=clone(q_net),
        adam=adam_init(q_net),
        updates=torch.zeros(len(generators), dtype=torch.int64, device=device),
    )


# ------------------------------------------------------------------------------------------------
# ALGO LOGIC: act (behaviour and the test policy's Q)
# ------------------------------------------------------------------------------------------------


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


# ------------------------------------------------------------------------------------------------
# ALGO LOGIC: train (the target, the loss, one update)
# ------------------------------------------------------------------------------------------------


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
    bootstrap = torch.where(batch.absorbing, 0.0, discount * q_next)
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


# ------------------------------------------------------------------------------------------------
# The candidate set: the one thing an LQR embedding changes in DQN
# ------------------------------------------------------------------------------------------------


class Options(Protocol):
    """The options DQN chooses among and maxes over. Plain DQN: the discrete set (:class:`DiscreteOptions`);
    the abstract and integrated LQR actions add one option (``lqrrepro.learn.embed``)."""

    width: int
    "columns of one candidate (m, or m + 1 with the abstract action's id)"
    encode: Encode
    "candidate (..., width) -> the network's action input"

    def behaviour(
        self, learner: DqnLearner, obs: np.ndarray, rngs: Sequence[np.random.Generator], active: np.ndarray
    ) -> Tensor:
        """(S, k, width) the options at one obs per seed (may draw random LQR actions for ``active``)."""
        ...

    def applied(
        self, learner: DqnLearner, cand: Tensor, choice: np.ndarray, obs: np.ndarray,
        rngs: Sequence[np.random.Generator], active: np.ndarray,
    ) -> np.ndarray:  # fmt: skip
        """(S, m) f64 the action executed for the chosen options."""
        ...

    def test(self, policy: TestPolicy, obs: np.ndarray) -> Tensor:
        """(S', k, width) the options of a test episode."""
        ...

    def test_applied(
        self, policy: TestPolicy, cand: Tensor, choice: np.ndarray, obs: np.ndarray
    ) -> np.ndarray:
        """(S', m) f64 the action a test episode executes."""
        ...

    def target(self, learner: DqnLearner) -> Candidates:
        """D(s') of the target's max, recomputed at every minibatch."""
        ...

    def stored(self, batch: Transitions) -> Tensor:
        """(S, B, width) the option each stored transition took, in candidate form."""
        ...


def pick(cand: Tensor, choice: np.ndarray) -> np.ndarray:
    """cand (S, k, m), choice (S,) -> the chosen rows (S, m) f64."""
    rows = torch.arange(len(choice), device=cand.device)
    return cand[rows, torch.as_tensor(choice, device=cand.device)].cpu().numpy().astype(np.float64)


class DiscreteOptions:
    """The task's discrete action set at every state; the network sees GRL's unsigned normaliser."""

    def __init__(self, actions: np.ndarray, low: np.ndarray, high: np.ndarray, device: str) -> None:
        self.width = actions.shape[1]
        self.encode = unsigned_encoder(low, high, device)
        self._candidates = discrete_candidates(actions, device)
        self._device = device

    def behaviour(
        self, learner: DqnLearner, obs: np.ndarray, rngs: Sequence[np.random.Generator], active: np.ndarray
    ) -> Tensor:
        return self.test(TestPolicy({}), obs)

    def applied(
        self, learner: DqnLearner, cand: Tensor, choice: np.ndarray, obs: np.ndarray,
        rngs: Sequence[np.random.Generator], active: np.ndarray,
    ) -> np.ndarray:  # fmt: skip
        return pick(cand, choice)

    def test(self, policy: TestPolicy, obs: np.ndarray) -> Tensor:
        return self._candidates(torch.as_tensor(obs, device=self._device).unsqueeze(1)).squeeze(1)

    def test_applied(
        self, policy: TestPolicy, cand: Tensor, choice: np.ndarray, obs: np.ndarray
    ) -> np.ndarray:
        return pick(cand, choice)

    def target(self, learner: DqnLearner) -> Candidates:
        return self._candidates

    def stored(self, batch: Transitions) -> Tensor:
        return batch.action


# ------------------------------------------------------------------------------------------------
# DQN as the cohort loop runs it
# ------------------------------------------------------------------------------------------------


def make_algorithm(
    recipe: Recipe, task: Task, options: Options | None = None, device: str = "cpu"
) -> Algorithm:
    """DQN on ``task`` with the recipe's ``dqn``, ``adam`` and network settings, over ``options`` (default:
    the task's discrete set): init, behaviour, test policy and update."""
    cfg, adam, proto = recipe.dqn, recipe.adam, task.config.protocol
    low, high = np.asarray(task.action_low), np.asarray(task.action_high)
    if options is None:
        options = DiscreteOptions(np.asarray(task.discrete_actions), low, high, device)
    betas = (adam.beta1, adam.beta2)

    def init(generators: Sequence[torch.Generator]) -> DqnLearner:
        return dqn_init(
            task.feature_dim + options.width, recipe.network.hidden, generators, device,
            recipe.network.matmul_precision,
        )  # fmt: skip

    # ALGO LOGIC: epsilon-greedy over every option, each seed from its own stream
    def act(state: CohortState, obs: np.ndarray, feat: Tensor, active: np.ndarray):
        learner, explore = state.learner, state.rngs["explore"]
        cand = options.behaviour(learner, obs, explore, active)  # (S, k, width)
        q = greedy_q(learner.q_net, feat, options.encode(cand)).cpu().numpy()  # (S, k)
        choice = epsilon_greedy(q, explore, cfg.epsilon, active)
        return options.applied(learner, cand, choice, obs, explore, active), choice

    def greedy(policy: TestPolicy, obs: np.ndarray, feat: Tensor) -> np.ndarray:
        cand = options.test(policy, obs)  # (S', k, width)
        q = greedy_q(policy.nets["q_net"], feat, options.encode(cand))  # (S', k)
        best = torch.argmax(q, dim=1).cpu().numpy()  # the first maximum: no random tie-break in tests
        return options.test_applied(policy, cand, best, obs)

    def test_nets(learner: DqnLearner, idx: Tensor) -> TestPolicy:
        return TestPolicy({"q_net": select(learner.q_net, idx)})

    def update(learner: DqnLearner, batch: Transitions, mask: Tensor) -> Tensor:
        return dqn_update(
            learner, batch._replace(action=options.stored(batch)), mask, candidates=options.target(learner),
            encode=options.encode, gamma=proto.gamma, reward_scale=proto.reward_scale,
            learning_rate=cfg.learning_rate, target_interval=cfg.target_interval, betas=betas, eps=adam.eps,
        )  # fmt: skip

    return Algorithm(init, act, greedy, test_nets, update, cfg.warmup_transitions)

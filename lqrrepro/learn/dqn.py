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
from typing import TYPE_CHECKING, Literal, NamedTuple, Protocol, overload

import numpy as np
import torch
from torch import Tensor

from lqrrepro.learn.algorithm import CohortState, TestPolicy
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
from lqrrepro.learn.value import bootstrapped, epsilon_greedy, pick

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

    q_net: Net
    q_target: Net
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
# Acting: Q at every candidate (behaviour is value.epsilon_greedy over them; a test takes the first max)
# ------------------------------------------------------------------------------------------------


def greedy_q(q_net: Params, feat: Tensor, action_in: Tensor) -> Tensor:
    """Q at each candidate for one state per seed. feat (S, f), action_in (S, k, a_in) -> (S, k)."""
    with torch.no_grad():
        return q_values(q_net, feat.unsqueeze(1), action_in.unsqueeze(1)).squeeze(1)


# ------------------------------------------------------------------------------------------------
# Learning: the target, the loss and its gradient, one update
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
        return bootstrapped(batch.reward, batch.n_steps, batch.absorbing, q_next, gamma, reward_scale)


class QLoss(NamedTuple):
    """A minibatch's loss and what its written-out backward reads (the tensors autograd would keep)."""

    loss: Tensor
    "(S,) per-seed MSE"
    q: Tensor
    "(S, B, 1) Q(s_b, a_b)"
    inputs: list[Tensor]
    "each layer's input (:func:`~lqrrepro.learn.nets.mlp_forward`)"
    diff: Tensor
    "(S, B) q - y"


@overload
def q_loss(q_net: Params, batch: Transitions, action_in: Tensor, y: Tensor) -> Tensor: ...
@overload
def q_loss(
    q_net: Params, batch: Transitions, action_in: Tensor, y: Tensor, *, keep: Literal[True]
) -> QLoss: ...
def q_loss(
    q_net: Params, batch: Transitions, action_in: Tensor, y: Tensor, *, keep: bool = False
) -> Tensor | QLoss:
    """Per-seed MSE ``mean_b (Q(s_b, a_b) - y_b)**2`` (S,); action_in (S, B, a_in), y (S, B).

    ``keep``: return the :class:`QLoss` (the loss and the forward's tensors) for :func:`q_loss_backward`;
    this is how :func:`dqn_update` computes its loss.
    """
    x = torch.cat([batch.feat, action_in], dim=-1)  # (S, B, in): q_values' input with k = 1
    q, inputs = mlp_forward(q_net, x)  # (S, B, 1)
    diff = q.squeeze(-1) - y  # (S, B)
    loss = (diff**2).mean(dim=1)  # (S,)
    return QLoss(loss, q, inputs, diff) if keep else loss


def q_loss_backward(q_net: Params, fwd: QLoss) -> Params:
    """d loss / d theta of :func:`q_loss`, into ``q_net``'s gradient buffer: autograd's formulas written
    out, d loss / d q = (1 / B) (2 (q - y)), then :func:`~lqrrepro.learn.nets.mlp_backward`."""
    diff = fwd.diff
    grad_q = torch.ones((), dtype=diff.dtype, device=diff.device) / diff.shape[1] * (2.0 * diff)
    grads = gradient_buffer(q_net)
    mlp_backward(q_net, fwd.inputs, fwd.q, grad_q.unsqueeze(-1), grads)
    return grads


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
    # the target, with D(s') recomputed now (an embedding's LQR(s') uses the current gains)
    next_action_in = encode(candidates(batch.next_obs))  # (S, B, k, a_in)
    y = td_target(learner.q_target, batch, next_action_in, gamma, reward_scale)  # (S, B)

    # regression of Q(s, a) on y: the loss, its gradient, one Adam step per seed
    with torch.no_grad():
        fwd = q_loss(learner.q_net, batch, encode(batch.action), y, keep=True)
        grads = q_loss_backward(learner.q_net, fwd)
    adam_step(learner.q_net, grads, learner.adam, mask, learning_rate, *betas, eps)

    # hard target copy every target_interval updates of that seed
    learner.updates += mask.to(torch.int64)
    copy = mask & (learner.updates % target_interval == 0)  # (S,)
    if bool(copy.any()):
        with torch.no_grad():
            index = torch.nonzero(copy, as_tuple=True)[0]
            learner.q_target.flat[index] = learner.q_net.flat[index]
    return fwd.loss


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


class Dqn:
    """DQN on ``task`` with the recipe's ``dqn``, ``adam`` and network settings, over ``options`` (default:
    the task's discrete set): an :class:`~lqrrepro.learn.algorithm.Algorithm`."""

    def __init__(
        self, recipe: Recipe, task: Task, options: Options | None = None, device: str = "cpu"
    ) -> None:
        self.cfg, self.adam, self.protocol = recipe.dqn, recipe.adam, task.config.protocol
        self.network, self.task, self.device = recipe.network, task, device
        if options is None:
            low, high = np.asarray(task.action_low), np.asarray(task.action_high)
            options = DiscreteOptions(np.asarray(task.discrete_actions), low, high, device)
        self.options = options
        self.warmup = self.cfg.warmup_transitions

    def init(self, generators: Sequence[torch.Generator]) -> DqnLearner:
        return dqn_init(
            self.task.feature_dim + self.options.width, self.network.hidden, generators, self.device,
            self.network.matmul_precision,
        )  # fmt: skip

    def act(
        self, state: CohortState, obs: np.ndarray, feat: Tensor, active: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Epsilon-greedy over every option, each seed from its own ``explore`` stream."""
        learner, explore, options = state.learner, state.rngs["explore"], self.options
        cand = options.behaviour(learner, obs, explore, active)  # (S, k, width)
        q = greedy_q(learner.q_net, feat, options.encode(cand)).cpu().numpy()  # (S, k)
        choice = epsilon_greedy(q, explore, self.cfg.epsilon, active)
        return options.applied(learner, cand, choice, obs, explore, active), choice

    def greedy(self, policy: TestPolicy, obs: np.ndarray, feat: Tensor) -> np.ndarray:
        cand = self.options.test(policy, obs)  # (S', k, width)
        q = greedy_q(policy.nets["q_net"], feat, self.options.encode(cand))  # (S', k)
        best = torch.argmax(q, dim=1).cpu().numpy()  # the first maximum: no random tie-break in tests
        return self.options.test_applied(policy, cand, best, obs)

    def test_nets(self, learner: DqnLearner, idx: Tensor) -> TestPolicy:
        return TestPolicy({"q_net": select(learner.q_net, idx)})

    def update(self, learner: DqnLearner, batch: Transitions, mask: Tensor) -> Tensor:
        cfg, adam, options = self.cfg, self.adam, self.options
        return dqn_update(
            learner, batch._replace(action=options.stored(batch)), mask, candidates=options.target(learner),
            encode=options.encode, gamma=self.protocol.gamma, reward_scale=self.protocol.reward_scale,
            learning_rate=cfg.learning_rate, target_interval=cfg.target_interval,
            betas=(adam.beta1, adam.beta2), eps=adam.eps,
        )  # fmt: skip

"""DDPG as GRL's ``predictor/ddpg`` (``addons/tensorflow/src/ddpg.cpp`` at commit c883b9e6).

Per seed, one minibatch update is

    y       = reward_scale * r + gamma**tau * max(Q'(s', mu'(s')), max_{a in D(s')} Q'(s', a))
              (no gamma term if absorbing; D is empty for plain DDPG, LQR(s') for DDPG-LQR-IA)
    critic <- Adam(critic, d/d theta_Q  mean_b (Q(s_b, a_b) - y_b)**2), lr 1e-3
    actor  <- Adam(actor,  d/d theta_mu -sum_b Q(s_b, mu(s_b))), lr 1e-4      (summed, not averaged)
    every ``target_interval`` minibatches of that seed: theta' <- tau theta + (1 - tau) theta'

The critic step comes first and the actor step uses the updated critic, as GRL's two SessionRuns. The
critic sees the action normalised to [-1, 1] (``a / action_max``); the actor's tanh output is already in
those units. Behaviour: ``clip(renormalise(mu(s)) + n)`` with Ornstein-Uhlenbeck noise
``n <- (1 - theta) n + N(0, sigma)``, reset to 0 at every episode start.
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
    critic,
    critic_backward,
    critic_forward,
    gradient_buffer,
    init_actor,
    init_critic,
    mlp,
    mlp_backward,
    mlp_forward,
    select,
)
from lqrrepro.learn.optim import AdamState, adam_init, adam_step
from lqrrepro.learn.replay import Transitions
from lqrrepro.learn.value import bootstrapped, epsilon_greedy, pick

if TYPE_CHECKING:
    from lqrrepro.envs import Task
    from lqrrepro.recipe import Recipe
TARGET_INITS = ("grl", "copy")
"how DDPG's target networks start: GRL's blended own init, or an exact copy"

ExtraCandidates = Callable[[Tensor], Tensor]
"extra(next_obs (S, B, n)) -> (S, B, k, m): extra actions (action units) maxed into the target"


def signed_encoder(high: Sequence[float], device: str = "cpu") -> Callable[[Tensor], Tensor]:
    """GRL's critic action normaliser for a symmetric range, ``a / action_max`` in [-1, 1]."""
    hi = torch.tensor(np.array(high), dtype=torch.float64, device=device)
    return lambda a: (a.to(torch.float64) / hi).to(torch.float32)


@dataclass
class DdpgLearner:
    """The learner state of a DDPG cohort."""

    actor: Net
    actor_target: Net
    critic: Net
    critic_target: Net
    actor_adam: AdamState
    critic_adam: AdamState
    updates: Tensor
    "(S,) int64 minibatches done per seed (drives the soft target schedule)"


def ddpg_init(
    feature_dim: int,
    action_dim: int,
    hidden: Sequence[int],
    generators: Sequence[torch.Generator],
    device: str,
    *,
    target_init: str = "copy",
    tau: float = 1.0,
    precision: str = "fp32",
) -> DdpgLearner:
    """Actor first, then critic, then (``target_init="grl"``) each target's own init, per seed.

    ``"copy"``: the targets start as exact copies of the online networks. ``"grl"``: GRL at paper time
    builds each target as a network with its own random (Glorot) initialisation, and its first
    ``synchronize()`` at reset blends it once, ``theta' = tau theta + (1 - tau) theta'_init`` (GRL
    ``base/include/grl/representation.h`` ``synchronize``, which ignores its force flag since 997b0d3c).
    The extra draws come after the online networks' from the same init generator, so the online networks
    are the same in both modes. ``precision``: what the networks' matrix products compute in
    (``network.matmul_precision``; weights, gradients and Adam state are fp32 either way).
    """
    if target_init not in TARGET_INITS:
        raise ValueError(f"unknown target_init {target_init!r}; valid: {', '.join(TARGET_INITS)}")
    actor = init_actor(feature_dim, action_dim, hidden, generators, device, precision)
    crit = init_critic(feature_dim, action_dim, hidden, generators, device, precision)
    for p in [*actor.values(), *crit.values()]:
        p.requires_grad_(True)
    if target_init == "grl":
        actor_target = _blend(actor, init_actor(feature_dim, action_dim, hidden, generators, device), tau)
        critic_target = _blend(crit, init_critic(feature_dim, action_dim, hidden, generators, device), tau)
    else:
        actor_target, critic_target = clone(actor), clone(crit)
    return DdpgLearner(
        actor=actor,
        actor_target=actor_target,
        critic=crit,
        critic_target=critic_target,
        actor_adam=adam_init(actor),
        critic_adam=adam_init(crit),
        updates=torch.zeros(len(generators), dtype=torch.int64, device=device),
    )


def _blend(net: Net, target: Net, tau: float) -> Net:
    """theta' <- tau theta + (1 - tau) theta', the soft update's arithmetic, as a new target."""
    with torch.no_grad():  # the same arithmetic on the whole buffer
        return Net.from_flat(tau * net.flat + (1.0 - tau) * target.flat, net.layout, net.precision)


# ------------------------------------------------------------------------------------------------
# Learning: the target, the two losses and their gradients, one update
# ------------------------------------------------------------------------------------------------


def ddpg_target(
    actor_target: Params,
    critic_target: Params,
    batch: Transitions,
    gamma: float,
    reward_scale: float,
    extra_action_in: Tensor | None = None,
) -> Tensor:
    """y = scale r + gamma**tau max(Q'(s', mu'(s')), Q'(s', extra)). -> (S, B).

    extra_action_in: (S, B, k, m) normalised extra candidates at s', or None.
    """
    with torch.no_grad():
        q_next = critic(
            critic_target, batch.next_feat, mlp(actor_target, batch.next_feat, out="tanh")
        )  # (S, B)
        if extra_action_in is not None:
            S, B, k, m = extra_action_in.shape
            feat = (
                batch.next_feat.unsqueeze(2).expand(S, B, k, batch.next_feat.shape[-1]).reshape(S, B * k, -1)
            )
            q_extra = critic(critic_target, feat, extra_action_in.reshape(S, B * k, m)).reshape(S, B, k)
            q_next = torch.maximum(q_next, q_extra.max(dim=-1).values)
        return bootstrapped(batch.reward, batch.n_steps, batch.absorbing, q_next, gamma, reward_scale)


class CriticLoss(NamedTuple):
    """The critic's minibatch loss and what its written-out backward reads."""

    loss: Tensor
    "(S,) per-seed MSE"
    inputs: list[Tensor]
    "the critic's layer inputs (:func:`~lqrrepro.learn.nets.critic_forward`)"
    diff: Tensor
    "(S, B) Q(s_b, a_b) - y_b"


@overload
def critic_loss(crit: Params, batch: Transitions, action_in: Tensor, y: Tensor) -> Tensor: ...
@overload
def critic_loss(
    crit: Params, batch: Transitions, action_in: Tensor, y: Tensor, *, keep: Literal[True]
) -> CriticLoss: ...
def critic_loss(
    crit: Params, batch: Transitions, action_in: Tensor, y: Tensor, *, keep: bool = False
) -> Tensor | CriticLoss:
    """Per-seed MSE (S,), mean over the minibatch; action_in (S, B, m) normalised.

    ``keep``: return the :class:`CriticLoss` for :func:`critic_loss_backward` (as :func:`ddpg_update` does).
    """
    q, inputs = critic_forward(crit, batch.feat, action_in)  # (S, B)
    diff = q - y
    loss = (diff**2).mean(dim=1)  # (S,)
    return CriticLoss(loss, inputs, diff) if keep else loss


def critic_loss_backward(crit: Params, fwd: CriticLoss) -> Params:
    """d loss / d theta_Q of :func:`critic_loss` into the critic's gradient buffer: autograd's formulas
    written out, d loss / d q = (1 / B) (2 (q - y)), then :func:`~lqrrepro.learn.nets.critic_backward`."""
    diff = fwd.diff
    grad_q = torch.ones((), dtype=diff.dtype, device=diff.device) / diff.shape[1] * (2.0 * diff)
    grads = gradient_buffer(crit)
    critic_backward(crit, fwd.inputs, grad_q, grads)
    return grads


class ActorLoss(NamedTuple):
    """The actor's minibatch loss and what its written-out backward reads."""

    loss: Tensor
    "(S,) -sum_b Q(s_b, mu(s_b))"
    mu: Tensor
    "(S, B, m) mu(s_b), tanh output"
    actor_inputs: list[Tensor]
    "the actor's layer inputs"
    q_mu: Tensor
    "(S, B) Q(s_b, mu(s_b))"
    critic_inputs: list[Tensor]
    "the critic's layer inputs at (s_b, mu(s_b))"


@overload
def actor_loss(actor: Params, crit: Params, batch: Transitions) -> Tensor: ...
@overload
def actor_loss(actor: Params, crit: Params, batch: Transitions, *, keep: Literal[True]) -> ActorLoss: ...
def actor_loss(actor: Params, crit: Params, batch: Transitions, *, keep: bool = False) -> Tensor | ActorLoss:
    """Per-seed -sum_b Q(s_b, mu(s_b)) (S,): its gradient is GRL's batch-summed actor gradient.

    ``keep``: return the :class:`ActorLoss` for :func:`actor_loss_backward` (as :func:`ddpg_update` does).
    """
    mu, actor_inputs = mlp_forward(actor, batch.feat, out="tanh")  # (S, B, m)
    q_mu, critic_inputs = critic_forward(crit, batch.feat, mu)  # (S, B)
    loss = -q_mu.sum(dim=1)  # (S,)
    return ActorLoss(loss, mu, actor_inputs, q_mu, critic_inputs) if keep else loss


def actor_loss_backward(actor: Params, crit: Params, fwd: ActorLoss) -> Params:
    """d loss / d theta_mu of :func:`actor_loss` into the actor's gradient buffer: d loss / d Q(s, mu(s))
    = -1, back through the critic's action input (no critic gradients) into the actor."""
    grad_mu = critic_backward(
        crit, fwd.critic_inputs, torch.full_like(fwd.q_mu, -1.0), None, action_grad=True
    )  # (S, B, m)
    grads = gradient_buffer(actor)
    mlp_backward(actor, fwd.actor_inputs, fwd.mu, grad_mu, grads, out="tanh")
    return grads


def ddpg_update(
    learner: DdpgLearner,
    batch: Transitions,
    mask: Tensor,
    *,
    encode: Callable[[Tensor], Tensor],
    gamma: float,
    reward_scale: float,
    critic_lr: float,
    actor_lr: float,
    tau: float,
    target_interval: int,
    extra_candidates: ExtraCandidates | None = None,
    betas: tuple[float, float] = (0.9, 0.999),
    eps: float = 1e-8,
) -> Tensor:
    """One minibatch update (critic, then actor) of the seeds with ``mask`` (S,) true. -> critic loss (S,)."""
    # the critic's target with the target actor (and any extra candidates, recomputed now)
    extra = None if extra_candidates is None else encode(extra_candidates(batch.next_obs))
    y = ddpg_target(learner.actor_target, learner.critic_target, batch, gamma, reward_scale, extra)  # (S, B)

    with torch.no_grad():
        # the critic's step: its loss and gradient, one Adam step per seed
        fwd_q = critic_loss(learner.critic, batch, encode(batch.action), y, keep=True)
        grads = critic_loss_backward(learner.critic, fwd_q)
        adam_step(learner.critic, grads, learner.critic_adam, mask, critic_lr, *betas, eps)

        # the actor's step through the updated critic, its gradient summed over the minibatch
        fwd_mu = actor_loss(learner.actor, learner.critic, batch, keep=True)
        grads = actor_loss_backward(learner.actor, learner.critic, fwd_mu)
        adam_step(learner.actor, grads, learner.actor_adam, mask, actor_lr, *betas, eps)

    # soft target update every target_interval minibatches of that seed
    learner.updates += mask.to(torch.int64)
    sync = mask & (learner.updates % target_interval == 0)  # (S,)
    if bool(sync.any()):
        with torch.no_grad():
            every_seed = bool(sync.all())
            for net, target in (
                (learner.actor, learner.actor_target),
                (learner.critic, learner.critic_target),
            ):  # one op per network, same bits as per tensor
                p, t, synced = net.flat, target.flat, sync.view(-1, 1)
                if every_seed:  # in place: (1 - tau) t + tau p is tau p + (1 - tau) t, bit for bit
                    t.mul_(1.0 - tau).add_(tau * p)
                else:
                    t.copy_(torch.where(synced, tau * p + (1.0 - tau) * t, t))
    return fwd_q.loss


# ------------------------------------------------------------------------------------------------
# Acting: mu(s) in action units, Ornstein-Uhlenbeck noise
# ------------------------------------------------------------------------------------------------


def actor_action(actor: Params, feat: Tensor, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """Deterministic mu(s) in action units: feat (S, f) -> (S, m) float64, renormalised and clipped."""
    with torch.no_grad():
        y = mlp(actor, feat.unsqueeze(1), out="tanh").squeeze(1).double().cpu().numpy()  # (S, m)
    return np.clip(y * (high - low) / 2.0 + (high + low) / 2.0, low, high)


def ou_step(
    noise: np.ndarray,
    rngs: Sequence[np.random.Generator],
    theta: float,
    sigma: np.ndarray,
    active: np.ndarray,
) -> np.ndarray:
    """n <- (1 - theta) n + N(0, sigma) for seeds with ``active`` true (the others draw nothing)."""
    out = noise.copy()
    for s, rng in enumerate(rngs):
        if active[s]:
            out[s] = (1.0 - theta) * noise[s] + sigma * rng.standard_normal(noise.shape[1])
    return out


# ------------------------------------------------------------------------------------------------
# The candidate set: the one thing an LQR embedding changes in DDPG
# ------------------------------------------------------------------------------------------------


class Options(Protocol):
    """Actions offered beside mu(s): behaviour picks among ``[mu(s), extra...]`` epsilon-greedily by Q, the
    target maxes over them. Plain DDPG has none (``options=None``); DDPG-LQR-IA offers LQR(s)."""

    def behaviour(
        self, learner: DdpgLearner, obs: np.ndarray, rngs: Sequence[np.random.Generator], active: np.ndarray
    ) -> Tensor:
        """(S, k, m) f64 extra actions at one obs per seed (may draw random LQR actions for ``active``)."""
        ...

    def test(self, policy: TestPolicy, obs: np.ndarray) -> Tensor:
        """(S', k, m) f64 the extra actions of a test episode."""
        ...

    def target(self, learner: DdpgLearner, batch: Transitions) -> ExtraCandidates:
        """The extra actions maxed into the target at s', with the current gains."""
        ...


# ------------------------------------------------------------------------------------------------
# DDPG as the cohort loop runs it
# ------------------------------------------------------------------------------------------------


class Ddpg:
    """DDPG on ``task`` with the recipe's ``ddpg``, ``adam`` and network settings (and ``options`` beside
    mu(s)): an :class:`~lqrrepro.learn.algorithm.Algorithm`."""

    def __init__(
        self, recipe: Recipe, task: Task, options: Options | None = None, device: str = "cpu"
    ) -> None:
        self.cfg, self.adam, self.protocol = recipe.ddpg, recipe.adam, task.config.protocol
        self.network, self.task, self.options, self.device = recipe.network, task, options, device
        self.low, self.high = np.asarray(task.action_low), np.asarray(task.action_high)
        self.encode = signed_encoder(self.high, device)
        self.sigma = np.asarray(self.protocol.ou_sigma, dtype=np.float64)
        self.warmup = self.cfg.warmup_transitions

    def init(self, generators: Sequence[torch.Generator]) -> DdpgLearner:
        cfg, task = self.cfg, self.task
        return ddpg_init(
            task.feature_dim, task.action_dim, self.network.hidden, generators, self.device,
            target_init=cfg.target_init, tau=cfg.tau, precision=self.network.matmul_precision,
        )  # fmt: skip

    def _best_of(
        self, crit: Params, feat: Tensor, mu: np.ndarray, extra: Tensor
    ) -> tuple[Tensor, np.ndarray]:
        """The candidates ``[mu(s), extra...]`` (S, 1+k, m) and their Q (S, 1+k)."""
        cand = torch.cat([torch.as_tensor(mu, device=self.device).unsqueeze(1), extra.to(self.device)], dim=1)
        with torch.no_grad():
            q = critic(crit, feat.unsqueeze(1).expand(-1, cand.shape[1], -1), self.encode(cand))
        return cand, q.cpu().numpy()

    def act(
        self, state: CohortState, obs: np.ndarray, feat: Tensor, active: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """mu(s) (or the epsilon-greedy pick by Q among ``[mu(s), options...]``), plus OU noise."""
        learner, options, low, high = state.learner, self.options, self.low, self.high
        mu = actor_action(learner.actor, feat, low, high)  # (S, m)
        chosen, choice = mu, np.zeros(len(mu), dtype=np.int64)
        if options is not None:
            explore = state.rngs["explore"]
            cand, q = self._best_of(
                learner.critic, feat, mu, options.behaviour(learner, obs, explore, active)
            )
            choice = epsilon_greedy(q, explore, self.cfg.epsilon, active)  # 0: mu(s)
            chosen = pick(cand, choice)
        state.ou_noise = ou_step(state.ou_noise, state.rngs["ou"], self.cfg.ou_theta, self.sigma, active)
        return np.clip(chosen + state.ou_noise, low, high), choice

    def greedy(self, policy: TestPolicy, obs: np.ndarray, feat: Tensor) -> np.ndarray:
        mu = actor_action(policy.nets["actor"], feat, self.low, self.high)
        if self.options is None:
            return mu
        cand, q = self._best_of(policy.nets["critic"], feat, mu, self.options.test(policy, obs))
        return pick(cand, np.argmax(q, axis=1))  # the first maximum: no random tie-break in tests

    def test_nets(self, learner: DdpgLearner, idx: Tensor) -> TestPolicy:
        return TestPolicy({"actor": select(learner.actor, idx), "critic": select(learner.critic, idx)})

    def update(self, learner: DdpgLearner, batch: Transitions, mask: Tensor) -> Tensor:
        cfg, adam, proto, options = self.cfg, self.adam, self.protocol, self.options
        return ddpg_update(
            learner, batch, mask, encode=self.encode, gamma=proto.gamma, reward_scale=proto.reward_scale,
            critic_lr=cfg.critic_learning_rate, actor_lr=cfg.actor_learning_rate, tau=cfg.tau,
            target_interval=proto.ddpg_target_interval,
            extra_candidates=None if options is None else options.target(learner, batch),
            betas=(adam.beta1, adam.beta2), eps=adam.eps,
        )  # fmt: skip

"""The paper's three LQR embeddings and the learned-dynamics LQR, batched over seeds (paper section 3).

An embedding changes three things only: **the candidate actions at a state**, **what the
replay memory stores**, and **which seeds learn at a step** (the update mask). The first is an ``Options``
candidate set of :mod:`lqrrepro.learn.dqn` / :mod:`lqrrepro.learn.ddpg`; the other two are the loop hooks
(:class:`LqrHooks`, a :class:`~lqrrepro.learn.algorithm.LoopHooks`). Everything else here is a pure function
over tensors with a leading seed axis S. :func:`embed_algorithm` assembles them for a variant row.

Capture (``-LQR``, Eq. smdp)
    The LQR acts while ``obs`` is inside the task's capture box, RL outside. The RL transition that entered
    the box lasts until the system leaves it: :func:`smdp_step` accumulates its steps ``n`` and discounted
    reward ``sum_k gamma**k r_{t+k}`` and stores it with ``next_obs`` = the first state outside and
    ``n_steps = n`` (the target uses ``gamma**n``). An episode that ends inside the box stores it as
    terminal absorbing (``embedding.capture_terminal_absorbing``; false: GRL's bootstrap of the sMDP
    master's pseudo-end, ``base/src/agents/smdp_master.cpp`` at commit c883b9e6; a docs/fidelity.md row).
    A seed's minibatch updates pause while its LQR is in control (:func:`capture_learn_mask`).

Abstract action (``-LQR-A``, DQN only)
    Q's input is ``[features(s), normalised a, id]``: the discrete actions have ``id = 0``; the LQR option is
    one more candidate with ``a = embedding.abstract_neutral_action`` (action units) and ``id = 1``. Executing
    it applies LQR(s). The replay memory stores the abstract choice (``choice``) next to the applied action.

Integrated action (``-LQR-IA``)
    DQN: the candidates at s are the discrete set plus the point LQR(s) of the ordinary action space; the
    replay memory stores the applied continuous action; every minibatch recomputes LQR(s') with the *current*
    gains for the target max. DDPG: behaviour is the epsilon-greedy choice by Q between mu(s) and LQR(s), then
    OU noise; the target is ``max(Q'(s', mu'(s')), Q'(s', LQR(s')))``.

Learned dynamics (``-LD``)
    Each seed keeps an LLR memory of its learning transitions (applied action, every primitive step, the
    LQR's included): GRL's sample store by default, which drops near-duplicates and keeps the most relevant
    (``learned_dynamics.memory_rule``; :func:`llr_add`). At every learning-episode start it refits A, B at
    the goal (:func:`lqrrepro.control.llr.llr_jacobian`) and re-solves the LQR; a failed fit or solve keeps
    the previous gains and is counted; while the gains are all zero (no success yet, or a solve that
    returned zero gains) the LQR action is uniformly random (GRL's ``state_feedback``;
    ``learned_dynamics.zero_gain_random``). Known dynamics solve once from the known model.

State kept per seed lives in the learner (so the engine's checkpoints, resumes and masked-seed snapshots
cover it with no extra code): ``learner.lqr`` (:class:`LqrState` tensors), ``learner.llr`` (the LLR memory,
-LD only), ``learner.smdp`` (the pending capture transition, -LQR only). All of them stay on the CPU.
Diagnostics (share of steps the LQR acted or was chosen; for -LD the distance of each re-solved gain to the
known-model gain) are accumulated in ``CohortState.diagnostics[s]``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, NamedTuple

import numpy as np
import torch
from torch import Tensor

from lqrrepro.control.llr import llr_jacobian, state_change
from lqrrepro.control.lqr import LqrController, feedforward, known_model_lqr, lqr_action, lqr_gain
from lqrrepro.errors import LqrreproError
from lqrrepro.learn import ddpg, dqn
from lqrrepro.learn.algorithm import Algorithm, CohortState, StepData, TestPolicy, Wrapper, plain_rows
from lqrrepro.learn.nets import mlp
from lqrrepro.learn.replay import Transitions
from lqrrepro.learn.value import pick
from lqrrepro.learn.variants import Variant
from lqrrepro.recipe import LearnedDynamicsConfig, Recipe

if TYPE_CHECKING:
    from lqrrepro.envs import Task

# ------------------------------------------------------------------------------------------------
# The LQR of every seed
# ------------------------------------------------------------------------------------------------


class LqrState(NamedTuple):
    """The LQR gains of S seeds (views of ``learner.lqr``; every update is in place)."""

    K: Tensor
    "(S, m, n) f64 gain: u = clip(u_ff + K (goal - obs))"
    u_ff: Tensor
    "(S, m) f64 feedforward"
    solved: Tensor
    "(S,) bool: a solve has succeeded (until then the LQR action is uniformly random)"
    failures: Tensor
    "(S,) int64 failed refits (LLR fit or DARE)"
    attempts: Tensor
    "(S,) int64 refits tried"


class LqrSpace(NamedTuple):
    """The task constants an LQR action needs, as tensors."""

    goal: Tensor
    "(n,) f64 goal obs"
    low: Tensor
    "(m,) f64"
    high: Tensor
    "(m,) f64"


def lqr_space(task: Task) -> LqrSpace:
    f64 = torch.float64
    return LqrSpace(
        goal=torch.tensor(np.array(task.goal_obs), dtype=f64),
        low=torch.tensor(np.array(task.action_low), dtype=f64),
        high=torch.tensor(np.array(task.action_high), dtype=f64),
    )


def lqr_tensors(S: int, n: int, m: int, known: LqrController | None) -> dict[str, Tensor]:
    """Fresh ``learner.lqr``: the known-model gains for every seed (solved), or zeros (unsolved, for -LD)."""
    K = torch.zeros((S, m, n), dtype=torch.float64)
    u_ff = torch.zeros((S, m), dtype=torch.float64)
    if known is not None:
        K[:] = torch.tensor(np.array(known.K))
        u_ff[:] = torch.tensor(np.array(known.u_ff))
    return {
        "K": K,
        "u_ff": u_ff,
        "solved": torch.full((S,), known is not None, dtype=torch.bool),
        "failures": torch.zeros(S, dtype=torch.int64),
        "attempts": torch.zeros(S, dtype=torch.int64),
    }


def lqr_actions(
    lqr: LqrState,
    obs: Tensor,
    space: LqrSpace,
    rngs: Sequence[np.random.Generator] | None = None,
    draw: np.ndarray | None = None,
) -> Tensor:
    """LQR(s) per seed at B states each: :func:`~lqrrepro.control.lqr.lqr_action`, ``clip(u_ff + K (goal -
    obs))`` with no angle wrapping (GRL).

    obs (S, B, n) f64 -> (S, B, m) f64, on obs's device. A seed that is not ``solved`` gets a uniformly random
    action from ``rngs[s]`` where ``draw[s]`` (GRL: zero gains mean a random action), else ``clip(u_ff)`` (a
    placeholder the caller must not use). Only seeds with ``draw`` true touch their generator.
    """
    dev = obs.device
    K, u_ff = lqr.K.to(dev).unsqueeze(1), lqr.u_ff.to(dev).unsqueeze(1)  # (S, 1, m, n), (S, 1, m)
    low, high = space.low.to(dev), space.high.to(dev)
    u = lqr_action(K, u_ff, space.goal.to(dev), obs.to(torch.float64), low, high)  # (S, B, m)
    unsolved = ~lqr.solved.cpu().numpy()
    if unsolved.any() and rngs is not None and draw is not None:
        S, B, m = u.shape
        for s in np.flatnonzero(unsolved & draw):
            r = rngs[s].uniform(space.low.numpy(), space.high.numpy(), size=(B, m))
            u[s] = torch.as_tensor(r, dtype=torch.float64, device=dev)
    return u


# ------------------------------------------------------------------------------------------------
# Learned dynamics: the LLR memory and the refit at a learning-episode start
# ------------------------------------------------------------------------------------------------


def llr_tensors(S: int, n: int, m: int, capacity: int, rule: str = "recent") -> dict[str, Tensor]:
    """Fresh ``learner.llr``: ``capacity`` transitions per seed, a ring buffer (``rule="recent"``) or GRL's
    sample store with each sample's ``relevance`` (``rule="relevance"``)."""
    llr = {
        "inputs": torch.zeros((S, capacity, n + m), dtype=torch.float64),  # [obs, applied action]
        "targets": torch.zeros((S, capacity, n), dtype=torch.float64),  # wrapped next_obs - obs
        "count": torch.zeros(S, dtype=torch.int64),
        "total": torch.zeros(S, dtype=torch.int64),  # transitions offered (kept or not)
    }
    if rule == "relevance":
        llr["relevance"] = torch.zeros((S, capacity), dtype=torch.float64)
    return llr


def llr_add(
    llr: dict[str, Tensor], mask: np.ndarray, obs: np.ndarray, action: np.ndarray, next_obs: np.ndarray,
    wrapping: np.ndarray, min_relevance: float = 1e-6,
) -> None:  # fmt: skip
    """Offer one transition per seed with ``mask`` (S,) true to its memory.

    Ring buffer (no ``relevance`` tensor): overwrite that seed's oldest when full. GRL's sample store
    (``addons/llr/src/llr.cpp``, ``base/include/grl/projections/sample.h`` at c883b9e6): the transition's
    relevance is the squared distance of its input to the nearest stored input (1 for the first); at most
    ``min_relevance`` it is dropped (GRL: "don't add identical samples"); a full memory keeps the most
    relevant, so the new transition replaces the least relevant stored one if it is more relevant, else is
    dropped. Without it, a goal held by the LQR floods the memory with near-copies of one state, and the
    ridge term then shrinks the fitted A - I and B towards zero.
    """
    seeds = np.flatnonzero(mask)
    if seeds.size == 0:
        return
    capacity = llr["inputs"].shape[1]
    z = torch.as_tensor(np.concatenate([obs[seeds], action[seeds]], axis=1), dtype=torch.float64)  # (S', p)
    dz = torch.as_tensor(state_change(obs[seeds], next_obs[seeds], wrapping), dtype=torch.float64)
    llr["total"][seeds] += 1
    if "relevance" not in llr:
        pos = (llr["total"][seeds] - 1) % capacity
        llr["inputs"][seeds, pos] = z
        llr["targets"][seeds, pos] = dz
        llr["count"][seeds] = torch.clamp(llr["count"][seeds] + 1, max=capacity)
        return
    # Seed by seed on views, without copying every memory: the same bits as the batched scan of 304ca0f
    # (tests/test_pinned_returns.py).
    inputs, targets, relevance, count = llr["inputs"], llr["targets"], llr["relevance"], llr["count"]
    for j, s in enumerate(seeds.tolist()):
        c = int(count[s])
        rel = float(((inputs[s, :c] - z[j]) ** 2).sum(-1).min()) if c else 1.0
        if rel <= min_relevance:
            continue  # a near-copy of a stored input
        if c < capacity:
            pos = c
            count[s] = c + 1
        else:
            pos = int(relevance[s].argmin())  # the first of the least relevant
            if not rel > float(relevance[s, pos]):
                continue
        inputs[s, pos] = z[j]
        targets[s, pos] = dz[j]
        relevance[s, pos] = rel


class Refit(NamedTuple):
    """The outcome of one seed's refit."""

    ok: bool
    K: np.ndarray | None
    "(m, n) the new gain, or None on failure"
    gain_distance: float
    "Frobenius ||K_learned - K_known|| (nan on failure)"


def refit_lqr(
    lqr: LqrState,
    llr: dict[str, Tensor],
    seeds: np.ndarray,
    task: Task,
    cfg: LearnedDynamicsConfig,
    known: LqrController,
) -> dict[int, Refit]:
    """Refit A, B at the goal from each seed's LLR memory and re-solve its LQR, in place.

    Seeds with an empty memory are skipped (no attempt). A failed LLR fit or DARE keeps the previous gains and
    adds to ``failures``; a success sets ``K``, ``u_ff`` (``B u_ff = -delta``, the learned state change at the
    goal, i.e. ``s_d - f(s_d, 0)``) and ``solved``. Returns ``{slot: Refit}`` for the seeds attempted.
    """
    counts = llr["count"].numpy()
    seeds = np.asarray([s for s in np.asarray(seeds, dtype=np.int64) if counts[s] > 0], dtype=np.int64)
    if seeds.size == 0:
        return {}
    query = np.concatenate([np.asarray(task.goal_obs), np.asarray(task.goal_action)])
    fit = llr_jacobian(
        llr["inputs"][seeds].numpy(), llr["targets"][seeds].numpy(), counts[seeds], query,
        cfg.neighbors, cfg.locality, cfg.ridge, cfg.intercept,
    )  # fmt: skip
    lqr_cfg = task.config.lqr
    out: dict[int, Refit] = {}
    for j, s in enumerate(seeds):
        lqr.attempts[s] += 1
        K = None
        if fit.ok[j]:
            try:
                K = lqr_gain(fit.A[j], fit.B[j], task.lqr_Q, task.lqr_R, lqr_cfg.dare_tolerance,
                             lqr_cfg.dare_max_iterations, lqr_cfg.dare_method).K  # fmt: skip
                u_ff = feedforward(fit.B[j], -fit.delta[j])
                if not (np.all(np.isfinite(K)) and np.all(np.isfinite(u_ff))):
                    K = None
            except (LqrreproError, np.linalg.LinAlgError, ValueError):
                K = None
        if K is None:
            lqr.failures[s] += 1
            out[int(s)] = Refit(False, None, float("nan"))
            continue
        lqr.K[s] = torch.as_tensor(K)
        lqr.u_ff[s] = torch.as_tensor(u_ff)
        # GRL's state_feedback reads all-zero gains as "undefined" and acts at random. A zero gain is what the
        # solve returns when every neighbour took the query's action (B = 0): the discrete actions of DQN
        # near the goal. Applying it would hold u = u_ff, feed the memory no other action, and never escape.
        lqr.solved[s] = bool(np.any(K != 0)) or not cfg.zero_gain_random
        out[int(s)] = Refit(True, K, float(np.linalg.norm(K - known.K)))
    return out


# ------------------------------------------------------------------------------------------------
# Capture: the sMDP accumulator and the update mask
# ------------------------------------------------------------------------------------------------


def smdp_tensors(S: int, n: int, f: int, m: int) -> dict[str, Tensor]:
    """Fresh ``learner.smdp``: per seed, the RL transition that entered the box and is still running."""
    return {
        "pending": torch.zeros(S, dtype=torch.bool),
        "obs": torch.zeros((S, n), dtype=torch.float64),
        "feat": torch.zeros((S, f), dtype=torch.float32),
        "action": torch.zeros((S, m), dtype=torch.float64),
        "choice": torch.zeros(S, dtype=torch.int64),
        "reward": torch.zeros(S, dtype=torch.float64),  # sum_k gamma**k r_{t+k}
        "n_steps": torch.zeros(S, dtype=torch.int64),
    }


def smdp_step(
    acc: dict[str, Tensor],
    step: StepData,
    captured: np.ndarray,
    next_captured: np.ndarray,
    gamma: float,
    absorbing_end: bool,
) -> tuple[np.ndarray, dict[str, Tensor]]:
    """Advance every seed's capture transition by one control step (Eq. smdp); in place on ``acc``.

    ``captured`` (S,): the LQR acted at this step (obs inside the box); ``next_captured`` (S,): next_obs is
    inside. Per active seed:

    - RL acted, next_obs outside: an ordinary transition, stored now;
    - RL acted, next_obs inside: the transition becomes pending with ``n = 1``, ``R = r`` (if the episode ends
      right here, it is stored at once as an end inside the box);
    - LQR acted with a pending transition: ``R += gamma**n r``, ``n += 1``; if next_obs is outside, it is
      stored with that next_obs; else if the episode ends, it is stored with ``absorbing = absorbing_end``
      (the paper: terminal absorbing; GRL: bootstrapped from the last state);
    - LQR acted without one (the episode started inside the box): nothing to store.

    Returns ``(store (S,) bool, rows)``: the replay rows to add for the seeds with ``store`` true.
    """
    active = step.active
    rl = active & ~captured
    held = active & captured & acc["pending"].numpy()
    rows = plain_rows(step)
    absorbing = rows["absorbing"].clone()

    # the LQR's step extends the pending RL transition (Eq. smdp)
    h = torch.as_tensor(np.flatnonzero(held), dtype=torch.int64)
    if h.numel():
        r = torch.as_tensor(step.reward, dtype=torch.float64)[h]
        acc["reward"][h] += torch.pow(torch.tensor(gamma, dtype=torch.float64), acc["n_steps"][h]) * r
        acc["n_steps"][h] += 1
    leave = held & ~next_captured  # left the box: the RL agent acts again at next_obs
    end_inside = held & next_captured & step.ended
    flush = leave | end_inside
    f = torch.as_tensor(np.flatnonzero(flush), dtype=torch.int64)
    if f.numel():
        for name in ("obs", "feat", "action", "choice", "reward", "n_steps"):
            dst = rows[name] = rows[name].clone()
            dst[f.to(dst.device)] = acc[name][f].to(device=dst.device, dtype=dst.dtype)
        absorbing[torch.as_tensor(np.flatnonzero(end_inside), dtype=torch.int64)] = absorbing_end
        acc["pending"][f] = False

    # an RL action that enters the box starts a pending transition (unless the episode ends here)
    enter = rl & next_captured
    enter_end = enter & step.ended
    absorbing[torch.as_tensor(np.flatnonzero(enter_end), dtype=torch.int64)] = absorbing_end
    start = torch.as_tensor(np.flatnonzero(enter & ~step.ended), dtype=torch.int64)
    if start.numel():
        acc["obs"][start] = torch.as_tensor(step.obs)[start]
        acc["feat"][start] = step.feat.cpu()[start]
        acc["action"][start] = torch.as_tensor(step.action)[start]
        acc["choice"][start] = torch.as_tensor(step.choice)[start]
        acc["reward"][start] = torch.as_tensor(step.reward, dtype=torch.float64)[start]
        acc["n_steps"][start] = 1
        acc["pending"][start] = True

    rows["absorbing"] = absorbing
    store = (rl & ~(enter & ~step.ended)) | flush
    return store, rows


def capture_learn_mask(active: np.ndarray, captured: np.ndarray) -> np.ndarray:
    """(S,) the seeds whose RL agent acted at this step: only they run minibatch updates (GRL steps the RL
    agent only when it acts)."""
    return active & ~captured


# ------------------------------------------------------------------------------------------------
# Abstract action: the candidate encoding
# ------------------------------------------------------------------------------------------------


def abstract_table(discrete: np.ndarray, neutral: float) -> Tensor:
    """(k+1, m+1) the abstract candidates ``[a, id]``: the k discrete actions with id 0, then the LQR option
    ``[neutral, ..., neutral, 1]``. Its index k is the LQR option."""
    k, m = discrete.shape
    table = np.zeros((k + 1, m + 1))
    table[:k, :m] = discrete
    table[k, :m] = neutral
    table[k, m] = 1.0
    return torch.as_tensor(table, dtype=torch.float64)


def abstract_encoder(low: np.ndarray, high: np.ndarray, device: str = "cpu") -> dqn.Encode:
    """``[a, id] (..., m+1) -> [(a - low) / (high - low), id]`` float32: GRL's DQN normaliser plus the id."""
    base = dqn.unsigned_encoder(low, high, device)
    return lambda x: torch.cat([base(x[..., :-1]), x[..., -1:].to(torch.float32)], dim=-1)


# ------------------------------------------------------------------------------------------------
# Integrated action: the state-dependent candidate set of the DQN target
# ------------------------------------------------------------------------------------------------


def integrated_candidates(lqr: LqrState, next_obs: Tensor, space: LqrSpace, discrete: Tensor) -> Tensor:
    """The DQN-LQR-IA candidates at every next state of a minibatch: the discrete set plus LQR(s').

    next_obs (S, B, n), discrete (k, m) -> (S, B, k+1, m). LQR(s') uses the gains in ``lqr`` *now*, so a
    re-solved LQR changes the targets of transitions already in memory. A seed whose LQR is not solved yet
    has no LQR option in its target: its last candidate repeats ``discrete[0]`` (the max is unchanged).
    """
    S, B = next_obs.shape[:2]
    k, m = discrete.shape
    u = lqr_actions(lqr, next_obs, space)  # (S, B, m)
    solved = lqr.solved.to(u.device).view(S, 1, 1)
    u = torch.where(solved, u, discrete[0].expand(S, B, m))
    return torch.cat([discrete.expand(S, B, k, m), u.unsqueeze(2)], dim=2)  # (S, B, k+1, m)


# ------------------------------------------------------------------------------------------------
# The embedded learner: the engine's learner plus the embedding's per-seed tensors
# ------------------------------------------------------------------------------------------------


@dataclass
class LqrDqnLearner(dqn.DqnLearner):
    """A DQN learner with the embedding's state (checkpointed with it)."""

    lqr: dict[str, Tensor]
    "LqrState tensors"
    llr: dict[str, Tensor]
    "the LLR memory (-LD; empty otherwise)"
    smdp: dict[str, Tensor]
    "the pending capture transition (-LQR; empty otherwise)"


@dataclass
class LqrDdpgLearner(ddpg.DdpgLearner):
    """A DDPG learner with the embedding's state (checkpointed with it)."""

    lqr: dict[str, Tensor]
    llr: dict[str, Tensor]
    smdp: dict[str, Tensor]


LqrLearner = LqrDqnLearner | LqrDdpgLearner


def lqr_view(learner: LqrLearner) -> LqrState:
    return LqrState(**learner.lqr)


def policy_lqr(policy: TestPolicy) -> LqrState:
    """The gains a test policy carries (a copy made by ``test_nets``)."""
    assert policy.lqr is not None  # an embedded algorithm's test_nets always sets them
    return LqrState(**policy.lqr)


# ------------------------------------------------------------------------------------------------
# Building an embedded algorithm from a variant row
# ------------------------------------------------------------------------------------------------


def _test_rngs(lqr: LqrState, llr: dict[str, Tensor], idx: Tensor) -> list[np.random.Generator]:
    """Generators for a test episode's random LQR actions (unsolved -LD seeds): seeded from the seed's own
    refit and memory counters, so they touch no learner stream and do not depend on the cohort."""
    total = llr["total"] if "total" in llr else torch.zeros_like(lqr.attempts)
    return [np.random.default_rng([0x7E57, int(lqr.attempts[s]), int(total[s])]) for s in idx.tolist()]


class _Setting(NamedTuple):
    """What every embedding reads: the recipe, the task and their derived constants."""

    recipe: Recipe
    variant: Variant
    task: Task
    device: str
    space: LqrSpace
    discrete: np.ndarray
    "(k, m) the discrete action set"
    low: np.ndarray
    high: np.ndarray

    def lqr_at(
        self, learner: LqrLearner, obs: np.ndarray, rngs: Sequence[np.random.Generator], draw: np.ndarray
    ) -> Tensor:
        """LQR(s) (S, m) at one obs per seed, drawing random actions for unsolved seeds with ``draw``."""
        o = torch.as_tensor(obs, dtype=torch.float64, device=self.device).unsqueeze(1)
        return lqr_actions(lqr_view(learner), o, self.space, rngs, draw).squeeze(1)

    def policy_lqr_at(self, policy: TestPolicy, obs: np.ndarray, draw: np.ndarray) -> Tensor:
        """LQR(s) (S', m) of a test policy, random from the test generators for unsolved seeds with ``draw``.
        A seed's draws must follow from its own episode alone, so a caller passes exactly the seeds whose
        LQR(s) it uses: drawing for the others too would advance their generators at steps set by their
        cohort, and their tests would depend on it."""
        o = torch.as_tensor(obs, dtype=torch.float64, device=self.device).unsqueeze(1)
        return lqr_actions(policy_lqr(policy), o, self.space, policy.rngs, draw).squeeze(1)


class Capture(Wrapper):
    """-LQR: RL outside the box (the inner algorithm's behaviour, drawing nothing for captured seeds), the
    LQR inside. Not a candidate set but a switch of who acts, so it wraps ``act`` and ``greedy``."""

    def __init__(self, inner: Algorithm, cx: _Setting) -> None:
        super().__init__(inner)
        self._cx = cx

    def act(
        self, state: CohortState, obs: np.ndarray, feat: Tensor, active: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        captured = self._cx.task.in_capture(obs)  # (S,)
        action, choice = self.inner.act(state, obs, feat, active & ~captured)
        u = self._cx.lqr_at(state.learner, obs, state.rngs["explore"], active & captured).cpu().numpy()
        return np.where(captured[:, None], u, action), np.where(captured, -1, choice)

    def greedy(self, policy: TestPolicy, obs: np.ndarray, feat: Tensor) -> np.ndarray:
        action = self.inner.greedy(policy, obs, feat)
        captured = self._cx.task.in_capture(obs)
        if not captured.any():
            return action
        u = self._cx.policy_lqr_at(policy, obs, captured).cpu().numpy()
        return np.where(captured[:, None], u, action)


class AbstractOptions:
    """DQN-LQR-A's candidates ``[a, id]``: the discrete actions (id 0) and the LQR option (index k, id 1),
    which executes LQR(s). Its action slot ``a`` is ``embedding.abstract_neutral_action`` (slot "neutral")
    or the LQR(s) it executes (slot "lqr", GRL's split discretizer; the neutral constant for a seed whose
    -LD LQR is not solved yet). The memory stores the choice and the applied action."""

    def __init__(self, cx: _Setting) -> None:
        self._cx = cx
        self._discrete = cx.discrete
        embedding = cx.recipe.embedding
        self._table = abstract_table(cx.discrete, embedding.abstract_neutral_action).to(cx.device)
        self._lqr_slot = embedding.abstract_action_slot == "lqr"
        self.width = cx.discrete.shape[1] + 1
        self.encode = abstract_encoder(cx.low, cx.high, cx.device)

    def _candidates(self, lqr: LqrState, obs: Tensor) -> Tensor:
        """obs (S, B, n) -> (S, B, k+1, m+1): the table at each state, the LQR option's slot at LQR(s) for
        the "lqr" slot."""
        S, B = obs.shape[:2]
        table = self._table.expand(S, B, *self._table.shape)
        if not self._lqr_slot:
            return table
        k = len(self._discrete)
        u = lqr_actions(lqr, obs, self._cx.space)  # (S, B, m), no draws: a candidate is not an action
        solved = lqr.solved.to(u.device).view(S, 1, 1)
        slot = torch.where(solved, u, table[:, :, k, :-1])
        return torch.cat([table[:, :, :k], torch.cat([slot, table[:, :, k, -1:]], -1).unsqueeze(2)], dim=2)

    def _at(self, lqr: LqrState, obs: np.ndarray) -> Tensor:
        if not self._lqr_slot:
            return self._table.expand(len(obs), *self._table.shape)  # (S, k+1, m+1)
        o = torch.as_tensor(obs, dtype=torch.float64, device=self._cx.device).unsqueeze(1)
        return self._candidates(lqr, o).squeeze(1)

    def _applied(self, choice: np.ndarray, lqr: Callable[[np.ndarray], np.ndarray]) -> np.ndarray:
        k = len(self._discrete)
        out = self._discrete[np.minimum(choice, k - 1)].copy()
        lqr_pick = choice == k
        if lqr_pick.any():  # LQR(s) only where chosen: an unsolved seed draws its random action only then
            out[lqr_pick] = lqr(lqr_pick)[lqr_pick]
        return out

    def behaviour(
        self, learner: LqrDqnLearner, obs: np.ndarray, rngs: Sequence[np.random.Generator], active: np.ndarray
    ) -> Tensor:
        return self._at(lqr_view(learner), obs)

    def applied(
        self, learner: LqrDqnLearner, cand: Tensor, choice: np.ndarray, obs: np.ndarray,
        rngs: Sequence[np.random.Generator], active: np.ndarray,
    ) -> np.ndarray:  # fmt: skip
        return self._applied(
            choice, lambda pick: self._cx.lqr_at(learner, obs, rngs, active & pick).cpu().numpy()
        )

    def test(self, policy: TestPolicy, obs: np.ndarray) -> Tensor:
        return self._at(policy_lqr(policy), obs)

    def test_applied(
        self, policy: TestPolicy, cand: Tensor, choice: np.ndarray, obs: np.ndarray
    ) -> np.ndarray:
        return self._applied(choice, lambda pick: self._cx.policy_lqr_at(policy, obs, pick).cpu().numpy())

    def target(self, learner: LqrDqnLearner) -> dqn.Candidates:
        lqr = lqr_view(learner)
        return lambda next_obs: self._candidates(lqr, next_obs)  # (S, B, k+1, m+1); "lqr": LQR(s') now

    def stored(self, batch: Transitions) -> Tensor:
        rows = self._table[batch.choice]  # (S, B, m+1): the stored abstract choice
        if not self._lqr_slot:
            return rows
        # the LQR option's slot: the action it applied then (LQR(s) with the gains of that step)
        chose_lqr = (batch.choice == len(self._discrete)).unsqueeze(-1)
        return torch.cat([torch.where(chose_lqr, batch.action, rows[..., :-1]), rows[..., -1:]], dim=-1)


class IntegratedOptions:
    """DQN-LQR-IA's candidates: the discrete set plus the point LQR(s) of the ordinary action space; the
    target recomputes LQR(s') with the *current* gains at every minibatch."""

    def __init__(self, cx: _Setting) -> None:
        self._cx = cx
        self._dtable = torch.as_tensor(cx.discrete, dtype=torch.float64, device=cx.device)  # (k, m)
        self.width = cx.discrete.shape[1]
        self.encode = dqn.unsigned_encoder(cx.low, cx.high, cx.device)

    def _with(self, u: Tensor) -> Tensor:
        S, (k, m) = len(u), self._dtable.shape
        return torch.cat([self._dtable.expand(S, k, m), u.unsqueeze(1)], dim=1)  # (S, k+1, m)

    def behaviour(
        self, learner: LqrDqnLearner, obs: np.ndarray, rngs: Sequence[np.random.Generator], active: np.ndarray
    ) -> Tensor:
        return self._with(self._cx.lqr_at(learner, obs, rngs, active))  # random for unsolved seeds

    def applied(
        self, learner: LqrDqnLearner, cand: Tensor, choice: np.ndarray, obs: np.ndarray,
        rngs: Sequence[np.random.Generator], active: np.ndarray,
    ) -> np.ndarray:  # fmt: skip
        return pick(cand, choice)

    def test(self, policy: TestPolicy, obs: np.ndarray) -> Tensor:
        # every seed's LQR(s) is a candidate at every step, so every unsolved seed draws
        return self._with(self._cx.policy_lqr_at(policy, obs, np.ones(len(obs), dtype=bool)))

    def test_applied(
        self, policy: TestPolicy, cand: Tensor, choice: np.ndarray, obs: np.ndarray
    ) -> np.ndarray:
        return pick(cand, choice)

    def target(self, learner: LqrDqnLearner) -> dqn.Candidates:
        lqr = lqr_view(learner)
        return lambda next_obs: integrated_candidates(lqr, next_obs, self._cx.space, self._dtable)

    def stored(self, batch: Transitions) -> Tensor:
        return batch.action


class DdpgIntegratedOptions:
    """DDPG-LQR-IA: LQR(s) beside mu(s) (epsilon-greedy by Q, then OU noise); the target maxes over
    ``Q'(s', mu'(s'))`` and ``Q'(s', LQR(s'))``."""

    def __init__(self, cx: _Setting) -> None:
        self._cx = cx

    def behaviour(
        self,
        learner: LqrDdpgLearner,
        obs: np.ndarray,
        rngs: Sequence[np.random.Generator],
        active: np.ndarray,
    ) -> Tensor:
        return self._cx.lqr_at(learner, obs, rngs, active).unsqueeze(1)  # (S, 1, m) f64

    def test(self, policy: TestPolicy, obs: np.ndarray) -> Tensor:
        return self._cx.policy_lqr_at(policy, obs, np.ones(len(obs), dtype=bool)).unsqueeze(1)

    def target(self, learner: LqrDdpgLearner, batch: Transitions) -> ddpg.ExtraCandidates:
        lqr, space = lqr_view(learner), self._cx.space
        with torch.no_grad():
            mu_next = mlp(learner.actor_target, batch.next_feat, out="tanh").double()  # (S, B, m), [-1, 1]
        mu_next = mu_next * space.high.to(mu_next.device)  # action units (a symmetric range)

        def extra(next_obs: Tensor) -> Tensor:
            # LQR(s') with the current gains; an unsolved seed repeats mu'(s') (max unchanged)
            u = lqr_actions(lqr, next_obs, space)  # (S, B, m)
            solved = lqr.solved.to(u.device).view(-1, 1, 1)
            return torch.where(solved, u, mu_next).unsqueeze(2)  # (S, B, 1, m)

        return extra


class LqrHooks:
    """The loop hooks of an LQR embedding (:class:`~lqrrepro.learn.algorithm.LoopHooks`): the capture
    embedding's sMDP store and update mask, the -LD memory and refit, the diagnostics."""

    def __init__(self, cx: _Setting, known: LqrController) -> None:
        task, variant, recipe = cx.task, cx.variant, cx.recipe
        self._task, self._known, self._ld_cfg = task, known, recipe.learned_dynamics
        self._capture = variant.embedding == "capture"
        self._learned = variant.learned_dynamics
        self._wrapping = task.obs_wrapping
        self._gamma = task.config.protocol.gamma
        self._absorbing_end = recipe.embedding.capture_terminal_absorbing
        k = len(cx.discrete)
        lqr_index = {"capture": -1, "abstract": k, "integrated": k if variant.algorithm == "dqn" else 1}
        self._lqr_index = lqr_index[variant.embedding]
        "the choice value that means 'the LQR option was chosen' (capture: the LQR acts while captured)"

    def on_episode_start(self, state: CohortState, starting: np.ndarray) -> None:
        """-LD refits and re-solves the LQR; a pending capture transition is dropped (defensive: an episode
        end has already flushed it)."""
        learner = state.learner
        if self._capture:
            learner.smdp["pending"][torch.as_tensor(np.flatnonzero(starting), dtype=torch.int64)] = False
        if not self._learned:
            return
        results = refit_lqr(
            lqr_view(learner), learner.llr, np.flatnonzero(starting), self._task, self._ld_cfg, self._known
        )
        for s, res in results.items():
            diag = state.diagnostics[s]
            diag.setdefault("resolve_learning_steps", []).append(int(state.learning_steps[s]))
            diag.setdefault("gain_distance", []).append(res.gain_distance)
            diag["lqr_failures"] = int(learner.lqr["failures"][s])
            diag["lqr_attempts"] = int(learner.lqr["attempts"][s])

    def store(self, state: CohortState, step: StepData) -> tuple[np.ndarray, dict[str, Tensor]]:
        """The sMDP store (capture) or the plain rows; every primitive step feeds the -LD memory."""
        learner, task = state.learner, self._task
        captured = task.in_capture(step.obs)
        if self._capture:
            next_captured = task.in_capture(step.next_obs)
            mask, rows = smdp_step(
                learner.smdp, step, captured, next_captured, self._gamma, self._absorbing_end
            )
        else:
            mask, rows = step.active, plain_rows(step)
        if (
            self._learned
        ):  # every primitive learning step, with the action applied (GRL's sMDP master predictor)
            llr_add(learner.llr, step.active, step.obs, step.action, step.next_obs, self._wrapping,
                    self._ld_cfg.min_relevance)  # fmt: skip
        lqr_acted = captured if self._capture else step.choice == self._lqr_index
        for s in np.flatnonzero(step.active):
            diag = state.diagnostics[s]
            diag["steps"] = diag.get("steps", 0) + 1
            diag["lqr_steps"] = diag.get("lqr_steps", 0) + int(lqr_acted[s])
            diag["lqr_share"] = diag["lqr_steps"] / diag["steps"]
        return mask, rows

    def learn_mask(self, state: CohortState, obs: np.ndarray, active: np.ndarray) -> np.ndarray:
        """Capture: only seeds whose RL agent acted learn; otherwise every active seed."""
        return capture_learn_mask(active, self._task.in_capture(obs)) if self._capture else active


class WithLqrState(Wrapper):
    """An embedded algorithm's learner and test policy: the inner learner plus the embedding's ``lqr``,
    ``llr`` and ``smdp`` tensors (:class:`LqrDqnLearner`, :class:`LqrDdpgLearner`), and a test policy that
    carries a copy of the gains (and its own generators for an unsolved seed's random LQR actions)."""

    def __init__(self, inner: Algorithm, cx: _Setting, known: LqrController) -> None:
        super().__init__(inner)
        variant, task = cx.variant, cx.task
        self._learner_class = LqrDqnLearner if variant.algorithm == "dqn" else LqrDdpgLearner
        self._learned = variant.learned_dynamics
        self._known = None if self._learned else known  # -LD: unsolved until its first refit
        self._llr_memory = cx.recipe.learned_dynamics.memory
        self._llr_rule = cx.recipe.learned_dynamics.memory_rule
        self._capture = variant.embedding == "capture"
        self._dims = task.obs_dim, task.action_dim, task.feature_dim

    def init(self, generators: Sequence[torch.Generator]) -> LqrLearner:
        inner = self.inner.init(generators)
        S, (n, m, f) = len(generators), self._dims
        return self._learner_class(
            **{fl.name: getattr(inner, fl.name) for fl in dataclasses.fields(inner)},
            lqr=lqr_tensors(S, n, m, self._known),
            llr=llr_tensors(S, n, m, self._llr_memory, self._llr_rule) if self._learned else {},
            smdp=smdp_tensors(S, n, f, m) if self._capture else {},
        )

    def test_nets(self, learner: LqrLearner, idx: Tensor) -> TestPolicy:
        cpu = idx.cpu()
        lqr = lqr_view(learner)
        return TestPolicy(
            nets=self.inner.test_nets(learner, idx).nets,
            lqr={name: t[cpu].clone() for name, t in lqr._asdict().items()},
            rngs=_test_rngs(lqr, learner.llr, cpu),
        )


def embed_algorithm(
    recipe: Recipe, variant: Variant, task: Task, device: str = "cpu"
) -> tuple[Algorithm, LqrHooks]:
    """The algorithm for an embedded ``variant`` and the embedding's loop hooks.

    The capture embedding wraps plain DQN or DDPG in :class:`Capture` (the LQR acts inside the box); the
    abstract and integrated actions give DQN or DDPG another candidate set (:class:`AbstractOptions`,
    :class:`IntegratedOptions`, :class:`DdpgIntegratedOptions`). :class:`WithLqrState` adds the
    embedding's per-seed state to the learner and the gains to the test policy.
    """
    cx = _Setting(
        recipe=recipe, variant=variant, task=task, device=device, space=lqr_space(task),
        discrete=np.array(task.discrete_actions), low=np.array(task.action_low),
        high=np.array(task.action_high),
    )  # fmt: skip
    known = known_model_lqr(task)
    inner: Algorithm
    if variant.embedding == "capture":
        plain = dqn.Dqn if variant.algorithm == "dqn" else ddpg.Ddpg
        inner = Capture(plain(recipe, task, None, device), cx)
    elif variant.algorithm == "dqn":
        options = AbstractOptions(cx) if variant.embedding == "abstract" else IntegratedOptions(cx)
        inner = dqn.Dqn(recipe, task, options, device)
    else:
        inner = ddpg.Ddpg(recipe, task, DdpgIntegratedOptions(cx), device)
    return WithLqrState(inner, cx, known), LqrHooks(cx, known)

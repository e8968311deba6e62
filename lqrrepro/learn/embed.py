"""The paper's three LQR embeddings and the learned-dynamics LQR, batched over seeds (paper section 3).

An embedding changes three things only (architecture.md): **the candidate actions at a state**, **what the
replay memory stores**, and **which seeds learn at a step** (the update mask). Everything here is a pure
function over tensors with a leading seed axis S, or a closure built from the recipe by
:func:`embed_algorithm`, which wraps the engine's :class:`~lqrrepro.learn.cohort.Algorithm`.

Capture (``-LQR``, Eq. smdp)
    The LQR acts while ``obs`` is inside the task's capture box, RL outside. The RL transition that entered
    the box lasts until the system leaves it: :func:`smdp_step` accumulates its steps ``n`` and discounted
    reward ``sum_k gamma**k r_{t+k}`` and stores it with ``next_obs`` = the first state outside and
    ``n_steps = n`` (the target uses ``gamma**n``). An episode that ends inside the box stores it as
    terminal absorbing (``embedding.capture_terminal_absorbing``; false: GRL's bootstrap, grl-facts 6.1).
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
    Each seed keeps an LLR memory of its most recent learning transitions (applied action, every primitive
    step, the LQR's included). At every learning-episode start it refits A, B at the goal
    (:func:`lqrrepro.control.llr.llr_jacobian`) and re-solves the LQR; a failed fit or solve keeps the
    previous gains and is counted; until the first success the LQR action is uniformly random (GRL's
    ``state_feedback``). Known dynamics solve once from the known model.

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
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np
import torch
from torch import Tensor

from lqrrepro.control.llr import llr_jacobian, state_change
from lqrrepro.control.lqr import LqrController, feedforward, known_model_lqr, lqr_gain
from lqrrepro.errors import LqrreproError
from lqrrepro.learn import ddpg, dqn
from lqrrepro.learn.nets import Params, critic, mlp, select
from lqrrepro.learn.variants import Variant
from lqrrepro.recipe import LearnedDynamicsConfig, Recipe

if TYPE_CHECKING:  # the cohort imports this module; only the types come back
    from lqrrepro.envs import Task
    from lqrrepro.learn.cohort import Algorithm, CohortState

OBS_WRAPPING: dict[str, tuple[float, ...]] = {
    "pendulum": (2 * np.pi, 0.0),
    "cartpole": (0.0, 2 * np.pi, 0.0, 0.0),
    "flyer": (0.0, 0.0, 2 * np.pi, 0.0, 0.0, 0.0),
}
"per task, the wrapping width of each obs dimension (2 pi for the angle): the LLR's state change wraps there"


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
    """LQR(s) per seed at B states each: ``clip(u_ff + K (goal - obs))``, no angle wrapping (GRL).

    obs (S, B, n) f64 -> (S, B, m) f64, on obs's device. A seed that is not ``solved`` gets a uniformly random
    action from ``rngs[s]`` where ``draw[s]`` (GRL: zero gains mean a random action), else ``clip(u_ff)`` (a
    placeholder the caller must not use). Only seeds with ``draw`` true touch their generator.
    """
    dev = obs.device
    K, u_ff = lqr.K.to(dev), lqr.u_ff.to(dev)
    low, high = space.low.to(dev), space.high.to(dev)
    err = space.goal.to(dev) - obs.to(torch.float64)  # (S, B, n)
    # an elementwise product and a sum over n (not a batched matmul): a seed's result must not depend on S
    u = u_ff.unsqueeze(1) + (K.unsqueeze(1) * err.unsqueeze(2)).sum(dim=-1)  # (S, B, m)
    u = torch.maximum(torch.minimum(u, high), low)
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


def llr_tensors(S: int, n: int, m: int, capacity: int) -> dict[str, Tensor]:
    """Fresh ``learner.llr``: a ring buffer of ``capacity`` transitions per seed."""
    return {
        "inputs": torch.zeros((S, capacity, n + m), dtype=torch.float64),  # [obs, applied action]
        "targets": torch.zeros((S, capacity, n), dtype=torch.float64),  # wrapped next_obs - obs
        "count": torch.zeros(S, dtype=torch.int64),
        "total": torch.zeros(S, dtype=torch.int64),
    }


def llr_add(
    llr: dict[str, Tensor], mask: np.ndarray, obs: np.ndarray, action: np.ndarray, next_obs: np.ndarray,
    wrapping: np.ndarray,
) -> None:  # fmt: skip
    """Append one transition per seed with ``mask`` (S,) true, overwriting that seed's oldest when full."""
    seeds = np.flatnonzero(mask)
    if seeds.size == 0:
        return
    capacity = llr["inputs"].shape[1]
    total = llr["total"].numpy()
    pos = total[seeds] % capacity
    z = np.concatenate([obs[seeds], action[seeds]], axis=1)  # (S', n+m)
    llr["inputs"][seeds, pos] = torch.as_tensor(z, dtype=torch.float64)
    llr["targets"][seeds, pos] = torch.as_tensor(state_change(obs[seeds], next_obs[seeds], wrapping))
    llr["total"][seeds] += 1
    llr["count"][seeds] = torch.clamp(llr["count"][seeds] + 1, max=capacity)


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
        lqr.solved[s] = True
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


class StepData(NamedTuple):
    """One control step of every seed, as the loop saw it (the input of the store hook)."""

    active: np.ndarray
    "(S,) bool seeds that stepped"
    obs: np.ndarray
    "(S, n) where the action was chosen"
    feat: Tensor
    "(S, f)"
    action: np.ndarray
    "(S, m) the action applied"
    choice: np.ndarray
    "(S,) int64 the option picked"
    reward: np.ndarray
    "(S,)"
    next_obs: np.ndarray
    "(S, n)"
    next_feat: Tensor
    "(S, f)"
    ended: np.ndarray
    "(S,) bool the episode ends after this step (timeout or non-absorbing termination)"


def plain_rows(step: StepData) -> dict[str, Tensor]:
    """The replay rows of ordinary one-step transitions (n_steps 1, not absorbing)."""
    S = len(step.active)
    return {
        "obs": torch.as_tensor(step.obs), "feat": step.feat, "action": torch.as_tensor(step.action),
        "choice": torch.as_tensor(step.choice), "reward": torch.as_tensor(step.reward),
        "n_steps": torch.ones(S, dtype=torch.int64), "next_obs": torch.as_tensor(step.next_obs),
        "next_feat": step.next_feat, "absorbing": torch.zeros(S, dtype=torch.bool),
    }  # fmt: skip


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

    # ALGO LOGIC: the LQR's step extends the pending RL transition (Eq. smdp)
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

    # ALGO LOGIC: an RL action that enters the box starts a pending transition (unless the episode ends here)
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


def lqr_view(learner: Any) -> LqrState:
    return LqrState(**learner.lqr)


class Embedding(NamedTuple):
    """The loop hooks of an LQR embedding (the engine calls them; see module docstring)."""

    on_episode_start: Callable[[CohortState, np.ndarray], None]
    "(state, starting (S,) bool): -LD refits and re-solves; a pending capture transition is dropped"
    store: Callable[[CohortState, StepData], tuple[np.ndarray, dict[str, Tensor]]]
    "(state, step) -> (which seeds add a replay row (S,), the rows): the sMDP store; feeds the LLR memory"
    learn_mask: Callable[[CohortState, np.ndarray, np.ndarray], np.ndarray]
    "(state, obs (S, n), active (S,)) -> (S,) seeds that may run minibatch updates at this step"


# ------------------------------------------------------------------------------------------------
# Building an embedded algorithm from a variant row
# ------------------------------------------------------------------------------------------------


def _test_rngs(lqr: LqrState, llr: dict[str, Tensor], idx: Tensor) -> list[np.random.Generator]:
    """Generators for a test episode's random LQR actions (unsolved -LD seeds): seeded from the seed's own
    refit and memory counters, so they touch no learner stream and do not depend on the cohort."""
    total = llr["total"] if "total" in llr else torch.zeros_like(lqr.attempts)
    return [np.random.default_rng([0x7E57, int(lqr.attempts[s]), int(total[s])]) for s in idx.tolist()]


class _Setting(NamedTuple):
    """What every embedding builder reads: the recipe, the task and their derived constants."""

    recipe: Recipe
    variant: Variant
    task: Task
    device: str
    space: LqrSpace
    discrete: np.ndarray
    "(k, m) the discrete action set"
    low: np.ndarray
    high: np.ndarray
    betas: tuple[float, float]

    def lqr_at(
        self, learner: Any, obs: np.ndarray, rngs: Sequence[np.random.Generator], draw: np.ndarray
    ) -> Tensor:
        """LQR(s) (S, m) at one obs per seed, drawing random actions for unsolved seeds with ``draw``."""
        o = torch.as_tensor(obs, dtype=torch.float64, device=self.device).unsqueeze(1)
        return lqr_actions(lqr_view(learner), o, self.space, rngs, draw).squeeze(1)

    def bundle_lqr(self, bundle: dict[str, Any], obs: np.ndarray) -> Tensor:
        """LQR(s) (S', m) of a test bundle (random from the test generators while unsolved)."""
        lqr = LqrState(bundle["K"], bundle["u_ff"], bundle["solved"], bundle["failures"], bundle["attempts"])
        o = torch.as_tensor(obs, dtype=torch.float64, device=self.device).unsqueeze(1)
        return lqr_actions(lqr, o, self.space, bundle["rngs"], np.ones(len(obs), dtype=bool)).squeeze(1)


def _pick(cand: Tensor, choice: np.ndarray) -> np.ndarray:
    """cand (S, k, m), choice (S,) -> the chosen rows (S, m) f64."""
    rows = torch.arange(len(choice), device=cand.device)
    return cand[rows, torch.as_tensor(choice, device=cand.device)].cpu().numpy().astype(np.float64)


def _capture(base: Algorithm, cx: _Setting) -> Algorithm:
    """-LQR: RL outside the box (its own behaviour, drawing nothing for captured seeds), the LQR inside."""
    task = cx.task

    def act(state: CohortState, obs: np.ndarray, feat: Tensor, active: np.ndarray):
        captured = task.in_capture(obs)  # (S,)
        action, choice = base.act(state, obs, feat, active & ~captured)
        u = cx.lqr_at(state.learner, obs, state.rngs["explore"], active & captured).cpu().numpy()
        return np.where(captured[:, None], u, action), np.where(captured, -1, choice)

    def greedy(bundle: dict[str, Any], obs: np.ndarray, feat: Tensor) -> np.ndarray:
        action = base.greedy(bundle["nets"], obs, feat)
        captured = task.in_capture(obs)
        if not captured.any():
            return action
        return np.where(captured[:, None], cx.bundle_lqr(bundle, obs).cpu().numpy(), action)

    return base._replace(act=act, greedy=greedy)


def _dqn_options(base: Algorithm, cx: _Setting) -> Algorithm:
    """DQN-LQR-A and DQN-LQR-IA: the candidate set gains the LQR option (index k)."""
    recipe, cfg, proto = cx.recipe, cx.recipe.dqn, cx.task.config.protocol
    discrete, device = cx.discrete, cx.device
    k, m = discrete.shape
    dtable = torch.as_tensor(discrete, dtype=torch.float64, device=device)  # (k, m)
    abstract = cx.variant.embedding == "abstract"
    if abstract:
        table = abstract_table(discrete, recipe.embedding.abstract_neutral_action).to(device)  # (k+1, m+1)
        encode = abstract_encoder(cx.low, cx.high, device)
    else:
        encode = dqn.unsigned_encoder(cx.low, cx.high, device)

    def candidates_at(learner: Any, obs: np.ndarray, rngs: Any, active: np.ndarray) -> Tensor:
        """The options at one obs per seed: (S, k+1, m+1) abstract, (S, k+1, m) integrated."""
        S = len(obs)
        if abstract:
            return table.expand(S, *table.shape)
        u = cx.lqr_at(learner, obs, rngs, active)  # (S, m): random for unsolved seeds
        return torch.cat([dtable.expand(S, k, m), u.unsqueeze(1)], dim=1)

    def applied(cand: Tensor, choice: np.ndarray, lqr: Callable[[np.ndarray], np.ndarray]) -> np.ndarray:
        """The action to execute (S, m): abstract option k applies LQR(s); integrated options are actions."""
        if not abstract:
            return _pick(cand, choice)
        out = discrete[np.minimum(choice, k - 1)].copy()
        lqr_pick = choice == k
        if lqr_pick.any():
            out[lqr_pick] = lqr(lqr_pick)[lqr_pick]
        return out

    def target_candidates(learner: Any) -> dqn.Candidates:
        if abstract:
            return lambda next_obs: table.expand(*next_obs.shape[:2], *table.shape)  # (S, B, k+1, m+1)
        lqr = lqr_view(learner)
        return lambda next_obs: integrated_candidates(lqr, next_obs, cx.space, dtable)

    # ALGO LOGIC: epsilon-greedy over every option, the LQR one included
    def act(state: CohortState, obs: np.ndarray, feat: Tensor, active: np.ndarray):
        explore = state.rngs["explore"]
        cand = candidates_at(state.learner, obs, explore, active)
        q = dqn.greedy_q(state.learner.q_net, feat, encode(cand)).cpu().numpy()  # (S, k+1)
        choice = dqn.epsilon_greedy(q, explore, cfg.epsilon, active)
        lqr = lambda pick: cx.lqr_at(state.learner, obs, explore, active & pick).cpu().numpy()  # noqa: E731
        return applied(cand, choice, lqr), choice

    def greedy(bundle: dict[str, Any], obs: np.ndarray, feat: Tensor) -> np.ndarray:
        S = len(obs)
        if abstract:
            cand = table.expand(S, *table.shape)
        else:
            cand = torch.cat([dtable.expand(S, k, m), cx.bundle_lqr(bundle, obs).unsqueeze(1)], dim=1)
        best = (
            torch.argmax(dqn.greedy_q(bundle["nets"], feat, encode(cand)), dim=1).cpu().numpy()
        )  # first max
        return applied(cand, best, lambda pick: cx.bundle_lqr(bundle, obs).cpu().numpy())

    def update(learner: Any, batch: Any, mask: Tensor) -> Tensor:
        if abstract:
            batch = batch._replace(action=table[batch.choice])  # (S, B, m+1): the stored abstract choice
        return dqn.dqn_update(
            learner, batch, mask, candidates=target_candidates(learner), encode=encode, gamma=proto.gamma,
            reward_scale=proto.reward_scale, learning_rate=cfg.learning_rate,
            target_interval=cfg.target_interval, betas=cx.betas, eps=recipe.adam.eps,
        )  # fmt: skip

    input_dim = cx.task.feature_dim + m + (1 if abstract else 0)
    return base._replace(
        init=lambda gens: dqn.dqn_init(input_dim, recipe.network.hidden, gens, device),
        act=act,
        greedy=greedy,
        test_nets=lambda learner, idx: select(learner.q_net, idx),
        update=update,
    )


def _ddpg_integrated(base: Algorithm, cx: _Setting) -> Algorithm:
    """DDPG-LQR-IA: epsilon-greedy by Q between mu(s) and LQR(s), OU noise on the chosen one; the target
    maxes over Q'(s', mu'(s')) and Q'(s', LQR(s'))."""
    recipe, cfg, proto, device = cx.recipe, cx.recipe.ddpg, cx.task.config.protocol, cx.device
    low, high = cx.low, cx.high
    encode = ddpg.signed_encoder(high, device)
    sigma = np.asarray(proto.ou_sigma, dtype=np.float64)

    def q_pair(crit: Params, feat: Tensor, cand: Tensor) -> Tensor:
        """Q(s, mu(s)) and Q(s, LQR(s)): feat (S, f), cand (S, 2, m) -> (S, 2)."""
        with torch.no_grad():
            return critic(crit, feat.unsqueeze(1).expand(-1, 2, -1), encode(cand))

    def act(state: CohortState, obs: np.ndarray, feat: Tensor, active: np.ndarray):
        learner = state.learner
        mu = ddpg.actor_action(learner.actor, feat, low, high)  # (S, m)
        u = cx.lqr_at(learner, obs, state.rngs["explore"], active)  # (S, m) f64
        cand = torch.stack([torch.as_tensor(mu, device=device), u.to(device)], dim=1)  # (S, 2, m)
        q = q_pair(learner.critic, feat, cand).cpu().numpy()
        choice = dqn.epsilon_greedy(q, state.rngs["explore"], cfg.epsilon, active)  # 1: the LQR
        chosen = np.where(choice[:, None] == 1, u.cpu().numpy(), mu)
        state.ou_noise = ddpg.ou_step(state.ou_noise, state.rngs["ou"], cfg.ou_theta, sigma, active)
        return np.clip(chosen + state.ou_noise, low, high), choice

    def greedy(bundle: dict[str, Any], obs: np.ndarray, feat: Tensor) -> np.ndarray:
        nets = bundle["nets"]
        mu = ddpg.actor_action(nets["actor"], feat, low, high)
        u = cx.bundle_lqr(bundle, obs)
        cand = torch.stack([torch.as_tensor(mu, device=device), u.to(device)], dim=1)
        best = torch.argmax(q_pair(nets["critic"], feat, cand), dim=1).cpu().numpy()
        return np.where(best[:, None] == 1, u.cpu().numpy(), mu)

    def update(learner: Any, batch: Any, mask: Tensor) -> Tensor:
        lqr = lqr_view(learner)
        with torch.no_grad():
            mu_next = mlp(learner.actor_target, batch.next_feat, out="tanh").double()  # (S, B, m), [-1, 1]
        mu_next = mu_next * cx.space.high.to(mu_next.device)  # action units (a symmetric range)

        def extra(next_obs: Tensor) -> Tensor:
            # ALGO LOGIC: LQR(s') with the current gains; an unsolved seed repeats mu'(s') (max unchanged)
            u = lqr_actions(lqr, next_obs, cx.space)  # (S, B, m)
            solved = lqr.solved.to(u.device).view(-1, 1, 1)
            return torch.where(solved, u, mu_next).unsqueeze(2)  # (S, B, 1, m)

        return ddpg.ddpg_update(
            learner, batch, mask, encode=encode, gamma=proto.gamma, reward_scale=proto.reward_scale,
            critic_lr=cfg.critic_learning_rate, actor_lr=cfg.actor_learning_rate, tau=cfg.tau,
            target_interval=proto.ddpg_target_interval, extra_candidates=extra, betas=cx.betas,
            eps=recipe.adam.eps,
        )  # fmt: skip

    def test_nets(learner: Any, idx: Tensor) -> dict[str, Params]:
        return {"actor": select(learner.actor, idx), "critic": select(learner.critic, idx)}

    return base._replace(act=act, greedy=greedy, test_nets=test_nets, update=update)


def embed_algorithm(
    base: Algorithm, recipe: Recipe, variant: Variant, task: Task, device: str = "cpu"
) -> tuple[Algorithm, Embedding]:
    """The engine's algorithm for ``variant`` with its LQR embedding, and the embedding's loop hooks.

    ``base`` is the plain DQN or DDPG algorithm of the same recipe and task: the capture embedding reuses its
    behaviour, test policy and update; the abstract and integrated actions replace its candidate sets. The
    learner is the base learner plus ``lqr``, ``llr`` and ``smdp`` tensors (:class:`LqrDqnLearner`,
    :class:`LqrDdpgLearner`); the test policy reads a copy of the gains (``test_nets`` returns a bundle).
    """
    if variant.embedding == "none":
        raise LqrreproError(f"variant {variant.name!r} has no LQR embedding")
    if variant.algorithm == "ddpg" and variant.embedding == "abstract":
        raise LqrreproError("the abstract LQR action needs a discrete action set (DQN); DDPG cannot use it")
    cx = _Setting(
        recipe=recipe, variant=variant, task=task, device=device, space=lqr_space(task),
        discrete=np.array(task.discrete_actions), low=np.array(task.action_low),
        high=np.array(task.action_high),
        betas=(recipe.adam.beta1, recipe.adam.beta2),
    )  # fmt: skip
    n, m, f = task.obs_dim, task.action_dim, task.feature_dim
    known = known_model_lqr(task)
    ld_cfg = recipe.learned_dynamics
    learned = variant.learned_dynamics
    capture = variant.embedding == "capture"
    wrapping = np.array(OBS_WRAPPING[task.name])
    gamma, absorbing_end = task.config.protocol.gamma, recipe.embedding.capture_terminal_absorbing
    k = cx.discrete.shape[0]
    lqr_index = {"capture": -1, "abstract": k, "integrated": k if variant.algorithm == "dqn" else 1}
    "the choice value that means 'the LQR option was chosen' (capture: the LQR acts while captured)"

    if capture:
        algo = _capture(base, cx)
    elif variant.algorithm == "dqn":
        algo = _dqn_options(base, cx)
    else:
        algo = _ddpg_integrated(base, cx)

    def init(gens: Sequence[torch.Generator]) -> Any:
        inner = inner_init(gens)
        cls = LqrDqnLearner if variant.algorithm == "dqn" else LqrDdpgLearner
        S = len(gens)
        return cls(
            **{fl.name: getattr(inner, fl.name) for fl in dataclasses.fields(inner)},
            lqr=lqr_tensors(S, n, m, None if learned else known),
            llr=llr_tensors(S, n, m, ld_cfg.memory) if learned else {},
            smdp=smdp_tensors(S, n, f, m) if capture else {},
        )

    def test_nets(learner: Any, idx: Tensor) -> dict[str, Any]:
        cpu = idx.cpu()
        lqr = lqr_view(learner)
        return {  # the first value is (S', ...): the engine reads the test batch size from it
            "K": lqr.K[cpu].clone(), "u_ff": lqr.u_ff[cpu].clone(), "solved": lqr.solved[cpu].clone(),
            "failures": lqr.failures[cpu].clone(), "attempts": lqr.attempts[cpu].clone(),
            "rngs": _test_rngs(lqr, learner.llr, cpu), "nets": inner_test_nets(learner, idx),
        }  # fmt: skip

    inner_init, inner_test_nets = algo.init, algo.test_nets
    algo = algo._replace(init=init, test_nets=test_nets)

    # ---- the loop hooks -----------------------------------------------------------------------------------

    def on_episode_start(state: CohortState, starting: np.ndarray) -> None:
        learner = state.learner
        if capture:  # defensive: an episode end has already flushed it
            learner.smdp["pending"][torch.as_tensor(np.flatnonzero(starting), dtype=torch.int64)] = False
        if not learned:
            return
        results = refit_lqr(lqr_view(learner), learner.llr, np.flatnonzero(starting), task, ld_cfg, known)
        for s, res in results.items():
            diag = state.diagnostics[s]
            diag.setdefault("resolve_learning_steps", []).append(int(state.learning_steps[s]))
            diag.setdefault("gain_distance", []).append(res.gain_distance)
            diag["lqr_failures"] = int(learner.lqr["failures"][s])
            diag["lqr_attempts"] = int(learner.lqr["attempts"][s])

    def store(state: CohortState, step: StepData) -> tuple[np.ndarray, dict[str, Tensor]]:
        learner = state.learner
        captured = task.in_capture(step.obs)
        if capture:
            next_captured = task.in_capture(step.next_obs)
            mask, rows = smdp_step(learner.smdp, step, captured, next_captured, gamma, absorbing_end)
        else:
            mask, rows = step.active, plain_rows(step)
        if learned:  # every primitive learning step, with the action applied (GRL's sMDP master predictor)
            llr_add(learner.llr, step.active, step.obs, step.action, step.next_obs, wrapping)
        lqr_acted = captured if capture else step.choice == lqr_index[variant.embedding]
        for s in np.flatnonzero(step.active):
            diag = state.diagnostics[s]
            diag["steps"] = diag.get("steps", 0) + 1
            diag["lqr_steps"] = diag.get("lqr_steps", 0) + int(lqr_acted[s])
            diag["lqr_share"] = diag["lqr_steps"] / diag["steps"]
        return mask, rows

    def learn_mask(state: CohortState, obs: np.ndarray, active: np.ndarray) -> np.ndarray:
        return capture_learn_mask(active, task.in_capture(obs)) if capture else active

    return algo, Embedding(on_episode_start=on_episode_start, store=store, learn_mask=learn_mask)

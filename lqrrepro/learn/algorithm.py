"""The seam between the cohort loop and what it trains: the values that cross it, and nothing else.

The loop (:mod:`lqrrepro.learn.cohort`) knows four things about a variant, all defined here:

- :class:`Algorithm`: how DQN or DDPG initialises, acts, acts greedily in tests and updates
  (:class:`lqrrepro.learn.dqn.Dqn`, :class:`lqrrepro.learn.ddpg.Ddpg`; an embedding wraps one in a
  :class:`Wrapper` that overrides what it changes);
- :class:`LoopHooks`: what an LQR embedding adds to the loop, namely what the replay memory stores
  and which seeds learn at a step, plus a refit at an episode start (:mod:`lqrrepro.learn.embed`);
  :class:`NoEmbedding` is the plain one (store the one-step transitions, every active seed learns);
- :class:`CohortState`: all loop state with a leading seed axis (a checkpoint of seed s is its slice);
- :class:`StepData`: one control step of every seed, the input of the store hook.

The third seam of an embedding, the candidate actions at a state, lives inside the algorithm it
changes (``dqn.Options``, ``ddpg.Options``). Nothing here imports an algorithm or an embedding.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, ClassVar, NamedTuple, Protocol, TypedDict

import numpy as np
import torch
from torch import Tensor

from lqrrepro.learn.nets import Params
from lqrrepro.learn.optim import AdamState
from lqrrepro.learn.replay import Replay, Transitions

if TYPE_CHECKING:
    from lqrrepro.envs import Task
    from lqrrepro.recipe import Recipe

STREAMS = ("starts", "explore", "ou", "replay")
"the numpy streams of one run (the init stream is a torch.Generator)"


def seed_streams(variant: str, env: str, seed: int) -> tuple[torch.Generator, dict[str, np.random.Generator]]:
    """The init generator and the numpy streams of one run, from ``(variant, env, seed)`` only."""
    digest = hashlib.sha256(f"lqrrepro/{variant}/{env}/{seed}".encode()).digest()
    root = np.random.SeedSequence(int.from_bytes(digest[:16], "little"))
    init_seq, *children = root.spawn(1 + len(STREAMS))
    init = torch.Generator().manual_seed(int(init_seq.generate_state(1, np.uint64)[0]))
    return init, {
        name: np.random.Generator(np.random.PCG64(c)) for name, c in zip(STREAMS, children, strict=True)
    }


# ------------------------------------------------------------------------------------------------
# The learner and the test policy
# ------------------------------------------------------------------------------------------------


class Learner(Protocol):
    """A dataclass of (S, ...) tensors: networks, targets, Adam moments, counters (``DqnLearner``,
    ``DdpgLearner`` and the embedded learners that extend them)."""

    __dataclass_fields__: ClassVar[dict[str, dataclasses.Field]]
    updates: Tensor
    "(S,) int64 minibatch updates done per seed"


def learner_tensors(learner: Learner) -> dict[str, Tensor]:
    """Flat view ``'field/key'`` -> the learner's (S, ...) tensors (the same objects, not copies)."""
    out: dict[str, Tensor] = {}
    for f in dataclasses.fields(learner):
        value = getattr(learner, f.name)
        if isinstance(value, AdamState):
            out.update({f"{f.name}/m/{k}": t for k, t in value.m.items()})
            out.update({f"{f.name}/v/{k}": t for k, t in value.v.items()})
            out[f"{f.name}/step"] = value.step
        elif isinstance(value, dict):
            out.update({f"{f.name}/{k}": t for k, t in value.items()})
        else:
            out[f.name] = value
    return out


class TestPolicy(NamedTuple):
    """What a greedy test episode reads: copies of a seed subset's networks (and LQR gains), S' seeds."""

    __test__ = False  # not a pytest class

    nets: dict[str, Params]
    "role -> (S', ...) parameters: ``q_net`` (DQN) or ``actor`` and ``critic`` (DDPG)"
    lqr: dict[str, Tensor] | None = None
    "the LQR gains of an embedding (``embed.LqrState`` fields), None without one"
    rngs: list[np.random.Generator] | None = None
    "the test's own generators for random LQR actions of unsolved seeds"

    @property
    def size(self) -> int:
        """S', the number of seeds tested."""
        net = next(iter(self.nets.values()))
        return next(iter(net.values())).shape[0]


class Algorithm(Protocol):
    """What the loop needs from DQN or DDPG (with an embedding's candidate sets built in): ``dqn.Dqn``,
    ``ddpg.Ddpg``, and the embeddings' :class:`Wrapper` s around them (``lqrrepro.learn.embed``)."""

    warmup: int
    "transitions in a seed's memory before its first update"

    def init(self, generators: Sequence[torch.Generator]) -> Learner:
        """One init generator per seed -> the learner."""
        ...

    def act(
        self, state: CohortState, obs: np.ndarray, feat: Tensor, active: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """(state, obs (S, n), feat (S, f), active (S,)) -> (applied action (S, m) f64, choice (S,) int64).

        Draws from the seeds' own streams (``state.rngs``) for ``active`` seeds only."""
        ...

    def greedy(self, policy: TestPolicy, obs: np.ndarray, feat: Tensor) -> np.ndarray:
        """(test policy of S' seeds, obs (S', n), feat (S', f)) -> greedy action (S', m): no learner
        randomness."""
        ...

    def test_nets(self, learner: Learner, idx: Tensor) -> TestPolicy:
        """(learner, seed index (S',)) -> copies of what the test policy reads."""
        ...

    def update(self, learner: Learner, batch: Transitions, mask: Tensor) -> Tensor:
        """(learner, minibatch (S, B, ...), mask (S,)) -> loss (S,); seeds outside ``mask`` stay
        bit-identical."""
        ...


class Wrapper:
    """An algorithm that hands every call to ``inner``: an embedding subclasses it and overrides only
    what it changes (as Gymnasium's ``Wrapper`` does for an environment)."""

    def __init__(self, inner: Algorithm) -> None:
        self.inner = inner
        self.warmup = inner.warmup

    def init(self, generators: Sequence[torch.Generator]) -> Learner:
        return self.inner.init(generators)

    def act(
        self, state: CohortState, obs: np.ndarray, feat: Tensor, active: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        return self.inner.act(state, obs, feat, active)

    def greedy(self, policy: TestPolicy, obs: np.ndarray, feat: Tensor) -> np.ndarray:
        return self.inner.greedy(policy, obs, feat)

    def test_nets(self, learner: Learner, idx: Tensor) -> TestPolicy:
        return self.inner.test_nets(learner, idx)

    def update(self, learner: Learner, batch: Transitions, mask: Tensor) -> Tensor:
        return self.inner.update(learner, batch, mask)


# ------------------------------------------------------------------------------------------------
# The cohort state: everything the loop carries, with a leading seed axis
# ------------------------------------------------------------------------------------------------


LastTest = TypedDict(
    "LastTest", {"test_index": int, "written": bool, "return": float, "trace": dict[str, list]}
)
"""A seed's latest test episode, kept (and checkpointed) until its trace is written: ``written`` says it is
in the sink already; ``return`` is what progress shows."""


Diagnostics = dict[str, int | float | list[int] | list[float] | list[float | None]]
"per seed: an embedding's counters (share of LQR steps, refits), written when the run ends"


@dataclass
class CohortState:
    """All loop state of a cohort. A checkpoint of seed s is this value's slice ``[s]``."""

    seeds: list[int]
    learner: Learner
    replay: Replay
    rngs: dict[str, list[np.random.Generator]]
    "stream -> one generator per seed"
    env_state: np.ndarray
    "(S, ns) current internal state of the learning episode"
    ou_noise: np.ndarray
    "(S, m) OU noise state (DDPG)"
    ep_step: np.ndarray
    "(S,) int64 steps into the current learning episode; 0: the next episode has not started"
    learning_steps: np.ndarray
    "(S,) int64"
    learning_episodes: np.ndarray
    "(S,) int64"
    tests_done: np.ndarray
    "(S,) int64 test episodes run so far (the next test_index)"
    tested_at: np.ndarray
    "(S,) int64 learning_steps at the last test (-1: none yet)"
    finished: np.ndarray
    "(S,) bool"
    wall_time: np.ndarray
    "(S,) float64 seconds spent on the run, summed over resumes"
    ep_return: np.ndarray
    """(S,) float64 the current learning episode's rewards summed so far (NaN: it began before a resume
    from a checkpoint that did not keep it)"""
    last_trace: list[LastTest | None] = field(default_factory=list)
    "per seed: its latest test episode"
    diagnostics: list[Diagnostics] = field(default_factory=list)

    COUNTERS: ClassVar[tuple[str, ...]] = (
        "ep_step", "learning_steps", "learning_episodes", "tests_done", "tested_at", "finished", "wall_time",
        "ep_return",
    )  # fmt: skip
    "the per-seed (S,) counters, in one place: checkpoints save and restore exactly these"
    LATER_COUNTERS: ClassVar[dict[str, float]] = {"ep_return": math.nan}
    "counters added after checkpoints were first written: the value a checkpoint without one restores"


def new_cohort_state(
    algo: Algorithm, task: Task, recipe: Recipe, variant: str, env: str, seeds: Sequence[int], device: str
) -> CohortState:
    """A fresh cohort: every seed initialised from its own streams."""
    inits, streams = zip(*(seed_streams(variant, env, s) for s in seeds), strict=True)
    S = len(seeds)
    return CohortState(
        seeds=list(seeds),
        learner=algo.init(list(inits)),
        replay=Replay.empty(
            S, task.obs_dim, task.feature_dim, task.action_dim, recipe.replay.capacity, device
        ),
        rngs={name: [st[name] for st in streams] for name in STREAMS},
        env_state=np.zeros((S, task.state_dim)),
        ou_noise=np.zeros((S, task.action_dim)),
        ep_step=np.zeros(S, dtype=np.int64),
        learning_steps=np.zeros(S, dtype=np.int64),
        learning_episodes=np.zeros(S, dtype=np.int64),
        tests_done=np.zeros(S, dtype=np.int64),
        tested_at=np.full(S, -1, dtype=np.int64),
        finished=np.zeros(S, dtype=bool),
        wall_time=np.zeros(S),
        ep_return=np.zeros(S),
        last_trace=[None] * S,
        diagnostics=[{} for _ in range(S)],
    )


# ------------------------------------------------------------------------------------------------
# One step of every seed, and what an embedding does with it
# ------------------------------------------------------------------------------------------------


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
    """The replay rows of ordinary one-step transitions (n_steps 1, never absorbing: no task has such
    states; a timeout or the flyer's exit bootstraps)."""
    S = len(step.active)
    return {
        "obs": torch.as_tensor(step.obs), "feat": step.feat, "action": torch.as_tensor(step.action),
        "choice": torch.as_tensor(step.choice), "reward": torch.as_tensor(step.reward),
        "n_steps": torch.ones(S, dtype=torch.int64), "next_obs": torch.as_tensor(step.next_obs),
        "next_feat": step.next_feat, "absorbing": torch.zeros(S, dtype=torch.bool),
    }  # fmt: skip


class LoopHooks(Protocol):
    """What an LQR embedding changes in the loop besides the candidate sets (architecture: the replay
    memory's contents and the update mask), plus its refit at a learning-episode start."""

    def on_episode_start(self, state: CohortState, starting: np.ndarray) -> None:
        """starting (S,) bool: the seeds whose learning episode starts now (their start state is drawn)."""
        ...

    def store(self, state: CohortState, step: StepData) -> tuple[np.ndarray, dict[str, Tensor]]:
        """-> (which seeds add a replay row (S,) bool, the rows)."""
        ...

    def learn_mask(self, state: CohortState, obs: np.ndarray, active: np.ndarray) -> np.ndarray:
        """-> (S,) bool the seeds that may run minibatch updates at this step (before the warm-up)."""
        ...


class NoEmbedding:
    """Plain DQN and DDPG: store every one-step transition, every active seed learns, no refit."""

    def on_episode_start(self, state: CohortState, starting: np.ndarray) -> None:
        pass

    def store(self, state: CohortState, step: StepData) -> tuple[np.ndarray, dict[str, Tensor]]:
        return step.active, plain_rows(step)

    def learn_mask(self, state: CohortState, obs: np.ndarray, active: np.ndarray) -> np.ndarray:
        return active

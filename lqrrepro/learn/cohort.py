"""Train S seeds of one (recipe, variant, task) in lockstep: the paper's protocol, resumable bit for bit.

The loop (one iteration = one control step of every unfinished seed), per seed:

1. at a learning-episode start: draw the start state from the seed's ``starts`` stream, reset OU noise;
2. act (epsilon-greedy over the candidate set, or mu(s) + OU noise), step the task, store the
   transition (the applied action; a timeout or the flyer's exit is *not* absorbing: it bootstraps);
3. if the seed's memory holds at least ``warmup_transitions``: ``updates_per_step`` minibatches of
   ``batch_size`` (GRL's replay loop; skipped warm-up updates are not caught up). The update mask is
   per seed: a seed that must not learn keeps every learner tensor bit-identical;
4. at an episode end (timeout or termination): after every ``test_interval``-th learning episode, a
   greedy test episode from the test start, run as a separate rollout on copies of the networks. It
   draws no random numbers, touches no learner state and is not learning time;
5. when the run length is reached (learning episodes or learning steps), a final test episode if the
   last test was not just run, then the seed is finished.

Randomness: every seed has its own streams (``init``, ``starts``, ``explore``, ``ou``, ``replay``) derived
from ``(variant, env, seed)`` alone, so a run's results do not depend on its cohort.

Checkpoints: ``checkpoint_dir/<recipe.run_key(variant, env, seed)>.pt``, one file per run, holding the
complete learner state of that seed (see :func:`seed_checkpoint`), written atomically at step
boundaries after an episode end once ``checkpoint_interval_s`` has passed, when ``should_stop()``
becomes true, and when the run finishes.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import torch
from torch import Tensor

from lqrrepro.envs import Task, make_task
from lqrrepro.errors import LqrreproError
from lqrrepro.learn import ddpg, dqn
from lqrrepro.learn.nets import Params, select
from lqrrepro.learn.optim import AdamState
from lqrrepro.learn.replay import Replay
from lqrrepro.learn.sink import JsonlSink, ListSink, NullSink, Sink, TestRecord
from lqrrepro.learn.variants import Variant, parse_variant
from lqrrepro.recipe import Recipe

__all__ = [
    "CHECKPOINT_FORMAT",
    "CohortProgress",
    "CohortResult",
    "CohortState",
    "JsonlSink",
    "ListSink",
    "NullSink",
    "Sink",
    "TestRecord",
    "seed_streams",
    "train_cohort",
]

CHECKPOINT_FORMAT = 1
STREAMS = ("starts", "explore", "ou", "replay")


# ------------------------------------------------------------------------------------------------
# Random streams
# ------------------------------------------------------------------------------------------------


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
# The algorithm behind a variant: four functions over the cohort state
# ------------------------------------------------------------------------------------------------


class Algorithm(NamedTuple):
    """What the loop needs from DQN or DDPG. Embeddings (issue 4) wrap these."""

    init: Callable[[Sequence[torch.Generator]], Any]
    "generators -> learner (DqnLearner | DdpgLearner)"
    act: Callable[[CohortState, np.ndarray, Tensor, np.ndarray], tuple[np.ndarray, np.ndarray]]
    "(state, obs (S, n), feat (S, f), active (S,)) -> (applied action (S, m), choice (S,))"
    greedy: Callable[[Any, np.ndarray, Tensor], np.ndarray]
    "(networks of a seed subset, obs, feat) -> greedy action (S', m): the test policy, no randomness"
    test_nets: Callable[[Any, Tensor], Any]
    "(learner, seed index (S',)) -> copies of the networks the test policy reads"
    update: Callable[[Any, Any, Tensor], Tensor]
    "(learner, minibatch, mask (S,)) -> loss (S,)"
    warmup: int
    "transitions in a seed's memory before its first update"


def make_algorithm(recipe: Recipe, variant: Variant, task: Task, device: str) -> Algorithm:
    """DQN or DDPG with the recipe's hyper-parameters on ``task``."""
    proto = task.config.protocol
    hidden = recipe.network.hidden
    betas = (recipe.adam.beta1, recipe.adam.beta2)
    low, high = np.asarray(task.action_low), np.asarray(task.action_high)
    if variant.algorithm == "dqn":
        cfg = recipe.dqn
        candidates = dqn.discrete_candidates(np.asarray(task.discrete_actions), device)
        encode = dqn.unsigned_encoder(low, high, device)

        def act(state: CohortState, obs: np.ndarray, feat: Tensor, active: np.ndarray):
            cand = candidates(torch.as_tensor(obs, device=device).unsqueeze(1)).squeeze(1)  # (S, k, m)
            q = dqn.greedy_q(state.learner.q_net, feat, encode(cand)).cpu().numpy()  # (S, k)
            choice = dqn.epsilon_greedy(q, state.rngs["explore"], cfg.epsilon, active)
            action = cand[torch.arange(len(choice), device=device), torch.as_tensor(choice, device=device)]
            return action.cpu().numpy().astype(np.float64), choice

        def greedy(q_net: Params, obs: np.ndarray, feat: Tensor) -> np.ndarray:
            cand = candidates(torch.as_tensor(obs, device=device).unsqueeze(1)).squeeze(1)  # (S', k, m)
            q = dqn.greedy_q(q_net, feat, encode(cand))  # (S', k)
            best = torch.argmax(q, dim=1)  # first maximum: no random tie-break in tests
            return cand[torch.arange(len(best), device=device), best].cpu().numpy().astype(np.float64)

        def update(learner: dqn.DqnLearner, batch, mask: Tensor) -> Tensor:
            return dqn.dqn_update(
                learner, batch, mask, candidates=candidates, encode=encode, gamma=proto.gamma,
                reward_scale=proto.reward_scale, learning_rate=cfg.learning_rate,
                target_interval=cfg.target_interval, betas=betas, eps=recipe.adam.eps,
            )  # fmt: skip

        input_dim = task.feature_dim + task.action_dim
        return Algorithm(
            init=lambda gens: dqn.dqn_init(input_dim, hidden, gens, device),
            act=act,
            greedy=greedy,
            test_nets=lambda learner, idx: select(learner.q_net, idx),
            update=update,
            warmup=cfg.warmup_transitions,
        )

    cfg_d = recipe.ddpg
    encode_d = ddpg.signed_encoder(high, device)
    sigma = np.asarray(proto.ou_sigma, dtype=np.float64)

    def act_d(state: CohortState, obs: np.ndarray, feat: Tensor, active: np.ndarray):
        mu = ddpg.actor_action(state.learner.actor, feat, low, high)  # (S, m)
        state.ou_noise = ddpg.ou_step(state.ou_noise, state.rngs["ou"], cfg_d.ou_theta, sigma, active)
        return np.clip(mu + state.ou_noise, low, high), np.zeros(len(mu), dtype=np.int64)

    def update_d(learner: ddpg.DdpgLearner, batch, mask: Tensor) -> Tensor:
        return ddpg.ddpg_update(
            learner, batch, mask, encode=encode_d, gamma=proto.gamma, reward_scale=proto.reward_scale,
            critic_lr=cfg_d.critic_learning_rate, actor_lr=cfg_d.actor_learning_rate, tau=cfg_d.tau,
            target_interval=proto.ddpg_target_interval, betas=betas, eps=recipe.adam.eps,
        )  # fmt: skip

    return Algorithm(
        init=lambda gens: ddpg.ddpg_init(
            task.feature_dim,
            task.action_dim,
            hidden,
            gens,
            device,
            target_init=cfg_d.target_init,
            tau=cfg_d.tau,
        ),
        act=act_d,
        greedy=lambda actor, obs, feat: ddpg.actor_action(actor, feat, low, high),
        test_nets=lambda learner, idx: select(learner.actor, idx),
        update=update_d,
        warmup=cfg_d.warmup_transitions,
    )


def build_algorithm(recipe: Recipe, variant: Variant, task: Task, device: str) -> tuple[Algorithm, Any]:
    """The variant's algorithm and its loop hooks (None for plain DQN and DDPG).

    An LQR embedding (``lqrrepro.learn.embed``) wraps the plain algorithm and adds three hooks, called by
    the loop: ``on_episode_start(state, starting)``, ``store(state, step) -> (add (S,), rows)`` and
    ``learn_mask(state, obs, active) -> (S,)``.
    """
    base = make_algorithm(recipe, variant, task, device)
    if variant.embedding == "none":
        return base, None
    from lqrrepro.learn.embed import embed_algorithm  # imported only when an embedding is used

    return embed_algorithm(base, recipe, variant, task, device)


def plain_rows(
    obs: np.ndarray,
    feat: Tensor,
    action: np.ndarray,
    choice: np.ndarray,
    reward: np.ndarray,
    next_obs: np.ndarray,
    next_feat: Tensor,
) -> dict[str, Tensor]:
    """Replay rows of ordinary one-step transitions: n_steps 1, never absorbing (no task has such states)."""
    S = len(obs)
    return {
        "obs": torch.as_tensor(obs), "feat": feat, "action": torch.as_tensor(action),
        "choice": torch.as_tensor(choice), "reward": torch.as_tensor(reward),
        "n_steps": torch.ones(S, dtype=torch.int64), "next_obs": torch.as_tensor(next_obs),
        "next_feat": next_feat, "absorbing": torch.zeros(S, dtype=torch.bool),
    }  # fmt: skip


# ------------------------------------------------------------------------------------------------
# The cohort state: everything the loop carries, with a leading seed axis
# ------------------------------------------------------------------------------------------------


@dataclass
class CohortState:
    """All loop state of a cohort. A checkpoint of seed s is this value's slice ``[s]``."""

    seeds: list[int]
    learner: Any
    "DqnLearner | DdpgLearner: networks, targets, Adam moments, update counts"
    replay: Replay
    rngs: dict[str, list[np.random.Generator]]
    "stream -> one generator per seed"
    env_state: np.ndarray
    "(S, ns) current internal state of the learning episode"
    ep_step: np.ndarray
    "(S,) int64 steps into the current learning episode; 0: the next episode has not started"
    ou_noise: np.ndarray
    "(S, m) OU noise state (DDPG)"
    learning_steps: np.ndarray
    learning_episodes: np.ndarray
    tests_done: np.ndarray
    "(S,) int64 test episodes run so far (the next test_index)"
    tested_at: np.ndarray
    "(S,) int64 learning_steps at the last test (-1: none yet)"
    finished: np.ndarray
    "(S,) bool"
    wall_time: np.ndarray
    "(S,) float64 seconds spent on the run, summed over resumes"
    last_trace: list[dict[str, Any] | None] = field(default_factory=list)
    "per seed: {'test_index', 'written', 'trace'} of its latest test episode"
    diagnostics: list[dict[str, Any]] = field(default_factory=list)


def _learner_tensors(learner: Any) -> dict[str, Tensor]:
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


def learner_snapshot(learner: Any) -> dict[str, Tensor]:
    """Copies of every learner tensor (for tests: compare before and after)."""
    return {k: t.detach().clone() for k, t in _learner_tensors(learner).items()}


# ------------------------------------------------------------------------------------------------
# Checkpoints
# ------------------------------------------------------------------------------------------------


def checkpoint_path(checkpoint_dir: str | Path, recipe: Recipe, variant: str, env: str, seed: int) -> Path:
    return Path(checkpoint_dir) / f"{recipe.run_key(variant, env, seed)}.pt"


def seed_checkpoint(state: CohortState, s: int, run_key: str, variant: str, env: str) -> dict[str, Any]:
    """The complete state of seed slot ``s`` as plain tensors and Python values.

    Layout: ``format``, ``run_key``, ``variant``, ``env``, ``seed``; ``learner`` (``'q_net/w0'``,
    ``'adam/m/w0'``, ``'updates'``, ... each the seed's slice); ``replay`` (its valid rows and ``total``);
    ``rng`` (numpy bit-generator states per stream); ``env_state``, ``ou_noise``; counters
    ``ep_step``, ``learning_steps``, ``learning_episodes``, ``tests_done``, ``tested_at``, ``finished``,
    ``wall_time``; ``last_trace``, ``diagnostics``.
    """
    return {
        "format": CHECKPOINT_FORMAT,
        "run_key": run_key,
        "variant": variant,
        "env": env,
        "seed": state.seeds[s],
        "learner": {k: t[s].detach().cpu().clone() for k, t in _learner_tensors(state.learner).items()},
        "replay": state.replay.seed_state(s),
        "rng": {name: gens[s].bit_generator.state for name, gens in state.rngs.items()},
        "env_state": torch.from_numpy(state.env_state[s].copy()),
        "ou_noise": torch.from_numpy(state.ou_noise[s].copy()),
        "ep_step": int(state.ep_step[s]),
        "learning_steps": int(state.learning_steps[s]),
        "learning_episodes": int(state.learning_episodes[s]),
        "tests_done": int(state.tests_done[s]),
        "tested_at": int(state.tested_at[s]),
        "finished": bool(state.finished[s]),
        "wall_time": float(state.wall_time[s]),
        "last_trace": state.last_trace[s],
        "diagnostics": state.diagnostics[s],
    }


def write_atomic(obj: Any, path: Path) -> None:
    """torch.save to a temporary file, fsync, rename over ``path``, fsync the directory.

    The bytes are made in memory first, so a full disk shows as an ``OSError`` (ENOSPC) of the write,
    not as torch's error; the temporary file is removed then and ``path`` keeps its last good content.
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    buf = io.BytesIO()
    torch.save(obj, buf)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with tmp.open("wb") as f:
            f.write(buf.getbuffer())
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    try:
        fd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
    except OSError:
        pass


def _restore_seed(state: CohortState, s: int, ckpt: dict[str, Any], run_key: str) -> None:
    """Check ``ckpt`` against slot s and copy it in; raises ValueError if incompatible.

    The replay memory is not copied here: the caller rebuilds the cohort memory from all seeds at once.
    """
    if ckpt.get("format") != CHECKPOINT_FORMAT:
        raise ValueError(f"checkpoint format {ckpt.get('format')!r}, expected {CHECKPOINT_FORMAT}")
    if ckpt.get("run_key") != run_key:
        raise ValueError("checkpoint belongs to another recipe, variant, task or seed")
    tensors = _learner_tensors(state.learner)
    saved = ckpt["learner"]
    if set(saved) != set(tensors):
        raise ValueError("checkpoint learner tensors do not match this algorithm")
    for k, t in tensors.items():
        if tuple(saved[k].shape) != tuple(t.shape[1:]) or saved[k].dtype != t.dtype:
            raise ValueError(
                f"checkpoint tensor {k} has shape {tuple(saved[k].shape)}, expected {tuple(t.shape[1:])}"
            )
    if tuple(ckpt["env_state"].shape) != state.env_state.shape[1:]:
        raise ValueError("checkpoint env state has the wrong shape")
    rngs = {name: np.random.Generator(np.random.PCG64()) for name in state.rngs}
    for name, g in rngs.items():
        g.bit_generator.state = ckpt["rng"][name]
    # every check passed: copy in
    with torch.no_grad():
        for k, t in tensors.items():
            t[s] = saved[k].to(t.device)
    for name, g in rngs.items():
        state.rngs[name][s] = g
    state.env_state[s] = ckpt["env_state"].numpy()
    state.ou_noise[s] = ckpt["ou_noise"].numpy()
    for name in (
        "ep_step",
        "learning_steps",
        "learning_episodes",
        "tests_done",
        "tested_at",
        "finished",
        "wall_time",
    ):
        getattr(state, name)[s] = ckpt[name]
    state.last_trace[s] = ckpt["last_trace"]
    state.diagnostics[s] = ckpt["diagnostics"]


# ------------------------------------------------------------------------------------------------
# Results and progress
# ------------------------------------------------------------------------------------------------


@dataclass
class CohortResult:
    finished: dict[int, bool]
    "seed -> reached its run length"
    resumed: dict[int, bool]
    "seed -> continued from a checkpoint"
    warnings: list[str] = field(default_factory=list)
    "checkpoints that could not be used (the run restarted from scratch) or written, and why"
    last_return: dict[int, float] = field(default_factory=dict)
    "seed -> return of its latest test episode (nan if none)"


class CohortProgress(NamedTuple):
    seeds: list[int]
    learning_steps: np.ndarray
    "(S,) int64"
    run_steps: int
    "expected learning steps of a run (episodes x steps per episode for episode-limited runs)"
    learning_time: np.ndarray
    "(S,) seconds"
    last_return: np.ndarray
    "(S,) latest test return per seed (nan if none yet)"
    finished: np.ndarray


# ------------------------------------------------------------------------------------------------
# Test episodes
# ------------------------------------------------------------------------------------------------


def run_test_episodes(
    algo: Algorithm, task: Task, nets: Any, device: str, n_seeds: int | None = None
) -> list[dict[str, Any]]:
    """Greedy episodes from the test start for ``n_seeds`` seeds with the given networks (copies).

    ``nets`` is what ``algo.test_nets`` returned; ``n_seeds`` defaults to the leading size of its first
    tensor. Returns per seed ``{"return", "steps", "jerk", "trace": {"obs", "action", "reward"}}``.
    """
    x = task.test_start(n_seeds if n_seeds is not None else _batch_size(nets))  # (S', ns)
    S = x.shape[0]
    alive = np.ones(S, dtype=bool)
    ret = np.zeros(S)
    jerk = np.zeros(S)
    steps = np.zeros(S, dtype=np.int64)
    prev = None
    traces = [{"obs": [], "action": [], "reward": []} for _ in range(S)]
    for t in range(task.steps_per_episode):
        obs = task.observe(x)  # (S', n)
        feat = torch.as_tensor(task.features(obs), dtype=torch.float32, device=device)
        action = algo.greedy(nets, obs, feat)  # (S', m)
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


def _batch_size(nets: Any) -> int:
    return next(iter(nets.values())).shape[0]


# ------------------------------------------------------------------------------------------------
# The loop
# ------------------------------------------------------------------------------------------------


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
        ep_step=np.zeros(S, dtype=np.int64),
        ou_noise=np.zeros((S, task.action_dim)),
        learning_steps=np.zeros(S, dtype=np.int64),
        learning_episodes=np.zeros(S, dtype=np.int64),
        tests_done=np.zeros(S, dtype=np.int64),
        tested_at=np.full(S, -1, dtype=np.int64),
        finished=np.zeros(S, dtype=bool),
        wall_time=np.zeros(S),
        last_trace=[None] * S,
        diagnostics=[{} for _ in range(S)],
    )


def train_cohort(
    recipe: Recipe,
    variant: str,
    env: str,
    seeds: Sequence[int],
    sink: Sink,
    *,
    checkpoint_dir: str | Path | None = None,
    device: str = "cpu",
    should_stop: Callable[[], bool] | None = None,
    on_progress: Callable[[CohortProgress], None] | None = None,
    checkpoint_interval_s: float | None = None,
    on_warning: Callable[[str], None] | None = None,
    clock: Callable[[], float] = time.monotonic,
) -> CohortResult:
    """Train ``seeds`` of (recipe, variant, env) in lockstep; see the module docstring.

    Resumes each seed from ``checkpoint_dir/<run_key>.pt`` if present (a corrupt or incompatible file
    is reported through ``on_warning`` and in ``CohortResult.warnings``, and that run starts over).
    Returns when every seed has finished or ``should_stop()`` became true (after checkpointing).
    """
    # Denormals flushed to zero, as TF1's CPU executor did: tiny Adam moments otherwise cost 10x time.
    # The flag is process-wide CPU state, so it is switched back off for the caller afterwards.
    torch.set_flush_denormal(True)
    try:
        return _train_cohort(
            recipe,
            variant,
            env,
            seeds,
            sink,
            checkpoint_dir=checkpoint_dir,
            device=device,
            should_stop=should_stop,
            on_progress=on_progress,
            checkpoint_interval_s=checkpoint_interval_s,
            on_warning=on_warning,
            clock=clock,
        )
    finally:
        torch.set_flush_denormal(False)


def _train_cohort(
    recipe: Recipe,
    variant: str,
    env: str,
    seeds: Sequence[int],
    sink: Sink,
    *,
    checkpoint_dir: str | Path | None,
    device: str,
    should_stop: Callable[[], bool] | None,
    on_progress: Callable[[CohortProgress], None] | None,
    checkpoint_interval_s: float | None,
    on_warning: Callable[[str], None] | None,
    clock: Callable[[], float],
) -> CohortResult:
    v = parse_variant(variant)
    variant = v.name
    if not seeds or len(set(seeds)) != len(seeds):
        raise LqrreproError(f"seeds must be distinct and at least one; found {list(seeds)}")
    task = make_task(recipe, env)
    proto = task.config.protocol
    shared = recipe.protocol
    interval_s = shared.checkpoint_interval_s if checkpoint_interval_s is None else checkpoint_interval_s
    if proto.learning_episodes > 0:
        limit_episodes, limit_steps = proto.learning_episodes, 0
        run_steps = proto.learning_episodes * task.steps_per_episode
    elif proto.learning_steps > 0:
        limit_episodes, limit_steps = 0, proto.learning_steps
        run_steps = proto.learning_steps
    else:
        raise LqrreproError(f"{env}.protocol: set learning_episodes or learning_steps (both are 0)")
    algo, hooks = build_algorithm(recipe, v, task, device)
    if hooks is not None:
        from lqrrepro.learn.embed import StepData as step_data
    state = new_cohort_state(algo, task, recipe, variant, env, seeds, device)
    S = len(seeds)
    keys = [recipe.run_key(variant, env, s) for s in seeds]
    warnings: list[str] = []

    def warn(msg: str) -> None:
        warnings.append(msg)
        if on_warning is not None:
            on_warning(msg)

    # ---- resume ----------------------------------------------------------------------------------
    resumed = dict.fromkeys(seeds, False)
    replay_states: list[dict[str, Tensor] | None] = [None] * S
    if checkpoint_dir is not None:
        for s, seed in enumerate(seeds):
            path = Path(checkpoint_dir) / f"{keys[s]}.pt"
            if not path.exists():
                continue
            try:
                ckpt = torch.load(path, map_location="cpu", weights_only=True)
                _check_replay(ckpt["replay"], task)
                _restore_seed(state, s, ckpt, keys[s])
                replay_states[s] = ckpt["replay"]
                resumed[seed] = True
            except Exception as e:  # noqa: BLE001 - any unreadable checkpoint means: start over
                warn(f"seed {seed}: checkpoint {path} is unusable ({type(e).__name__}: {e}); starting over")
                fresh = new_cohort_state(algo, task, recipe, variant, env, [seed], device)
                _copy_slot(state, s, fresh, 0)
        if any(rs is not None for rs in replay_states):
            empty = Replay.empty(
                1, task.obs_dim, task.feature_dim, task.action_dim, recipe.replay.capacity
            ).seed_state(0)
            state.replay = Replay.from_seed_states(
                [rs if rs is not None else empty for rs in replay_states],
                task.obs_dim, task.feature_dim, task.action_dim, recipe.replay.capacity, device,
            )  # fmt: skip

    def save(which: np.ndarray) -> None:
        if checkpoint_dir is None:
            return
        for s in np.flatnonzero(which):
            path = Path(checkpoint_dir) / f"{keys[s]}.pt"
            try:
                write_atomic(seed_checkpoint(state, s, keys[s], variant, env), path)
            except OSError as e:  # a full or failing disk: the results still go to the sink, so go on
                warn(f"seed {seeds[s]}: checkpoint {path} not written ({e.strerror or e}); "
                     "the last good checkpoint is kept and training goes on")  # fmt: skip

    last_return = np.full(S, np.nan)
    for s in range(S):
        if state.last_trace[s] is not None:
            last_return[s] = state.last_trace[s]["return"]

    def progress() -> None:
        if on_progress is not None:
            on_progress(CohortProgress(list(seeds), state.learning_steps.copy(), run_steps,
                                       state.learning_steps * task.control_step, last_return.copy(),
                                       state.finished.copy()))  # fmt: skip

    batch_size, updates_per_step = recipe.replay.batch_size, recipe.replay.updates_per_step
    last_save = clock()
    tick = clock()
    progress()
    while True:
        active = ~state.finished
        if not active.any():
            break
        if should_stop is not None and should_stop():
            save(active)
            break

        # TRY NOT TO MODIFY: learning-episode starts, each seed on its own
        starting = active & (state.ep_step == 0)
        if starting.any():
            idx = np.flatnonzero(starting)
            state.env_state[idx] = task.learning_start([state.rngs["starts"][s] for s in idx])
            state.ou_noise[idx] = 0.0
            if hooks is not None:
                hooks.on_episode_start(state, starting)  # -LD: refit and re-solve the LQR

        # ALGO LOGIC: act, step, store (an embedding decides what is stored and who learns)
        obs = task.observe(state.env_state)  # (S, n)
        feat = torch.as_tensor(task.features(obs), dtype=torch.float32, device=device)  # (S, f)
        action, choice = algo.act(state, obs, feat, active)  # (S, m), (S,)
        result = task.step(state.env_state, action)
        next_obs = task.observe(result.next_state)
        next_feat = torch.as_tensor(task.features(next_obs), dtype=torch.float32, device=device)
        state.env_state = np.where(active[:, None], result.next_state, state.env_state)
        state.ep_step += active
        state.learning_steps += active
        # a timeout or the flyer's exit ends the episode but is not absorbing: the target bootstraps
        ended = active & (
            np.asarray(result.terminated, dtype=bool) | (state.ep_step >= task.steps_per_episode)
        )
        if hooks is None:
            add, rows = active, plain_rows(obs, feat, action, choice, result.reward, next_obs, next_feat)
            learn = active
        else:
            step = step_data(active, obs, feat, action, choice, result.reward, next_obs, next_feat, ended)
            add, rows = hooks.store(state, step)
            learn = hooks.learn_mask(state, obs, active)
        if task.exit_absorbing:  # flyer.exit_absorbing: a transition that leaves the area has no bootstrap
            rows["absorbing"] = rows["absorbing"] | torch.as_tensor(np.asarray(result.terminated, dtype=bool))
        state.replay.add(torch.as_tensor(add, device=device), rows)

        # ALGO LOGIC: updates_per_step minibatches of batch_size for every seed past its warm-up
        learn = learn & (state.replay.count.cpu().numpy() >= algo.warmup)
        if learn.any():
            index = state.replay.sample_indices(state.rngs["replay"], learn, (updates_per_step, batch_size))
            mask = torch.as_tensor(learn, device=device)
            for u in range(updates_per_step):
                algo.update(state.learner, state.replay.gather(index[:, u]), mask)

        # TRY NOT TO MODIFY: episode ends, test episodes, run ends
        state.learning_episodes += ended
        state.ep_step[ended] = 0
        due = ended & (state.learning_episodes % shared.test_interval == 0)
        if limit_episodes:
            done = ended & (state.learning_episodes >= limit_episodes)
        else:
            done = active & (state.learning_steps >= limit_steps)
        due |= done & (state.tested_at != state.learning_steps)
        now = clock()
        state.wall_time[active] += now - tick
        tick = now
        if due.any():
            idx = np.flatnonzero(due)
            outcomes = run_test_episodes(
                algo,
                task,
                algo.test_nets(state.learner, torch.as_tensor(idx, device=device)),
                device,
                len(idx),
            )
            now = clock()
            state.wall_time[idx] += now - tick
            tick = now
            records = []
            for s, out in zip(idx, outcomes, strict=True):
                test_index = int(state.tests_done[s])
                records.append(TestRecord(
                    seed=seeds[s], test_index=test_index, learning_episodes=int(state.learning_episodes[s]),
                    learning_steps=int(state.learning_steps[s]),
                    learning_time=float(state.learning_steps[s] * task.control_step), return_=out["return"],
                    steps=out["steps"], jerk=out["jerk"], wall_time=float(state.wall_time[s]),
                ))  # fmt: skip
                state.tests_done[s] += 1
                state.tested_at[s] = state.learning_steps[s]
                last_return[s] = out["return"]
                write_now = (test_index + 1) % shared.trace_every == 0
                if write_now:
                    sink.write_trace(seeds[s], test_index, out["trace"])
                state.last_trace[s] = {"test_index": test_index, "written": write_now}
                state.last_trace[s].update(**{"return": out["return"], "trace": out["trace"]})
            sink.write_records(records)
        if done.any():
            state.finished |= done
            for s in np.flatnonzero(done):
                lt = state.last_trace[s]
                if lt is not None and not lt["written"]:
                    sink.write_trace(seeds[s], lt["test_index"], lt["trace"])
                    lt["written"] = True
                sink.write_diagnostics(seeds[s], state.diagnostics[s])
            save(done)
        if ended.any():
            if clock() - last_save >= interval_s:
                save(~state.finished)
                last_save = clock()
            progress()
        elif int(state.learning_steps.max()) % 50 == 0:
            progress()

    progress()
    return CohortResult(
        finished={seed: bool(state.finished[s]) for s, seed in enumerate(seeds)},
        resumed=resumed,
        warnings=warnings,
        last_return={seed: float(last_return[s]) for s, seed in enumerate(seeds)},
    )


def _check_replay(rs: dict[str, Tensor], task: Task) -> None:
    for name, width in (("obs", task.obs_dim), ("next_obs", task.obs_dim), ("feat", task.feature_dim),
                        ("action", task.action_dim)):  # fmt: skip
        if rs[name].dim() != 2 or rs[name].shape[1] != width:
            raise ValueError(f"checkpoint replay field {name} has shape {tuple(rs[name].shape)}")
    n = rs["obs"].shape[0]
    for name in ("choice", "reward", "n_steps", "absorbing", "next_feat"):
        if rs[name].shape[0] != n:
            raise ValueError(f"checkpoint replay field {name} has {rs[name].shape[0]} rows, expected {n}")


def _copy_slot(dst: CohortState, s: int, src: CohortState, t: int) -> None:
    """Overwrite slot s of ``dst`` with slot t of ``src`` (a fresh start after a bad checkpoint)."""
    a, b = _learner_tensors(dst.learner), _learner_tensors(src.learner)
    with torch.no_grad():
        for k in a:
            a[k][s] = b[k][t]
    for name in dst.rngs:
        dst.rngs[name][s] = src.rngs[name][t]
    for name in ("env_state", "ou_noise", "ep_step", "learning_steps", "learning_episodes", "tests_done",
                 "tested_at", "finished", "wall_time"):  # fmt: skip
        getattr(dst, name)[s] = getattr(src, name)[t]
    dst.last_trace[s] = None
    dst.diagnostics[s] = {}

"""Probe a flyer learner from its checkpoint: what its networks say at fixed states and on its replay memory.

Issue 14 (the flyer's learners collapse to one saturated action). A checkpoint written by
``train_cohort`` holds the complete learner of one run (``lqrrepro/learn/cohort.py``, ``seed_checkpoint``):
the networks and target networks as per-seed slices ``'<net>/w<i>'``, the LQR gains of an embedding
(``'lqr/K'``, ``'lqr/u_ff'``) and the replay memory's valid rows. This module reads such a checkpoint as a
plain dictionary and evaluates, without running or changing the learner:

- at fixed probe states (:func:`probe_states`): DQN's Q(s, a) for each of the 9 discrete actions and, for
  the integrated action, Q(s, LQR(s)); DDPG's mu(s), Q(s, mu(s)), Q(s, LQR(s)) and the critic at the 9
  discrete actions; the greedy action;
- on a uniform sample of the replay memory: the TD targets ``y = scale r + gamma^n max Q'(s', .)`` (the same
  formula as the learner's update, with the target networks), split into transitions that end by leaving
  the area (the flyer's non-absorbing exit, whose bootstrap reads Q' at a state outside the area) and the
  others, and the online network's Q(s, a) on the same rows;
- the share of the memory (all of it, and the most recent 10 000 rows) whose transitions end outside.

Issue 21 (the pendulum's DDPG capture cells end low, docs/capture-hold.md): :func:`capture_probe` reads a
DDPG capture run's critic at rest states beside the box and its replay targets by kind of row, and
:func:`rest_values` sets a DDPG critic's Q(s, mu(s)) against :func:`closed_loop_return`, what the greedy
policy itself earns from those states.

Pure functions over tensors and numpy; :func:`probe_folder` is the one that reads files.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import torch

from lqrrepro.control.lqr import lqr_action
from lqrrepro.envs import Task, make_task
from lqrrepro.envs.episode import run_episode
from lqrrepro.learn.ddpg import signed_encoder
from lqrrepro.learn.dqn import unsigned_encoder
from lqrrepro.learn.nets import Params, critic, mlp, q_values
from lqrrepro.learn.value import bootstrapped
from lqrrepro.learn.variants import parse_variant
from lqrrepro.recipe import Recipe, load_recipe

AT_REST = 0.05
"|obs dimension 1 - goal| below which capture_probe counts a replay row as at rest (the pendulum: rad/s)"
RECENT = 10_000
"rows of the most recent replay window whose exit share is reported beside the whole memory's"


def probe_states(task: Task) -> dict[str, np.ndarray]:
    """Named observations (n,) at which the networks are read.

    ``start`` the test start; ``goal`` hovering at the origin; ``edge`` level and at rest at x = -0.98
    (inside the area, beside its left edge); ``outside`` the same at x = -1.02 (never an input the
    networks are trained on: no stored transition starts outside); ``spin8`` and ``spin_exit``: the state
    after 8 steps of the constant action (0.1, -0.1) from the test start, and the first state outside
    the area on that path (the collapsed policies' flight).
    """
    start = task.observe(task.test_start(1))[0]
    level = np.zeros(task.obs_dim)
    edge, outside = level.copy(), level.copy()
    edge[0], edge[1] = -0.98, -0.4
    outside[0], outside[1] = -1.02, -0.4
    states = {"start": start, "goal": np.zeros(task.obs_dim), "edge": edge, "outside": outside}
    spin = np.array([[task.action_high[0], task.action_low[1]]])
    flight = run_episode(task, lambda obs: spin, task.test_start(1))
    steps = int(flight.steps[0])
    if steps >= 8:
        states["spin8"] = flight.obs[0, 8]
    if flight.terminated[0]:
        states["spin_exit"] = flight.obs[0, steps]
    return states


def _nets(learner: dict[str, torch.Tensor], name: str) -> Params:
    """The network ``name`` of a checkpoint's learner as a batched (S = 1) parameter dict."""
    prefix = f"{name}/"
    return {k[len(prefix) :]: t.unsqueeze(0).float() for k, t in learner.items() if k.startswith(prefix)}


def _lqr(learner: dict[str, torch.Tensor], task: Task, obs: np.ndarray) -> np.ndarray:
    """LQR(s) (B, m) with the checkpoint's gains (:func:`~lqrrepro.control.lqr.lqr_action`)."""
    K = learner["lqr/K"].double().numpy()
    u_ff = learner["lqr/u_ff"].double().numpy()
    return lqr_action(K, u_ff, task.goal_obs, obs, task.action_low, task.action_high)


def _dqn_encode(task: Task, action: np.ndarray) -> torch.Tensor:
    """The network's action input as the DQN learner encodes it (``dqn.unsigned_encoder``)."""
    return unsigned_encoder(task.action_low, task.action_high)(torch.tensor(np.asarray(action, np.float64)))


def _ddpg_encode(task: Task, action: np.ndarray) -> torch.Tensor:
    """The critic's action input as the DDPG learner encodes it (``ddpg.signed_encoder``)."""
    return signed_encoder(task.action_high)(torch.tensor(np.asarray(action, np.float64)))


def _features(task: Task, obs: np.ndarray) -> torch.Tensor:
    return torch.as_tensor(task.features(np.atleast_2d(obs)), dtype=torch.float32)


def _q_dqn(net: Params, task: Task, obs: np.ndarray, actions: np.ndarray) -> np.ndarray:
    """Q(s_b, a_bk) of a DQN net: obs (B, n), actions (B, k, m) -> (B, k)."""
    feat = _features(task, obs).unsqueeze(0)  # (1, B, f)
    B, k, m = actions.shape
    a_in = _dqn_encode(task, actions.reshape(B * k, m)).reshape(1, B, k, m)
    with torch.no_grad():
        return q_values(net, feat, a_in)[0].double().numpy()


def _q_ddpg(crit: Params, task: Task, obs: np.ndarray, actions: np.ndarray) -> np.ndarray:
    """Q(s_b, a_bk) of a DDPG critic: obs (B, n), actions (B, k, m) -> (B, k)."""
    B, k, m = actions.shape
    feat = _features(task, np.repeat(obs, k, axis=0)).unsqueeze(0)  # (1, B k, f)
    a_in = _ddpg_encode(task, actions.reshape(B * k, m)).unsqueeze(0)
    with torch.no_grad():
        return critic(crit, feat, a_in)[0].reshape(B, k).double().numpy()


def _mu(actor: Params, task: Task, obs: np.ndarray) -> np.ndarray:
    """mu(s) (B, m) in action units (the actor's tanh output renormalised and clipped)."""
    with torch.no_grad():
        y = mlp(actor, _features(task, obs).unsqueeze(0), out="tanh")[0].double().numpy()
    low, high = np.asarray(task.action_low), np.asarray(task.action_high)
    return np.clip(y * (high - low) / 2.0 + (high + low) / 2.0, low, high)


def _value(
    learner: dict[str, torch.Tensor], variant: Any, task: Task, obs: np.ndarray, which: str
) -> np.ndarray:
    """(B,) the max the learner's target takes at ``obs``: DQN over the discrete set (and LQR(s) for IA),
    DDPG over mu(s) (and LQR(s) for IA); ``which`` = "online" or "target" networks."""
    integrated = variant.embedding == "integrated"
    lqr = _lqr(learner, task, obs)[:, None] if integrated else None
    if variant.algorithm == "dqn":
        discrete = np.asarray(task.discrete_actions)
        cand = np.broadcast_to(discrete, (len(obs), *discrete.shape))
        if lqr is not None:
            cand = np.concatenate([cand, lqr], axis=1)
        return _q_dqn(_nets(learner, "q_net" if which == "online" else "q_target"), task, obs, cand).max(
            axis=1
        )
    actor = _nets(learner, "actor" if which == "online" else "actor_target")
    cand = _mu(actor, task, obs)[:, None]
    if lqr is not None:
        cand = np.concatenate([cand, lqr], axis=1)
    return _q_ddpg(_nets(learner, "critic" if which == "online" else "critic_target"), task, obs, cand).max(
        axis=1
    )


def td_targets(
    learner: dict[str, torch.Tensor],
    variant: Any,
    task: Task,
    reward: np.ndarray,
    n_steps: np.ndarray,
    next_obs: np.ndarray,
    absorbing: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """The learner's TD targets of B transitions, ``(y (B,), max Q'(s', .) (B,))``:
    ``y = reward_scale r + gamma^n max Q'(s', .)``, no bootstrap where absorbing (the target networks;
    :func:`lqrrepro.learn.value.bootstrapped`, the learner's own formula, on float64 rewards and values)."""
    proto = task.config.protocol
    q_next = _value(learner, variant, task, next_obs, "target")
    y = bootstrapped(
        *(torch.as_tensor(np.asarray(a)) for a in (reward, n_steps, absorbing, q_next)), proto.gamma,
        proto.reward_scale,
    )  # fmt: skip
    return y.numpy(), q_next


def _q_of(
    learner: dict[str, torch.Tensor],
    variant: Any,
    task: Task,
    obs: np.ndarray,
    action: np.ndarray,
    which: str,
) -> np.ndarray:
    """(B,) Q(s_b, a_b) of the online or target Q network (DQN) or critic (DDPG)."""
    if variant.algorithm == "dqn":
        net = _nets(learner, "q_net" if which == "online" else "q_target")
        return _q_dqn(net, task, obs, action[:, None])[:, 0]
    net = _nets(learner, "critic" if which == "online" else "critic_target")
    return _q_ddpg(net, task, obs, action[:, None])[:, 0]


def _preactivation(actor: Params, task: Task, obs: np.ndarray) -> np.ndarray:
    """(B, m) the actor's output before its tanh."""
    with torch.no_grad():
        return mlp(actor, _features(task, obs).unsqueeze(0), out="linear")[0].double().numpy()


def left_area(task: Task, obs: np.ndarray) -> np.ndarray:
    """(B,) bool: the observation lies outside the flyer's area (|x| or |y| >= area)."""
    area = task.config.area
    return (np.abs(obs[:, 0]) >= area) | (np.abs(obs[:, 1]) >= area)


def probe_checkpoint(
    ckpt: dict[str, Any], recipe: Recipe, *, sample: int = 4096, rng: np.random.Generator | None = None
) -> dict[str, Any]:
    """One row of probe values for one checkpoint (see the module docstring for what each column is)."""
    variant = parse_variant(ckpt["variant"])
    task = make_task(recipe, ckpt["env"])
    learner = ckpt["learner"]
    proto = task.config.protocol
    integrated = variant.embedding == "integrated"
    discrete = np.asarray(task.discrete_actions)  # (k, m)
    k = len(discrete)
    row: dict[str, Any] = {
        "variant": variant.name,
        "env": ckpt["env"],
        "seed": int(ckpt["seed"]),
        "learning_steps": int(ckpt["learning_steps"]),
        "learning_time": float(ckpt["learning_steps"] * task.control_step),
        "learning_episodes": int(ckpt["learning_episodes"]),
        "updates": int(learner["updates"]),
    }
    last = ckpt.get("last_trace")
    if last is not None:
        row["last_test_return"] = float(last["return"])
        row["last_test_steps"] = len(last["trace"]["action"])
        first = last["trace"]["action"][0]
        row["last_test_a0_left"], row["last_test_a0_right"] = float(first[0]), float(first[1])

    # ---- fixed states ---------------------------------------------------------------------------------
    for name, obs in probe_states(task).items():
        o = obs[None, :]
        if variant.algorithm == "dqn":
            cand = discrete[None]
            if integrated:
                cand = np.concatenate([cand, _lqr(learner, task, o)[:, None]], axis=1)
            q = _q_dqn(_nets(learner, "q_net"), task, o, cand)[0]
        else:
            mu = _mu(_nets(learner, "actor"), task, o)
            cand = np.concatenate([discrete[None], mu[:, None]], axis=1)
            if integrated:
                cand = np.concatenate([cand, _lqr(learner, task, o)[:, None]], axis=1)
            q = _q_ddpg(_nets(learner, "critic"), task, o, cand)[0]
            row[f"{name}_mu_left"], row[f"{name}_mu_right"] = float(mu[0, 0]), float(mu[0, 1])
            # tanh saturation: at |z| > 3 the actor's gradient is scaled by tanh'(z) < 0.01
            row[f"{name}_mu_preact"] = float(np.abs(_preactivation(_nets(learner, "actor"), task, o)).max())
            row[f"{name}_q_mu"] = float(q[k])
        for j in range(k):
            row[f"{name}_q_a{j}"] = float(q[j])
        if integrated:
            row[f"{name}_q_lqr"] = float(q[-1])
        # the greedy choice among the options the test policy compares
        options = q[k:] if variant.algorithm == "ddpg" else q
        best = int(np.argmax(options))
        row[f"{name}_greedy"] = (
            ("lqr" if integrated and best == len(options) - 1 else "mu")
            if variant.algorithm == "ddpg"
            else ("lqr" if integrated and best == k else f"a{best}")
        )
        row[f"{name}_q_max"] = float(np.max(options))

    # ---- the last test episode: does Q at its start match its rewards plus the bootstrap at its end? ----
    if last is not None:
        trace = last["trace"]
        rewards = np.asarray(trace["reward"], dtype=np.float64)
        T = len(rewards)
        row["last_test_disc_return"] = float(np.sum(proto.gamma ** np.arange(T) * rewards))
        obs0 = np.asarray(trace["obs"][:1], dtype=np.float64)
        a0 = np.asarray(trace["action"][:1], dtype=np.float64)
        row["last_test_q_start"] = float(_q_of(learner, variant, task, obs0, a0, "online")[0])
        final = np.asarray(trace["obs"][-1:], dtype=np.float64)
        row["last_test_left_area"] = bool(left_area(task, final)[0])
        row["last_test_v_final"] = float(_value(learner, variant, task, final, "online")[0])
        row["last_test_bootstrap"] = float(proto.gamma**T * row["last_test_v_final"])

    # ---- the replay memory ------------------------------------------------------------------------------
    replay = ckpt["replay"]
    n = int(replay["obs"].shape[0])
    row["replay_count"] = n
    if n == 0:
        return row
    next_obs_all = replay["next_obs"].double().numpy()
    out_all = left_area(task, next_obs_all)
    row["exit_share"] = float(out_all.mean())
    total = int(replay["total"])
    # a full circular memory (total > rows) holds its newest row at (total - 1) % rows
    recent = np.arange(max(total - RECENT, 0), total) % n if total > n else np.arange(n)[-RECENT:]
    row["exit_share_recent"] = float(out_all[recent].mean())
    rng = rng if rng is not None else np.random.default_rng(0)
    idx = rng.integers(0, n, size=min(sample, n))
    obs = replay["obs"][idx].double().numpy()
    action = replay["action"][idx].double().numpy()
    reward = replay["reward"][idx].double().numpy()
    n_steps = replay["n_steps"][idx].double().numpy()
    next_obs = next_obs_all[idx]
    absorbing = replay["absorbing"][idx].numpy()
    out = out_all[idx]
    y, q_next = td_targets(learner, variant, task, reward, n_steps, next_obs, absorbing)
    q_sa = _q_of(learner, variant, task, obs, action, "online")
    row["td_y_mean"], row["td_y_min"], row["td_y_max"] = float(y.mean()), float(y.min()), float(y.max())
    row["td_abs_err"] = float(np.abs(q_sa - y).mean())
    row["q_sa_mean"] = float(q_sa.mean())
    for tag, sel in (("exit", out), ("inside", ~out)):
        row[f"n_{tag}"] = int(sel.sum())
        if sel.any():
            row[f"td_y_{tag}_mean"] = float(y[sel].mean())
            row[f"q_next_{tag}_mean"] = float(q_next[sel].mean())
            row[f"q_next_{tag}_max"] = float(q_next[sel].max())
            row[f"reward_{tag}_mean"] = float(reward[sel].mean())
            row[f"q_sa_{tag}_mean"] = float(q_sa[sel].mean())
    return row


def probe_folder(
    folder: str | Path,
    recipe: str = "paper",
    overrides: Sequence[str] = (),
    *,
    sample: int = 4096,
    every: int = 1,
) -> pd.DataFrame:
    """Probe every ``*.pt`` snapshot in ``folder`` (sorted by name), one row each, by learning steps."""
    rec = load_recipe(recipe, list(overrides))
    rows = []
    paths = sorted(Path(folder).glob("*.pt"))
    for i, path in enumerate(paths):
        if i % every and i != len(paths) - 1:
            continue
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
        row = probe_checkpoint(ckpt, rec, sample=sample, rng=np.random.default_rng(i))
        row["snapshot"] = path.name
        rows.append(row)
    frame = pd.DataFrame(rows)
    if not len(frame):
        return frame
    # the same checkpoint version kept twice (a restarted watcher) is one row
    frame = frame.drop_duplicates(subset=["seed", "learning_steps", "updates"])
    return frame.sort_values(["seed", "learning_steps"], kind="stable").reset_index(drop=True)


def closed_loop_return(
    ckpt: dict[str, Any], recipe: Recipe, obs: np.ndarray, horizon: int
) -> tuple[np.ndarray, np.ndarray]:
    """The greedy policy's own discounted return from each observation, what its critic estimates.

    A DDPG run without the integrated action: mu(s) outside the capture box, and for a capture run (-LQR)
    the checkpoint's LQR inside it, as the test episodes act. ``obs`` (B, n) -> ``(G (B,), final obs (B,
    n))`` with ``G = sum_t gamma^t reward_scale r_t`` over ``horizon`` steps and no time limit: the
    learner bootstraps through its timeouts (non-absorbing), so its Q(s, mu(s)) estimates this sum without
    end (the tail left out is at most gamma^horizon times the largest |value|). Terminations end
    a row's sum (the flyer's exit; the pendulum has none).
    """
    variant = parse_variant(ckpt["variant"])
    if variant.algorithm != "ddpg" or variant.embedding not in ("none", "capture"):
        raise ValueError(f"closed_loop_return reads DDPG and DDPG capture runs, not {variant.name}")
    task = make_task(recipe, ckpt["env"])
    learner = ckpt["learner"]
    actor = _nets(learner, "actor")
    proto = task.config.protocol

    def greedy(obs: np.ndarray) -> np.ndarray:
        u = _mu(actor, task, obs)
        if variant.embedding == "capture":
            u = np.where(task.in_capture(obs)[:, None], _lqr(learner, task, obs), u)
        return u

    start = task.state_from_obs(np.array(obs, dtype=np.float64))
    ep = run_episode(task, greedy, start, steps=horizon)  # rewards are 0 after a termination
    G = ep.rewards @ (proto.gamma ** np.arange(horizon)) * proto.reward_scale
    return G, ep.obs[:, -1]


def rest_values(
    ckpt: dict[str, Any], recipe: Recipe, offsets: Sequence[float], horizon: int = 1000
) -> pd.DataFrame:
    """A DDPG run's networks at rest states beside the goal, against what its greedy policy earns there.

    ``offsets``: displacements of observation dimension 0 from the goal (the pendulum's angle error, rad),
    each at rest (the other dimensions at the goal). One row per offset: ``in_box`` (the recipe's capture
    box, whether or not the variant uses it), mu(s), the critic's Q(s, mu(s)), the target's max Q'(s,
    mu'(s)) (what a transition into s bootstraps on), the greedy closed loop's discounted scaled return
    over ``horizon`` steps (:func:`closed_loop_return`), the critic's excess over it, and the closed
    loop's final offset (where the policy leaves the system).
    """
    variant = parse_variant(ckpt["variant"])
    task = make_task(recipe, ckpt["env"])
    learner = ckpt["learner"]
    obs = np.repeat(task.goal_obs.astype(np.float64)[None, :], len(offsets), axis=0)
    obs[:, 0] += np.asarray(offsets, dtype=np.float64)
    mu = _mu(_nets(learner, "actor"), task, obs)
    q_mu = _q_ddpg(_nets(learner, "critic"), task, obs, mu[:, None])[:, 0]
    G, final = closed_loop_return(ckpt, recipe, obs, horizon)
    return pd.DataFrame({
        "offset": np.asarray(offsets, dtype=np.float64), "in_box": task.in_capture(obs), "mu": mu[:, 0],
        "q_mu": q_mu, "target_value": _value(learner, variant, task, obs, "target"), "closed_loop": G,
        "q_excess": q_mu - G, "final_offset": final[:, 0] - task.goal_obs[0],
    })  # fmt: skip


def capture_probe(
    ckpt: dict[str, Any], recipe: Recipe, offsets: Sequence[float]
) -> tuple[pd.DataFrame, dict[str, Any]]:
    """What a DDPG capture run's (-LQR) networks say about holding outside the box against entering it.

    ``offsets``: displacements of observation dimension 0 from the goal (the pendulum's angle error, rad),
    each at rest (the other dimensions at the goal). -> ``(states, memory)``:

    - ``states``, one row per offset (:func:`rest_values`): ``in_box``, mu(s), Q(s, mu(s)), the target's
      max Q'(s', mu'(s')) (what a transition into s bootstraps on) and what the greedy closed loop earns;
    - ``memory``, the replay memory in five numbers each for its capture ends (the RL transition that
      entered the box and was still inside at the episode's end: absorbing, an exact target ``scale R``,
      by default), for its capture transitions that left the box, and for its one-step rows outside the
      box at rest within the largest offset of the goal (|dim 1| < AT_REST: the hold): count, the TD
      target's mean, the online Q(s, a)'s mean, the stored steps' mean, the absorbing share, the mean
      scaled (sMDP) reward; ``reward_max`` the largest stored reward (<= 0: every true Q is <= 0 then);
      the last test's return, final observation and the critic's Q there.
    """
    variant = parse_variant(ckpt["variant"])
    if variant.algorithm != "ddpg" or variant.embedding != "capture":
        raise ValueError(f"capture_probe reads DDPG capture runs, not {variant.name}")
    task = make_task(recipe, ckpt["env"])
    learner = ckpt["learner"]
    states = rest_values(ckpt, recipe, offsets)
    replay = ckpt["replay"]
    obs = replay["obs"].double().numpy()
    action = replay["action"].double().numpy()
    reward = replay["reward"].double().numpy()
    n_steps = replay["n_steps"].double().numpy()
    absorbing = replay["absorbing"].numpy().astype(bool)
    next_obs = replay["next_obs"].double().numpy()
    y, _ = td_targets(learner, variant, task, reward, n_steps, next_obs, absorbing)
    q_sa = _q_of(learner, variant, task, obs, action, "online")
    band = max(abs(d) for d in offsets)  # the hold: near the goal, outside the box, at rest
    at_rest = (n_steps == 1) & ~task.in_capture(obs) & (np.abs(obs[:, 1] - task.goal_obs[1]) < AT_REST)
    at_rest &= np.abs(obs[:, 0] - task.goal_obs[0]) <= band
    memory: dict[str, Any] = {"learning_steps": int(ckpt["learning_steps"]), "rows": len(reward),
                              "reward_max": float(reward.max()) if len(reward) else float("nan")}  # fmt: skip
    # a row whose next obs lies inside the box ended there: the capture transitions still inside at the
    # episode's end (absorbing or, with capture_terminal_absorbing off, bootstrapped); one that lasted
    # more than the RL step and ends outside left the box
    ends_inside = task.in_capture(next_obs)
    scaled = task.config.protocol.reward_scale * reward
    for tag, sel in (("capture_end", ends_inside), ("capture_left", (n_steps > 1) & ~ends_inside),
                     ("outside_at_rest", at_rest)):  # fmt: skip
        memory[f"{tag}_rows"] = int(sel.sum())
        for name, values in (("target", y), ("q", q_sa), ("steps", n_steps), ("absorbing", absorbing),
                             ("scaled_reward", scaled)):  # fmt: skip
            memory[f"{tag}_{name}_mean"] = float(values[sel].mean()) if sel.any() else float("nan")
    last = ckpt.get("last_trace")
    if last is not None:
        final = np.asarray(last["trace"]["obs"][-1:], dtype=np.float64)
        memory["last_test_return"] = float(last["return"])
        memory["last_test_final_offset"] = float(final[0, 0] - task.goal_obs[0])
        memory["last_test_final_in_box"] = bool(task.in_capture(final)[0])
        memory["last_test_final_q"] = float(_value(learner, variant, task, final, "online")[0])
    return states, memory


__all__ = [
    "capture_probe",
    "closed_loop_return",
    "left_area",
    "probe_checkpoint",
    "probe_folder",
    "probe_states",
    "rest_values",
    "td_targets",
]

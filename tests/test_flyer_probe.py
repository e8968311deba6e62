"""Issue 14: the flyer's exit as terminal absorbing (``flyer.exit_absorbing``) and the offline probe that
reads a run's checkpoints (``lqrrepro.analysis.probe``), checked against the learner's own target code."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from lqrrepro.analysis.probe import left_area, probe_checkpoint, probe_folder, probe_states, td_targets
from lqrrepro.envs import make_task
from lqrrepro.envs.gym import Flyer2DEnv
from lqrrepro.learn import ddpg, dqn
from lqrrepro.learn.cohort import train_cohort
from lqrrepro.learn.embed import LqrState, integrated_candidates, lqr_actions, lqr_space
from lqrrepro.learn.nets import mlp
from lqrrepro.learn.replay import Transitions
from lqrrepro.learn.sink import ListSink
from lqrrepro.learn.variants import parse_variant
from lqrrepro.recipe import load_recipe

torch.set_num_threads(1)

TINY = [
    "network.hidden=[8,8]",
    "replay.updates_per_step=1",
    "ddpg.warmup_transitions=20",
    "flyer.protocol.learning_steps=150",
]
NO_UPDATES = ["dqn.warmup_transitions=1000000"]
"the replay memory fills but nothing learns: the loop is fast and the stored rows are the point"


def _train(tmp_path, variant: str, *extra: str) -> tuple[dict, object]:
    recipe = load_recipe("paper", [*TINY, *extra])
    train_cohort(recipe, variant, "flyer", [0], ListSink(), checkpoint_dir=tmp_path)
    ckpt = torch.load(tmp_path / f"{recipe.run_key(variant, 'flyer', 0)}.pt", weights_only=True)
    return ckpt, recipe


@pytest.mark.parametrize("absorbing", [False, True])
def test_exit_rows_are_absorbing_only_with_the_switch(tmp_path, absorbing) -> None:
    extra = [*NO_UPDATES, f"flyer.exit_absorbing={str(absorbing).lower()}"]
    ckpt, recipe = _train(tmp_path, "DQN", *extra)
    replay = ckpt["replay"]
    task = make_task(recipe, "flyer")
    out = left_area(task, replay["next_obs"].numpy())
    assert out.sum() >= 2  # untrained flyers leave the area within 150 steps, more than once
    assert not out.all()
    stored = replay["absorbing"].numpy()
    np.testing.assert_array_equal(stored, out if absorbing else np.zeros_like(out))


def test_exit_absorbing_changes_flyer_run_keys_only_when_set() -> None:
    paper = load_recipe("paper")
    on = paper.replace({"flyer.exit_absorbing": True})
    for variant in ("DQN", "DDPG-LQR-IA"):
        assert "exit_absorbing" not in paper.run_content(variant, "flyer")["task"]
        assert on.run_content(variant, "flyer")["task"]["exit_absorbing"] is True
        assert on.run_key(variant, "flyer", 0) != paper.run_key(variant, "flyer", 0)
    assert on.run_key("DQN", "pendulum", 0) == paper.run_key("DQN", "pendulum", 0)


@pytest.mark.parametrize("absorbing", [False, True])
def test_gym_flyer_reports_an_absorbing_exit_as_terminated(absorbing) -> None:
    env = Flyer2DEnv(recipe=load_recipe("paper", [f"flyer.exit_absorbing={str(absorbing).lower()}"]))
    env.reset(seed=0, options={"test": True})
    for _ in range(400):  # zero action: rises past the slab's edge, out of the top after 77 steps
        _, _, terminated, truncated, info = env.step(np.zeros(2))
        if terminated or truncated:
            break
    assert info["left_area"] and info["steps"] == 77
    assert (terminated, truncated) == ((True, False) if absorbing else (False, True))


def test_probe_states_follow_the_collapsed_spin_out_of_the_area() -> None:
    task = make_task(load_recipe("paper"), "flyer")
    states = probe_states(task)
    inside = np.stack([states[k] for k in ("start", "goal", "edge", "spin8")])
    outside = np.stack([states[k] for k in ("outside", "spin_exit")])
    assert not left_area(task, inside).any() and left_area(task, outside).all()
    assert abs(states["spin8"][5]) > 20.0  # 8 steps of (0.1, -0.1) spin it at more than 20 rad/s


def _batch(ckpt: dict, idx: np.ndarray) -> Transitions:
    r = ckpt["replay"]
    return Transitions(**{name: r[name][idx].unsqueeze(0) for name in Transitions._fields})


def _net(learner: dict, name: str) -> dict:
    return {k.split("/", 1)[1]: t.unsqueeze(0) for k, t in learner.items() if k.startswith(f"{name}/")}


@pytest.mark.parametrize("absorbing", [False, True])
def test_probe_targets_equal_the_dqn_lqr_ia_learners_own(tmp_path, absorbing) -> None:
    ckpt, recipe = _train(tmp_path, "DQN-LQR-IA", f"flyer.exit_absorbing={str(absorbing).lower()}")
    task, learner = make_task(recipe, "flyer"), ckpt["learner"]
    assert int(learner["updates"]) > 100  # targets and online nets have moved
    idx = np.arange(ckpt["replay"]["obs"].shape[0])
    batch = _batch(ckpt, idx)
    lqr = LqrState(*(learner[f"lqr/{k}"].unsqueeze(0) for k in LqrState._fields))
    table = torch.as_tensor(np.array(task.discrete_actions))
    cand = integrated_candidates(lqr, batch.next_obs, lqr_space(task), table)
    encode = dqn.unsigned_encoder(task.action_low, task.action_high)
    proto = task.config.protocol
    expected = dqn.td_target(_net(learner, "q_target"), batch, encode(cand), proto.gamma, proto.reward_scale)
    r = ckpt["replay"]
    y, _ = td_targets(
        learner, parse_variant("DQN-LQR-IA"), task, r["reward"].double().numpy(), r["n_steps"].numpy(),
        r["next_obs"].numpy(), r["absorbing"].numpy(),
    )  # fmt: skip
    np.testing.assert_allclose(y, expected[0].double().numpy(), rtol=1e-5, atol=1e-5)
    exits = left_area(task, r["next_obs"].numpy())
    if absorbing:  # an absorbing exit's target is its reward alone
        np.testing.assert_allclose(y[exits], r["reward"].double().numpy()[exits], rtol=1e-6)
    row = probe_checkpoint(ckpt, recipe, sample=10_000)
    assert row["exit_share"] == pytest.approx(exits.mean())
    assert row["start_greedy"] in {f"a{j}" for j in range(9)} | {"lqr"}


def test_probe_targets_equal_the_ddpg_lqr_ia_learners_own(tmp_path) -> None:
    ckpt, recipe = _train(tmp_path, "DDPG-LQR-IA")
    task, learner = make_task(recipe, "flyer"), ckpt["learner"]
    assert int(learner["updates"]) > 100
    idx = np.arange(ckpt["replay"]["obs"].shape[0])
    batch = _batch(ckpt, idx)
    lqr = LqrState(*(learner[f"lqr/{k}"].unsqueeze(0) for k in LqrState._fields))
    extra = lqr_actions(lqr, batch.next_obs, lqr_space(task)).unsqueeze(2)  # (1, B, 1, m)
    encode = ddpg.signed_encoder(task.action_high)
    proto = task.config.protocol
    expected = ddpg.ddpg_target(
        _net(learner, "actor_target"), _net(learner, "critic_target"), batch, proto.gamma, proto.reward_scale,
        encode(extra),
    )  # fmt: skip
    r = ckpt["replay"]
    y, _ = td_targets(
        learner, parse_variant("DDPG-LQR-IA"), task, r["reward"].double().numpy(), r["n_steps"].numpy(),
        r["next_obs"].numpy(), r["absorbing"].numpy(),
    )  # fmt: skip
    np.testing.assert_allclose(y, expected[0].double().numpy(), rtol=1e-5, atol=1e-5)
    # the probe's mu(s) at the test start is the actor's own output, renormalised
    row = probe_checkpoint(ckpt, recipe, sample=64)
    feat = torch.as_tensor(task.features(task.observe(task.test_start(1))), dtype=torch.float32)
    mu = mlp(_net(learner, "actor"), feat.unsqueeze(0), out="tanh")[0, 0].double().numpy() * 0.1
    assert (row["start_mu_left"], row["start_mu_right"]) == pytest.approx(tuple(mu), abs=1e-7)


def test_probe_folder_orders_snapshots_by_learning_steps(tmp_path) -> None:
    recipe = load_recipe("paper", [*TINY, *NO_UPDATES])
    sink = ListSink()
    train_cohort(recipe, "DQN", "flyer", [0], sink, checkpoint_dir=tmp_path / "a")
    path = tmp_path / "a" / f"{recipe.run_key('DQN', 'flyer', 0)}.pt"
    snaps = tmp_path / "snaps"
    snaps.mkdir()
    ckpt = torch.load(path, weights_only=True)
    torch.save(ckpt, snaps / "run-0001.pt")
    earlier = dict(ckpt, learning_steps=10)
    torch.save(earlier, snaps / "run-0002.pt")
    frame = probe_folder(snaps, "paper", [*TINY, *NO_UPDATES], sample=32)
    assert list(frame["learning_steps"]) == [10, 150]
    assert list(frame["snapshot"]) == ["run-0002.pt", "run-0001.pt"]


def test_unsigned_feature_scaling_is_grls_dqn_projector_pattern() -> None:
    """GRL's DQN configs normalise to [0, 1] (``normalizing signed: 0``) and read the angle as sin/cos of
    2 pi times its normalised value (``geometric normalized: 1``); the default stays DDPG's signed view."""
    state = np.array([[0.5, -0.25, 0.3, 2.0, -4.0, 5.0]])
    signed = make_task(load_recipe("paper"), "flyer").features(state)
    unsigned = make_task(load_recipe("paper", ["flyer.feature_scaling=unsigned"]), "flyer").features(state)
    w = 10 * np.pi
    np.testing.assert_allclose(signed, [[0.5, -0.25, np.sin(0.3), np.cos(0.3), 0.2, -0.4, 5.0 / w]])
    u = (state[0, 2] + np.pi) / (2 * np.pi)  # GRL's normalised angle in [0, 1]
    expected = [0.75, 0.375, np.sin(2 * np.pi * u), np.cos(2 * np.pi * u), 0.6, 0.3, (5.0 + w) / (2 * w)]
    np.testing.assert_allclose(unsigned, [expected], atol=1e-12)
    paper = load_recipe("paper")
    on = paper.replace({"flyer.feature_scaling": "unsigned"})
    assert "feature_scaling" not in paper.run_content("DQN", "flyer")["task"]
    assert on.run_key("DQN", "flyer", 0) != paper.run_key("DQN", "flyer", 0)
    assert on.run_key("DQN", "pendulum", 0) == paper.run_key("DQN", "pendulum", 0)

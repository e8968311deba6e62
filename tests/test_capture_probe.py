"""analysis.probe.capture_probe: a DDPG capture run's critic and replay targets, read from its checkpoint
(docs/capture-hold.md), checked on tiny runs whose capture box is wide enough to be entered at once."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from lqrrepro.analysis.probe import capture_probe, closed_loop_return, rest_values
from lqrrepro.envs import make_task
from lqrrepro.learn.cohort import train_cohort
from lqrrepro.learn.sink import ListSink
from lqrrepro.recipe import load_recipe

torch.set_num_threads(1)

TINY = [
    "network.hidden=[8,8]",
    "replay.updates_per_step=1",
    "ddpg.warmup_transitions=20",
    "pendulum.protocol.learning_episodes=4",
    # the start (angle error pi) lies outside, nearly every state after it inside: capture ends galore
    "pendulum.capture.half_width=[3.0, 40.0]",
]


def _probe(tmp_path, variant: str, *extra: str):  # noqa: ANN202
    recipe = load_recipe("paper", [*TINY, *extra])
    train_cohort(recipe, variant, "pendulum", [0], ListSink(), checkpoint_dir=tmp_path)
    ckpt = torch.load(tmp_path / f"{recipe.run_key(variant, 'pendulum', 0)}.pt", weights_only=True)
    return ckpt, recipe


@pytest.mark.parametrize("absorbing", [True, False])
def test_capture_ends_have_exact_targets_only_when_absorbing(tmp_path, absorbing: bool) -> None:
    ckpt, recipe = _probe(
        tmp_path, "DDPG-LQR", f"embedding.capture_terminal_absorbing={str(absorbing).lower()}"
    )
    states, memory = capture_probe(ckpt, recipe, [-0.5, 0.0, 0.05, 0.5])
    assert list(states["in_box"]) == [True, True, True, True]  # the test's box is 3 rad wide
    assert np.all(np.abs(states["mu"]) <= 3.0)
    assert memory["capture_end_rows"] > 0 and memory["reward_max"] <= 0.0
    assert memory["capture_end_absorbing_mean"] == (1.0 if absorbing else 0.0)
    exact = np.isclose(memory["capture_end_target_mean"], memory["capture_end_scaled_reward_mean"], rtol=1e-9)
    assert (
        exact == absorbing
    )  # bootstrapped ends add gamma^n Q'(s_last), which an untrained critic makes nonzero
    assert memory["last_test_return"] <= 0.0 and memory["learning_steps"] == 400


def test_capture_probe_refuses_a_run_without_the_capture_embedding(tmp_path) -> None:
    ckpt, recipe = _probe(tmp_path, "DDPG")
    with pytest.raises(ValueError, match="DDPG capture runs, not DDPG"):
        capture_probe(ckpt, recipe, [0.0])


@pytest.mark.parametrize("variant", ["DDPG", "DDPG-LQR"])
def test_closed_loop_return_replays_the_last_greedy_test(tmp_path, variant: str) -> None:
    # 10 learning episodes: the last test (after episode 10) reads the networks the checkpoint holds
    ckpt, recipe = _probe(tmp_path, variant, "pendulum.protocol.learning_episodes=10")
    task = make_task(recipe, "pendulum")
    last = ckpt["last_trace"]
    start = task.observe(task.test_start(1))
    undiscounted = load_recipe(
        "paper", [*TINY, "pendulum.protocol.gamma=1.0", "pendulum.protocol.reward_scale=1.0"]
    )
    G, final = closed_loop_return(ckpt, undiscounted, start, horizon=task.steps_per_episode)
    # the test's own trajectory, to float rounding (the probe evaluates the actor outside the learner's
    # batched call); a different policy or step would be off by far more
    assert G[0] == pytest.approx(last["return"], rel=1e-12)
    np.testing.assert_allclose(final[0], last["trace"]["obs"][-1], rtol=1e-10)
    # discounted and scaled, the recipe's own: what its critic estimates
    G_recipe, _ = closed_loop_return(ckpt, recipe, start, horizon=task.steps_per_episode)
    rewards = np.asarray(last["trace"]["reward"])
    expected = np.sum(0.99 ** np.arange(len(rewards)) * 0.1 * rewards)
    assert G_recipe[0] == pytest.approx(expected, rel=1e-12)
    states = rest_values(ckpt, recipe, [0.0, 0.3], horizon=50)
    np.testing.assert_allclose(states["q_excess"], states["q_mu"] - states["closed_loop"])


def test_closed_loop_return_refuses_the_integrated_action(tmp_path) -> None:
    ckpt, recipe = _probe(tmp_path, "DDPG-LQR-IA")
    with pytest.raises(ValueError, match="not DDPG-LQR-IA"):
        closed_loop_return(ckpt, recipe, np.zeros((1, 2)), horizon=5)

"""The twelve variants through the engine's cohort loop: records, diagnostics, the capture sMDP transitions in
the replay memory, resume and cohort invariance with the embeddings' state (gains, LLR memory, pending
transition)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from lqrrepro.envs import TASKS
from lqrrepro.learn.cohort import train_cohort
from lqrrepro.learn.sink import ListSink
from lqrrepro.learn.variants import VARIANTS
from lqrrepro.recipe import load_recipe

torch.set_num_threads(1)

# tiny runs: short episodes, a test after every learning episode, one minibatch update per step
TINY = [
    "network.hidden=[8,8]",
    "replay.updates_per_step=1",
    "protocol.test_interval=1",
    "ddpg.warmup_transitions=10",
    "pendulum.steps_per_episode=30",
    "pendulum.protocol.learning_episodes=2",
    "cartpole.steps_per_episode=30",
    "cartpole.protocol.learning_episodes=2",
    "flyer.steps_per_episode=60",
    "flyer.protocol.learning_steps=120",
]
WIDE_BOX = "pendulum.capture.half_width=[2.8,40.0]"
"a capture box the hanging start is outside of but a few swings enter (LQR capture is exercised)"


def tiny(*extra: str):
    return load_recipe("paper", [*TINY, *extra])


def returns(sink: ListSink, seed: int) -> list[float]:
    return [r.return_ for r in sink.records if r.seed == seed]


@pytest.mark.parametrize("env", TASKS)
@pytest.mark.parametrize("variant", list(VARIANTS))
def test_every_variant_runs_a_short_cohort_and_reports(variant, env):
    sink = ListSink()
    result = train_cohort(tiny(), variant, env, [0, 1], sink)
    assert result.finished == {0: True, 1: True}
    for seed in (0, 1):
        recs = [r for r in sink.records if r.seed == seed]
        assert recs and all(np.isfinite(r.return_) for r in recs)
        diag = sink.diagnostics[seed]
        if VARIANTS[variant].embedding == "none":
            continue
        assert diag["steps"] == recs[-1].learning_steps
        assert 0.0 <= diag["lqr_share"] <= 1.0 and diag["lqr_steps"] == round(
            diag["lqr_share"] * diag["steps"]
        )
        if VARIANTS[variant].learned_dynamics:
            assert (
                len(diag["gain_distance"]) == len(diag["resolve_learning_steps"]) == diag["lqr_attempts"] >= 1
            )
            assert diag["lqr_failures"] == sum(1 for d in diag["gain_distance"] if np.isnan(d))
        else:
            assert "gain_distance" not in diag


@pytest.mark.parametrize("variant", ["DQN-LQR", "DDPG-LQR-LD"])
def test_capture_stores_smdp_transitions_in_the_cohort(variant, tmp_path):
    recipe = tiny(WIDE_BOX, "pendulum.protocol.learning_episodes=4")
    sink = ListSink()
    train_cohort(recipe, variant, "pendulum", [0], sink, checkpoint_dir=tmp_path)
    diag = sink.diagnostics[0]
    assert 0.0 < diag["lqr_share"] < 1.0
    ckpt = torch.load(tmp_path / f"{recipe.run_key(variant, 'pendulum', 0)}.pt", weights_only=True)
    replay = ckpt["replay"]
    n = replay["n_steps"]
    # every learning step is in exactly one transition, stored or still pending (the hanging start is outside
    # the box, so the LQR never acts without an RL transition running)
    assert int(n.sum()) + _pending_steps(ckpt) == diag["steps"]
    assert (n > 1).any()  # transitions that lasted while the LQR was in control
    # an sMDP transition ends where the LQR let go: outside the box, unless the episode ended inside
    half = np.array([2.8, 40.0])
    outside = ~np.all(np.abs(replay["next_obs"].numpy() - [np.pi, 0.0]) <= half, axis=1)
    assert (outside | replay["absorbing"].numpy())[n.numpy() > 1].all()


def _pending_steps(ckpt) -> int:
    smdp = {k.removeprefix("smdp/"): v for k, v in ckpt["learner"].items() if k.startswith("smdp/")}
    return int(smdp["n_steps"]) if bool(smdp["pending"]) else 0


@pytest.mark.parametrize("variant", ["DQN-LQR-IA-LD", "DDPG-LQR"])
def test_stop_and_resume_is_bit_identical_with_the_embedding_state(variant, tmp_path):
    recipe = tiny(WIDE_BOX, "pendulum.protocol.learning_episodes=4")
    reference = ListSink()
    train_cohort(recipe, variant, "pendulum", [0, 1], reference)
    calls = {"n": 0}

    def stop_mid_episode() -> bool:
        calls["n"] += 1
        return calls["n"] > 47

    first, second = ListSink(), ListSink()
    r1 = train_cohort(
        recipe, variant, "pendulum", [0, 1], first, checkpoint_dir=tmp_path, should_stop=stop_mid_episode
    )
    assert r1.finished == {0: False, 1: False}
    r2 = train_cohort(recipe, variant, "pendulum", [1, 0], second, checkpoint_dir=tmp_path)
    assert r2.resumed == {0: True, 1: True}
    for seed in (0, 1):
        assert returns(first, seed) + returns(second, seed) == returns(reference, seed)
        assert second.diagnostics[seed] == reference.diagnostics[seed]


# the cart-pole's DQN-LQR-A-LD: seeds unsolved in their tests choose the LQR option at other steps (issue 20)
@pytest.mark.parametrize(("variant", "env"), [("DQN-LQR-A-LD", "flyer"), ("DDPG-LQR-IA-LD", "pendulum"),
                                             ("DDPG-LQR", "pendulum"),
                                             ("DQN-LQR-A-LD", "cartpole")])  # fmt: skip
def test_cohort_invariance_with_the_embeddings(variant, env):
    recipe = tiny(WIDE_BOX, "ddpg.warmup_transitions=20")
    alone, together = ListSink(), ListSink()
    train_cohort(recipe, variant, env, [1], alone)
    train_cohort(recipe, variant, env, [0, 1, 2], together)
    assert returns(alone, 1) == returns(together, 1)
    assert alone.diagnostics[1] == together.diagnostics[1]

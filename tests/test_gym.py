"""The Gymnasium wrappers: API conformance, truncation lengths, seeding and the recipe argument."""

from __future__ import annotations

import warnings

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from lqrrepro.envs import make_task, task_classes, task_names
from lqrrepro.envs.gym import ENV_IDS, Flyer2DEnv, register_envs
from lqrrepro.recipe import load_recipe

TASK_OF_ID = {
    "lqrrepro/PendulumSwingup-v0": "pendulum",
    "lqrrepro/CartPoleSwingup-v0": "cartpole",
    "lqrrepro/Flyer2D-v0": "flyer",
}
ADVISORY = ("infinity", "symmetric and normalized")  # unbounded velocities, physical action units


def episode_length(env, action, **reset_kwargs):
    env.reset(**reset_kwargs)
    steps = 0
    while True:
        _, _, terminated, truncated, info = env.step(action)
        steps += 1
        assert terminated is False  # no absorbing states in any task
        if truncated:
            return steps, info


@pytest.mark.parametrize("env_id", list(ENV_IDS))
def test_check_env_passes(env_id):
    env = gymnasium.make(env_id)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped, skip_render_check=True)
    unexpected = [str(w.message) for w in caught if not any(a in str(w.message) for a in ADVISORY)]
    assert unexpected == []
    assert env.observation_space.dtype == np.float64 and env.action_space.dtype == np.float64


def test_ids_registered_once():
    register_envs()  # idempotent
    assert TASK_OF_ID.items() <= ENV_IDS.items()  # the paper's ids, unchanged
    assert sorted(ENV_IDS.values()) == sorted(task_names())  # and one per registered task
    for env_id in ENV_IDS:
        assert env_id in gymnasium.registry


@pytest.mark.parametrize("env_id", list(ENV_IDS))
def test_registration_declares_the_episode_length_and_the_bounds(env_id):
    name = ENV_IDS[env_id]
    task = make_task(load_recipe(task_classes()[name].default_recipe), name)
    env = gymnasium.make(env_id)
    assert env.spec.max_episode_steps == task.steps_per_episode
    low, high = env.observation_space.low, env.observation_space.high
    angles = list(task.angle_indices)
    assert (low[angles] == task.angle_interval[0]).all() and (high[angles] == task.angle_interval[1]).all()
    # A long random episode stays inside the declared Box (finite bounds are true bounds).
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(task.steps_per_episode):
        obs, *_ = env.step(rng.uniform(task.action_low, task.action_high))
        assert env.observation_space.contains(obs)


@pytest.mark.parametrize(
    ("env_id", "length"), [("lqrrepro/PendulumSwingup-v0", 100), ("lqrrepro/CartPoleSwingup-v0", 200)]
)
def test_truncation_at_steps_per_episode(env_id, length):
    env = gymnasium.make(env_id).unwrapped
    steps, info = episode_length(env, np.zeros(1), seed=0)
    assert steps == length and info["left_area"] is False


def test_flyer_hovers_400_steps_and_leaves_early_without_thrust():
    env = gymnasium.make("lqrrepro/Flyer2D-v0").unwrapped
    hover = (0.1 * 9.81 - 1.0) / 2
    steps, info = episode_length(env, np.array([hover, hover]), options={"test": True})
    assert steps == 400 and info["left_area"] is False
    steps, info = episode_length(env, np.zeros(2), options={"test": True})
    assert steps < 400 and info["left_area"] is True  # rose past the obstacle edge, y >= 1


@pytest.mark.parametrize("env_id", list(ENV_IDS))
def test_reset_draws_the_learning_start_from_default_rng(env_id):
    env = gymnasium.make(env_id).unwrapped
    name = ENV_IDS[env_id]
    task = make_task(load_recipe(task_classes()[name].default_recipe), name)
    obs, info = env.reset(seed=42)
    expected = task.observe(task.learning_start([np.random.default_rng(42)]))[0]
    np.testing.assert_array_equal(obs, expected)
    assert info["test"] is False
    np.testing.assert_array_equal(env.reset(options={"test": True})[0], task.observe(task.test_start(1))[0])


def test_flyer_learning_starts_differ_by_seed_and_repeat_by_seed():
    env = Flyer2DEnv()
    a, b, a_again = env.reset(seed=1)[0], env.reset(seed=2)[0], env.reset(seed=1)[0]
    assert not np.array_equal(a, b)
    np.testing.assert_array_equal(a, a_again)


def test_step_matches_the_task_function():
    env = gymnasium.make("lqrrepro/CartPoleSwingup-v0").unwrapped
    task = make_task(load_recipe("paper"), "cartpole")
    env.reset(seed=0)
    obs, reward, *_ = env.step(np.array([7.0]))
    result = task.step(task.test_start(1), np.array([[7.0]]))
    np.testing.assert_array_equal(obs, task.observe(result.next_state)[0])
    assert reward == result.reward[0]


def test_recipe_argument_is_used():
    recipe = load_recipe("paper", ["pendulum.steps_per_episode=5"])
    env = gymnasium.make("lqrrepro/PendulumSwingup-v0", recipe=recipe).unwrapped
    assert episode_length(env, np.zeros(1), seed=0)[0] == 5


def test_step_before_reset_is_an_error():
    with pytest.raises(RuntimeError, match="before reset"):
        Flyer2DEnv().step(np.zeros(2))

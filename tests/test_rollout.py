"""``lqrrepro rollout`` and the fixed-controller episode loop (control/rollout.py)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from lqrrepro.cli import app
from lqrrepro.control.rollout import run_test_episode
from lqrrepro.envs import make_task
from lqrrepro.envs.episode import run_episode
from lqrrepro.recipe import load_recipe

runner = CliRunner()
LQR_KEYS = {"env", "controller", "return", "steps", "A", "B", "gain", "feedforward"}


def _json(args: list[str]) -> dict:
    result = runner.invoke(app, ["rollout", *args, "--json"])
    assert result.exit_code == 0, result.output
    lines = result.stdout.strip().splitlines()
    assert len(lines) == 1
    return json.loads(lines[0])


@pytest.fixture(scope="module")
def recipe():
    return load_recipe("paper")


NO_OBSTACLE = ["--set", "flyer.obstacle=false"]


@pytest.mark.parametrize(
    ("env", "extra"), [("pendulum", []), ("cartpole", []), ("flyer", []), ("flyer", NO_OBSTACLE)]
)
def test_json_keys_and_shapes(recipe, env, extra):
    task = make_task(load_recipe("paper", extra[1:]), env)
    zero = _json([env, "--controller", "zero", *extra])
    assert set(zero) == {"env", "controller", "return", "steps"}
    assert zero["env"] == env and zero["controller"] == "zero"
    assert isinstance(zero["steps"], int) and 0 < zero["steps"] <= task.steps_per_episode
    lqr = _json([env, "--controller", "lqr", *extra])
    assert set(lqr) == LQR_KEYS
    n, m = task.obs_dim, task.action_dim
    assert np.shape(lqr["A"]) == (n, n) and np.shape(lqr["B"]) == (n, m)
    assert np.shape(lqr["gain"]) == (m, n) and np.shape(lqr["feedforward"]) == (m,)
    A, B, K = (np.array(lqr[k]) for k in ("A", "B", "gain"))
    assert np.abs(np.linalg.eigvals(A - B @ K)).max() < 1.0


def test_text_output():
    result = runner.invoke(app, ["rollout", "pendulum", "--controller", "zero"])
    assert result.exit_code == 0
    assert result.stdout.startswith("pendulum zero: return -4934.80220")
    assert "in 100 steps" in result.stdout


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["acrobot"], "Error: unknown environment 'acrobot'; valid: pendulum, cartpole, flyer"),
        (["pendulum", "--controller", "pid"], "Error: unknown controller 'pid'; valid: zero, lqr"),
        (["flyer", "--set", "flyer.obstacl=false"], "unknown key 'flyer.obstacl'"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(args, message):
    result = runner.invoke(app, ["rollout", *args])
    assert result.exit_code == 2
    assert result.stdout == ""
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0] and lines[0].startswith("Error: ")


def test_zero_action_hangs_still(recipe):
    # Hanging at rest with u = 0 is an equilibrium: every step costs the full angle error pi (weight 5
    # for the pendulum, 1 for the cart-pole) over the integer episode length, the reward on the next state.
    pend = run_test_episode(recipe, "pendulum", "zero")
    assert pend.steps == 100
    assert pend.return_ == pytest.approx(-5 * np.pi**2 * 100, rel=1e-12)  # GRL's template: -4934.8
    cart = run_test_episode(recipe, "cartpole", "zero")
    assert cart.steps == 200
    assert cart.return_ == pytest.approx(-1 * np.pi**2 * 200, rel=1e-12)


@pytest.mark.parametrize("obstacle", [True, False])
def test_zero_action_flyer_rises_past_the_obstacle_edge_and_leaves(recipe, obstacle):
    # a = 0: thrust 1 N against m g = 0.981 N, level, so y'' = 0.19 m/s^2 exactly and x stays at -0.4,
    # which is *not* inside the strict obstacle box (-0.4 < x): with or without obstacle the flyer rises
    # through y = 1 (non-absorbing termination). RK4 is exact for constant acceleration, so
    # y_k = -0.4 + 0.095 (0.05 k)^2, and the reward is scored on the state before each step.
    r = recipe.replace({"flyer.obstacle": obstacle})
    ro = run_test_episode(r, "flyer", "zero")
    c = r.flyer
    acc = 2 * c.thrust_offset / c.mass - c.gravity
    t = c.control_step * np.arange(c.steps_per_episode + 1)
    y = c.start[1] + 0.5 * acc * t**2
    steps = int(np.argmax(y >= c.area))  # first state at or beyond the area edge
    assert ro.steps == steps == 77
    expected = -0.5 * (c.start[0] ** 2 + y[:steps] ** 2).sum()
    assert ro.return_ == pytest.approx(expected, rel=1e-10)
    np.testing.assert_array_equal(ro.episode.obs[0, : steps + 1, 0], -0.4)


def test_lqr_cannot_swing_the_pendulum_up(recipe):
    # From hanging down the angle error is pi and K pi >> 3 V, so the LQR saturates; the motor's 3 V
    # torque (K/R) 3 = 0.017 N m is below the gravity torque m g l = 0.023 N m, and the motor's own back-EMF
    # damping eats the swing: the pendulum never comes near upright.
    ro = run_test_episode(recipe, "pendulum", "lqr")
    c = recipe.pendulum
    assert ro.lqr.K[0, 0] * np.pi > c.action_max[0]
    assert c.torque_constant / c.resistance * c.action_max[0] < c.mass * c.gravity * c.length
    assert ro.steps == 100
    acts = ro.episode.actions[0, :, 0]
    assert np.all(acts == c.action_max[0])  # saturated the whole episode
    angle_error = np.abs(ro.episode.obs[0, :, 0] - np.pi)
    assert angle_error.min() > 1.0  # never within 1 rad of upright, far outside the capture box
    # it does lift the pendulum part of the way, which beats hanging still despite the 9/step voltage cost
    assert ro.return_ > run_test_episode(recipe, "pendulum", "zero").return_
    # same episode as a constant +3 V policy run through the library loop
    task = make_task(recipe, "pendulum")
    same = run_episode(task, lambda obs: np.full((obs.shape[0], 1), 3.0), task.test_start(1))
    assert same.return_[0] == ro.return_


def test_lqr_cartpole_from_hanging_saturates_at_the_end_stop(recipe):
    ro = run_test_episode(recipe, "cartpole", "lqr")
    acts = ro.episode.actions[0, :, 0]
    assert ro.steps == 200
    assert acts.min() == -15.0 and acts.max() == 15.0  # clipped to the action range
    x = ro.episode.obs[0, :, 0]
    assert np.abs(x).max() < 2.5  # the end stop at 2.4 holds the cart (it may overshoot slightly)
    assert ro.return_ < 0


def test_lqr_flyer_hovers_at_the_goal_only_without_the_obstacle(recipe):
    free = run_test_episode(recipe.replace({"flyer.obstacle": False}), "flyer", "lqr")
    assert free.steps == 400
    np.testing.assert_allclose(free.episode.obs[0, -1], 0.0, atol=1e-3)
    np.testing.assert_allclose(free.lqr.u_ff, -0.0095, atol=1e-7)
    assert np.all(np.abs(free.episode.actions) <= 0.1)
    blocked = run_test_episode(recipe, "flyer", "lqr")
    assert blocked.steps == 400
    x, y = blocked.episode.obs[0, -1, :2]
    # the straight path to the goal runs into the slab from below: the flyer ends pressed under it
    assert -0.4 < x < 0.1 and -0.3 < y < -0.2
    assert blocked.return_ < free.return_


def test_run_episode_batches_and_freezes_finished_seeds(recipe):
    task = make_task(recipe, "flyer")
    start = np.tile(task.test_start(1), (3, 1))
    start[1, 1] = 0.9  # starts near the top: leaves the area first
    ep = run_episode(task, lambda obs: np.zeros((obs.shape[0], 2)), start)
    assert ep.steps[1] < ep.steps[0] == ep.steps[2] == 77
    assert ep.return_[0] == ep.return_[2]
    last = ep.steps[1]
    np.testing.assert_array_equal(ep.obs[1, last:], np.broadcast_to(ep.obs[1, last], ep.obs[1, last:].shape))
    assert np.all(ep.rewards[1, last:] == 0)

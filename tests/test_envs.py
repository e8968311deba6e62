"""The three tasks against GRL's equations (grl-facts 1.1-1.4), an independent integrator and hand values."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from lqrrepro.envs import TASKS, CartPoleTask, FlyerTask, PendulumTask, UnknownTask, make_task, rk4
from lqrrepro.errors import LqrreproError
from lqrrepro.recipe import load_recipe

PI = math.pi


@pytest.fixture(scope="module")
def recipe():
    return load_recipe("paper")


@pytest.fixture(scope="module")
def pendulum(recipe) -> PendulumTask:
    return make_task(recipe, "pendulum")


@pytest.fixture(scope="module")
def cartpole(recipe) -> CartPoleTask:
    return make_task(recipe, "cartpole")


@pytest.fixture(scope="module")
def cartpole_correct(recipe) -> CartPoleTask:
    return make_task(recipe.replace({"cartpole.correct_dynamics": True}), "cartpole")


@pytest.fixture(scope="module")
def flyer(recipe) -> FlyerTask:
    return make_task(recipe, "flyer")


def hover_action(flyer: FlyerTask) -> np.ndarray:
    c = flyer.config
    per_side = (c.mass * c.gravity - 2 * c.thrust_offset) / 2  # -0.0095 N
    return np.array([[per_side, per_side]])


# ---- textbook equations, written out independently of the package, for scipy's integrator ----------


def pendulum_ode(c, u):
    def f(_t, s):
        theta, omega = s
        k, r = c.torque_constant, c.resistance
        acc = (
            c.mass * c.gravity * c.length * math.sin(theta)
            - c.damping * omega
            - k * k / r * omega
            + k / r * u
        ) / c.inertia
        return [omega, acc]

    return f


def barto_cartpole_ode(c, force, centripetal_uses_theta):
    """Barto et al. (1983); state [x, theta, x_dot, theta_dot]; no end stops (|x| stays < 2.4 here)."""

    def f(_t, s):
        x, th, xd, thd = s
        w = th if centripetal_uses_theta else thd
        mt = c.cart_mass + c.pole_mass
        temp = (force + c.pole_mass * c.half_length * w * w * math.sin(th)) / mt
        thdd = (c.gravity * math.sin(th) - math.cos(th) * temp) / (
            c.half_length * (4 / 3 - c.pole_mass * math.cos(th) ** 2 / mt)
        )
        xdd = temp - c.pole_mass * c.half_length * thdd * math.cos(th) / mt
        return [xd, thd, xdd, thdd]

    return f


def flyer_ode(c, a_left, a_right):
    """Free flight (no wall, no obstacle contact on the path)."""

    def f(_t, s):
        _x, _y, th, xd, yd, thd = s
        thrust = 1.0 + a_left + a_right
        inertia = c.mass * 4 * c.arm_length**2 / 12
        return [
            xd,
            yd,
            thd,
            -thrust * math.sin(th) / c.mass,
            thrust * math.cos(th) / c.mass - c.gravity,
            (a_right - a_left) * c.arm_length / inertia,
        ]

    return f


def reference_step(ode, state, dt):
    sol = solve_ivp(ode, (0.0, dt), state, method="DOP853", rtol=1e-11, atol=1e-12)
    return sol.y[:, -1]


# ---- RK4 against scipy -------------------------------------------------------------------------


def test_rk4_is_fourth_order_exact_on_a_cubic():
    # d x / dt = 3 t^2 written autonomously: state [x, t]; RK4 integrates polynomials of degree <= 4 exactly.
    deriv = lambda s, a: np.stack([3 * s[:, 1] ** 2 + a[:, 0], np.ones(len(s))], axis=1)  # noqa: E731
    out = rk4(deriv, np.array([[0.0, 0.0]]), np.array([[1.0]]), 2.0, 1)
    np.testing.assert_allclose(out, [[8.0 + 2.0, 2.0]], rtol=0, atol=1e-12)


def test_pendulum_rk4_matches_solve_ivp(pendulum):
    rng = np.random.default_rng(0)
    states = np.column_stack([rng.uniform(-PI, PI, 8), rng.uniform(-5, 5, 8)])
    actions = rng.uniform(-3, 3, (8, 1))
    ours = pendulum.step(states, actions).next_state
    for i in range(8):
        ref = reference_step(pendulum_ode(pendulum.config, actions[i, 0]), states[i], pendulum.control_step)
        np.testing.assert_allclose(ours[i], ref, rtol=0, atol=1e-6)


@pytest.mark.parametrize("correct", [False, True])
def test_cartpole_rk4_matches_solve_ivp_of_barto_equations(cartpole, cartpole_correct, correct):
    task = cartpole_correct if correct else cartpole
    rng = np.random.default_rng(1)
    states = np.column_stack(
        [rng.uniform(-1.5, 1.5, 8), rng.uniform(-PI, PI, 8), rng.uniform(-2, 2, 8), rng.uniform(-3, 3, 8)]
    )
    actions = rng.uniform(-15, 15, (8, 1))
    ours = task.step(states, actions).next_state
    for i in range(8):
        ode = barto_cartpole_ode(task.config, actions[i, 0], centripetal_uses_theta=not correct)
        np.testing.assert_allclose(
            ours[i], reference_step(ode, states[i], task.control_step), rtol=0, atol=1e-6
        )


def test_flyer_rk4_matches_solve_ivp_away_from_obstacle_and_walls(flyer):
    rng = np.random.default_rng(2)
    states = np.column_stack(
        [
            rng.uniform(0.2, 0.8, 8),
            rng.uniform(0.0, 0.8, 8),
            rng.uniform(-PI, PI, 8),
            rng.uniform(-1, 1, 8),
            rng.uniform(-1, 1, 8),
            rng.uniform(-2, 2, 8),
        ]
    )
    actions = rng.uniform(-0.1, 0.1, (8, 2))
    ours = flyer.step(states, actions).next_state
    for i in range(8):
        ode = flyer_ode(flyer.config, *actions[i])
        np.testing.assert_allclose(
            ours[i], reference_step(ode, states[i], flyer.control_step), rtol=0, atol=1e-6
        )


# ---- cart-pole: GRL's centripetal term, end stops -----------------------------------------------


def test_cartpole_buggy_and_correct_dynamics_differ(cartpole, cartpole_correct):
    state = np.array([[0.0, 1.0, 0.0, 3.0]])  # theta != theta_dot
    action = np.zeros((1, 1))
    buggy = cartpole.state_derivative(state, action)
    correct = cartpole_correct.state_derivative(state, action)
    assert abs(buggy[0, 3] - correct[0, 3]) > 0.1
    # correct: Barto's equations with theta_dot in the centripetal term
    np.testing.assert_allclose(
        correct[0],
        barto_cartpole_ode(cartpole.config, 0.0, centripetal_uses_theta=False)(0, state[0]),
        atol=1e-12,
    )
    np.testing.assert_allclose(
        buggy[0],
        barto_cartpole_ode(cartpole.config, 0.0, centripetal_uses_theta=True)(0, state[0]),
        atol=1e-12,
    )


def test_cartpole_end_stop_freezes_outward_motion_at_every_stage(cartpole):
    outward = cartpole.step(
        np.array([[2.5, 0.3, 1.0, 0.0], [-2.5, 0.3, -1.0, 0.0]]), np.array([[15.0], [-15.0]])
    )
    np.testing.assert_array_equal(outward.next_state[:, 0], [2.5, -2.5])  # position never changes
    assert 0 < outward.next_state[0, 2] <= 1.0 and -1.0 <= outward.next_state[1, 2] < 0  # velocity not reset
    inward = cartpole.step(np.array([[2.5, 0.3, -1.0, 0.0]]), np.array([[0.0]]))
    assert inward.next_state[0, 0] < 2.5 - 0.04
    assert not outward.terminated.any()  # no termination at the stops


# ---- flyer: obstacle, walls, exit ----------------------------------------------------------------


def run(task, state, action, steps):
    """States after each step (steps+1, ns) and the step index of the first termination (or None)."""
    states = [state[0]]
    for k in range(steps):
        result = task.step(state, action)
        state = result.next_state
        states.append(state[0])
        if result.terminated[0]:
            return np.array(states), k + 1
    return np.array(states), None


@pytest.mark.parametrize("thrust", ["zero", "full"])
def test_flyer_cannot_rise_through_the_obstacle_from_below(flyer, thrust):
    action = np.zeros((1, 2)) if thrust == "zero" else np.array([[0.1, 0.1]])
    states, ended = run(flyer, np.array([[-0.3, -0.4, 0, 0, 0, 0]]), action, flyer.steps_per_episode)
    assert ended is None
    np.testing.assert_array_equal(states[:, 0], -0.3)  # level: no sideways motion
    assert states[:, 1].max() < -0.2
    assert states[-1, 1] > -0.3  # it did enter the slab and got stuck there
    assert states[-1, 4] > 0  # y_dot frozen positive, never reset


def test_flyer_passes_down_through_the_obstacle_from_above(flyer):
    states, _ = run(flyer, np.array([[-0.3, 0.0, 0, 0, 0, 0]]), np.array([[-0.1, -0.1]]), 60)
    assert states[-1, 1] < -0.35


def test_flyer_test_start_zero_action_passes_the_obstacle_edge_and_leaves(flyer):
    start = flyer.test_start(1)
    np.testing.assert_array_equal(start, [[-0.4, -0.4, 0, 0, 0, 0]])
    states, ended = run(flyer, start, np.zeros((1, 2)), flyer.steps_per_episode)
    np.testing.assert_array_equal(states[:, 0], -0.4)  # x = -0.4 exactly: not inside (strict)
    assert ended is not None and ended < flyer.steps_per_episode  # rose past the slab to y >= 1
    assert states[-1, 1] >= 1.0 and states[-2, 1] < 1.0
    # a hair to the right it is inside the x-range and is stopped by the slab
    nudged, ended = run(flyer, start + [[1e-9, 0, 0, 0, 0, 0]], np.zeros((1, 2)), flyer.steps_per_episode)
    assert ended is None and nudged[:, 1].max() < -0.2


def test_flyer_walls_stop_outward_motion(recipe):
    task = make_task(recipe.replace({"flyer.area": 2.0}), "flyer")  # keep flying past the wall
    state = np.array([[1.05, 0.5, 0.3, 0.5, 0.0, 0.0]])  # beyond x = 1, tilted left: x_ddot < 0
    deriv = task.state_derivative(state, np.zeros((1, 2)))
    assert deriv[0, 0] == 0.0 and deriv[0, 3] < 0  # dx/dt stopped, inward acceleration kept
    deriv = task.state_derivative(np.array([[1.05, 0.5, -0.3, 0.5, 0.0, 0.0]]), np.zeros((1, 2)))
    assert deriv[0, 0] == 0.0 and deriv[0, 3] == 0.0


def test_flyer_hover_lasts_the_whole_episode(flyer):
    _, ended = run(flyer, flyer.test_start(1), hover_action(flyer), flyer.steps_per_episode)
    assert ended is None


def test_flyer_terminates_on_leaving_the_area(flyer):
    result = flyer.step(np.array([[0.99, 0.0, 0, 1.0, 0, 0], [0.0, 0.0, 0, 0, 0, 0]]), np.zeros((2, 2)))
    np.testing.assert_array_equal(result.terminated, [True, False])


def test_pendulum_and_cartpole_never_terminate(pendulum, cartpole):
    for task in (pendulum, cartpole):
        rng = np.random.default_rng(3)
        state = task.test_start(4)
        for _ in range(task.steps_per_episode):
            result = task.step(state, rng.uniform(task.action_low, task.action_high, (4, task.action_dim)))
            assert not result.terminated.any()
            state = result.next_state


def test_episode_lengths_are_integer_steps(pendulum, cartpole, flyer):
    assert (pendulum.steps_per_episode, cartpole.steps_per_episode, flyer.steps_per_episode) == (
        100,
        200,
        400,
    )
    assert pendulum.steps_per_episode * pendulum.control_step == pytest.approx(3.0)
    assert cartpole.steps_per_episode * cartpole.control_step == pytest.approx(10.0)
    assert flyer.steps_per_episode * flyer.control_step == pytest.approx(20.0)


# ---- rewards: which state, hand values -----------------------------------------------------------


def test_pendulum_reward_is_on_the_next_state_with_the_clipped_action(pendulum):
    hand = -5 * (4.0 - 2 * PI) ** 2 - 0.1 * 1.0**2 - 3.0**2  # theta' = 4 wraps to 4 - 2 pi
    assert pendulum.reward(np.array([[4.0, 1.0]]), np.array([[3.0]]))[0] == pytest.approx(hand, rel=1e-14)
    assert pendulum.reward(np.array([[-4.0, 1.0]]), np.array([[3.0]]))[0] == pytest.approx(hand, rel=1e-14)
    state = np.array([[3.0, 2.0]])
    result = pendulum.step(state, np.array([[5.0]]))  # clipped to 3
    np.testing.assert_array_equal(result.next_state, pendulum.step(state, np.array([[3.0]])).next_state)
    theta, omega = result.next_state[0]
    a = math.fmod(abs(theta), 2 * PI)
    a = a - 2 * PI if a > PI else a
    assert result.reward[0] == pytest.approx(-5 * a**2 - 0.1 * omega**2 - 9.0, rel=1e-14)
    assert result.reward[0] != pytest.approx(pendulum.reward(state, np.array([[3.0]]))[0])
    # hanging still with no voltage: -5 pi^2 per step, -4934.8 per episode (GRL's template)
    state, total = pendulum.test_start(1), 0.0
    for _ in range(pendulum.steps_per_episode):
        result = pendulum.step(state, np.zeros((1, 1)))
        state, total = result.next_state, total + result.reward[0]
    assert total == pytest.approx(-4934.8022, abs=1e-3)


def test_cartpole_reward_is_on_the_next_state(cartpole):
    state = np.array([[0.5, 2.0, 1.0, -2.0]])
    result = cartpole.step(state, np.array([[10.0]]))
    x, theta, x_dot, theta_dot = result.next_state[0]
    a = math.fmod(abs(theta), 2 * PI)
    a = a - 2 * PI if a > PI else a
    assert result.reward[0] == pytest.approx(
        -2 * x**2 - 0.1 * x_dot**2 - a**2 - 0.1 * theta_dot**2, rel=1e-14
    )
    assert cartpole.reward(np.array([[1.0, 5.0, 2.0, 3.0]]), np.array([[15.0]]))[0] == pytest.approx(
        -2 - 0.4 - (5.0 - 2 * PI) ** 2 - 0.9, rel=1e-14
    )


def test_flyer_reward_is_on_the_previous_state_with_fmod_pi(flyer):
    state = np.array([[0.1, 0.2, 4.0, 0.5, -0.5, 1.0]])
    action = np.array([[0.05, -0.02]])
    hand = -0.5 * (0.1**2 + 0.2**2 + (4.0 - PI) ** 2) - 0.5 * (0.05**2 + 0.02**2)
    result = flyer.step(state, action)
    assert result.reward[0] == pytest.approx(hand, rel=1e-14)
    assert result.reward[0] != pytest.approx(flyer.reward(result.next_state, action)[0])
    # fmod keeps the sign and is not a wrap: -4 -> -(4 - pi); upside down costs nothing
    assert flyer.reward(np.array([[0, 0, -4.0, 0, 0, 0]]), np.zeros((1, 2)))[0] == pytest.approx(
        -0.5 * (4.0 - PI) ** 2, rel=1e-14
    )
    assert flyer.reward(np.array([[0, 0, PI, 0, 0, 0]]), np.zeros((1, 2)))[0] == 0.0


# ---- batching, starts, observations ----------------------------------------------------------------


@pytest.mark.parametrize("name", TASKS)
def test_batched_step_equals_per_seed_loop(recipe, name):
    task = make_task(recipe, name)
    rng = np.random.default_rng(4)
    S = 7
    states = rng.normal(0, 1, (S, task.state_dim))
    if name == "flyer":
        states[:3, :2] = [[-0.2, -0.25], [1.1, 0.0], [0.0, -1.05]]  # inside the slab, beyond walls
    if name == "cartpole":
        states[:2, 0] = [2.45, -2.45]
    actions = rng.uniform(task.action_low, task.action_high, (S, task.action_dim)) * 1.5
    batched = task.step(states, actions)
    for i in range(S):
        single = task.step(states[i : i + 1], actions[i : i + 1])
        np.testing.assert_array_equal(batched.next_state[i], single.next_state[0])
        np.testing.assert_array_equal(batched.reward[i], single.reward[0])
        np.testing.assert_array_equal(batched.terminated[i], single.terminated[0])


def test_flyer_learning_starts_reproducible_per_seed_and_test_start_exact(flyer):
    seeds = [11, 12, 13]
    first = flyer.learning_start([np.random.default_rng(s) for s in seeds])
    again = flyer.learning_start([np.random.default_rng(s) for s in seeds])
    np.testing.assert_array_equal(first, again)
    alone = flyer.learning_start([np.random.default_rng(12)])
    np.testing.assert_array_equal(first[1], alone[0])  # a seed's draw does not depend on the others
    assert len({tuple(row) for row in first}) == 3
    np.testing.assert_array_equal(first[:, 3:], 0.0)  # stddev 0 for the velocities
    many = flyer.learning_start([np.random.default_rng(s) for s in range(2000)])
    np.testing.assert_allclose(many[:, :3].mean(axis=0), [-0.4, -0.4, 0.0], atol=0.01)
    np.testing.assert_allclose(many[:, :3].std(axis=0), [0.1, 0.1, 0.1], atol=0.01)
    np.testing.assert_array_equal(flyer.test_start(2), [[-0.4, -0.4, 0, 0, 0, 0]] * 2)


def test_pendulum_and_cartpole_start_hanging_at_rest(pendulum, cartpole):
    rngs = [np.random.default_rng(0), np.random.default_rng(1)]
    np.testing.assert_array_equal(pendulum.learning_start(rngs), [[PI, 0.0]] * 2)
    np.testing.assert_array_equal(pendulum.test_start(1), [[PI, 0.0]])
    np.testing.assert_array_equal(cartpole.learning_start(rngs), [[0.0, PI, 0.0, 0.0]] * 2)
    np.testing.assert_array_equal(cartpole.test_start(1), [[0.0, PI, 0.0, 0.0]])


def test_observations_follow_grl_conventions(pendulum, cartpole, flyer):
    # pendulum: obs angle = fmod(theta + pi, 2 pi) in [0, 2 pi); upright = pi, hanging = 0
    obs = pendulum.observe(np.array([[PI, 1.0], [0.0, 2.0], [-0.5, 0.0], [0.5 + 6 * PI, 0.0]]))
    np.testing.assert_allclose(obs, [[0.0, 1.0], [PI, 2.0], [PI - 0.5, 0.0], [PI + 0.5, 0.0]], atol=1e-12)
    assert np.all((obs[:, 0] >= 0) & (obs[:, 0] < 2 * PI))
    # cart-pole: [x, a, x_dot, theta_dot], a = (theta + pi) mod 2 pi
    np.testing.assert_allclose(cartpole.observe(np.array([[1.0, 0.0, 2.0, 3.0]])), [[1.0, PI, 2.0, 3.0]])
    np.testing.assert_allclose(
        cartpole.observe(np.array([[1.0, -PI - 0.25, 2.0, 3.0]])), [[1.0, 2 * PI - 0.25, 2, 3]]
    )
    # flyer: theta wrapped to [-pi, pi)
    obs = flyer.observe(np.array([[0.1, 0.2, PI, 1, 2, 3], [0, 0, 4.0, 0, 0, 0], [0, 0, -PI, 0, 0, 0]]))
    np.testing.assert_allclose(obs[:, 2], [-PI, 4.0 - 2 * PI, -PI], atol=1e-12)
    np.testing.assert_array_equal(obs[0, [0, 1, 3, 4, 5]], [0.1, 0.2, 1, 2, 3])


@pytest.mark.parametrize("name", TASKS)
def test_state_from_obs_inverts_observe(recipe, name):
    task = make_task(recipe, name)
    obs = task.observe(np.random.default_rng(5).normal(0, 2, (5, task.state_dim)))
    np.testing.assert_allclose(task.observe(task.state_from_obs(obs)), obs, atol=1e-12)
    np.testing.assert_allclose(
        task.obs_step(obs, np.zeros((5, task.action_dim))),
        task.observe(task.step(task.state_from_obs(obs), np.zeros((5, task.action_dim))).next_state),
    )


def test_features_follow_grl_projectors(pendulum, cartpole, flyer):
    a, w = 1.0, 2.0
    np.testing.assert_allclose(
        pendulum.features(np.array([[a, w]])),
        [[math.sin(a), math.cos(a), (w + 12 * PI) / (24 * PI)]],
        rtol=1e-12,
    )
    x, a, xd, w = 1.2, 2.0, -3.0, 4.0
    np.testing.assert_allclose(
        cartpole.features(np.array([[x, a, xd, w]])),
        [[(x + 2.4) / 4.8, math.sin(a), math.cos(a), (xd + 10) / 20, (w + 5 * PI) / (10 * PI)]],
        rtol=1e-12,
    )
    o = [0.1, -0.2, 0.7, 1.0, -2.0, 3.0]
    np.testing.assert_allclose(
        flyer.features(np.array([o])),
        [[0.1, -0.2, math.sin(0.7), math.cos(0.7), 0.1, -0.2, 3.0 / (10 * PI)]],
        rtol=1e-12,
    )
    for task in (pendulum, cartpole, flyer):
        assert task.features(task.observe(task.test_start(3))).shape == (3, task.feature_dim)


def test_goal_is_an_equilibrium(pendulum, cartpole, flyer):
    for task in (pendulum, cartpole):
        goal = task.goal_obs[None, :]
        np.testing.assert_allclose(task.obs_step(goal, np.zeros((1, 1))), goal, atol=1e-12)
    goal = flyer.goal_obs[None, :]
    np.testing.assert_allclose(flyer.obs_step(goal, hover_action(flyer)), goal, atol=1e-12)
    np.testing.assert_allclose(pendulum.goal_obs, [PI, 0])
    np.testing.assert_allclose(cartpole.goal_obs, [0, PI, 0, 0])


def test_task_constants_come_from_the_recipe(pendulum, cartpole, flyer):
    np.testing.assert_array_equal(pendulum.discrete_actions, [[-3.0], [0.0], [3.0]])
    np.testing.assert_array_equal(cartpole.discrete_actions, [[-15.0], [0.0], [15.0]])
    assert flyer.discrete_actions.shape == (9, 2)
    assert {tuple(r) for r in flyer.discrete_actions} == {
        (a, b) for a in (-0.1, 0, 0.1) for b in (-0.1, 0, 0.1)
    }
    np.testing.assert_array_equal(pendulum.lqr_Q, np.diag([5.0, 0.1]))
    np.testing.assert_array_equal(cartpole.lqr_R, [[0.0]])
    np.testing.assert_array_equal(flyer.lqr_R, np.eye(2))
    assert (pendulum.state_dim, pendulum.obs_dim, pendulum.action_dim, pendulum.feature_dim) == (2, 2, 1, 3)
    assert (cartpole.state_dim, cartpole.obs_dim, cartpole.action_dim, cartpole.feature_dim) == (4, 4, 1, 5)
    assert (flyer.state_dim, flyer.obs_dim, flyer.action_dim, flyer.feature_dim) == (6, 6, 2, 7)
    with pytest.raises(ValueError):
        flyer.action_high[0] = 1.0  # shared constants are read-only


def test_the_learners_action_encoders_on_a_task_and_capture(flyer, pendulum):
    import torch

    from lqrrepro.learn.ddpg import signed_encoder
    from lqrrepro.learn.dqn import unsigned_encoder

    action = torch.tensor([[0.05, -0.1]], dtype=torch.float64)
    np.testing.assert_allclose(signed_encoder(flyer.action_high)(action), [[0.5, -1.0]])
    np.testing.assert_allclose(unsigned_encoder(flyer.action_low, flyer.action_high)(action), [[0.75, 0.0]])
    obs = np.array([[PI + 0.05, 1.0], [PI + 0.2, 0.0], [PI, -PI - 0.1]])
    np.testing.assert_array_equal(pendulum.in_capture(obs), [True, False, False])


def test_unknown_task_names_the_valid_ones(recipe):
    with pytest.raises(UnknownTask, match="pendulum, cartpole, flyer") as info:
        make_task(recipe, "acrobot")
    assert isinstance(info.value, LqrreproError)
    assert "acrobot" in str(info.value)


def test_bad_shapes_are_reported(pendulum):
    with pytest.raises(ValueError, match=r"action must have shape \(S, 1\); found \(2,\)"):
        pendulum.step(pendulum.test_start(2), np.zeros(2))


def test_cartpole_paper_action_cost_switch(recipe):
    paper_text = make_task(recipe.replace({"cartpole.reward_action_weights": [1 / 15]}), "cartpole")
    state = np.array([[0.5, 2.0, 1.0, -2.0]])
    grl = make_task(recipe, "cartpole").reward(state, np.array([[15.0]]))
    assert paper_text.reward(state, np.array([[15.0]]))[0] == pytest.approx(grl[0] - 15.0, rel=1e-14)


@pytest.mark.parametrize("module", ["base", "pendulum", "cartpole", "flyer", "gym"])
def test_docstring_examples(module):
    import doctest
    import importlib

    result = doctest.testmod(importlib.import_module(f"lqrrepro.envs.{module}"))
    assert result.failed == 0

"""Linearisation, DARE, LQR gain, feedforward and the LQR action (control/linearize.py, control/lqr.py).

The analytic references are derived here from grl-facts section 1, independently of lqrrepro.envs: the
continuous-time Jacobians (Ac, Bc) of each task at its goal, discretised over one control step with
zero-order hold, [[A, B], [0, I]] = expm([[Ac, Bc], [0, 0]] dt).
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg

from lqrrepro.control.linearize import linearize
from lqrrepro.control.lqr import (
    dare_iteration,
    dare_residual,
    feedforward,
    known_model_lqr,
    lqr_action,
    lqr_gain,
    solve_dare,
)
from lqrrepro.envs import make_task
from lqrrepro.errors import LqrreproError
from lqrrepro.recipe import load_recipe

TASKS = ("pendulum", "cartpole", "flyer")


@pytest.fixture(scope="module")
def recipe():
    return load_recipe("paper")


@pytest.fixture(scope="module")
def controllers(recipe):
    return {env: (make_task(recipe, env), known_model_lqr(make_task(recipe, env))) for env in TASKS}


def _zoh(Ac: np.ndarray, Bc: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    n, m = Bc.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n], M[:n, n:] = Ac, Bc
    E = scipy.linalg.expm(M * dt)
    return E[:n, :n], E[:n, n:]


def _analytic(recipe, env: str) -> tuple[np.ndarray, np.ndarray]:
    """Continuous-time Jacobians at the goal, zero action, in obs order (grl-facts 1.1-1.3)."""
    if env == "pendulum":
        c = recipe.pendulum
        # theta_ddot = (m g l sin(theta) - b w - K^2/R w + K/R u) / J, at theta = 0 (obs angle pi)
        Ac = np.array(
            [
                [0.0, 1.0],
                [
                    c.mass * c.gravity * c.length / c.inertia,
                    -(c.damping + c.torque_constant**2 / c.resistance) / c.inertia,
                ],
            ]
        )
        Bc = np.array([[0.0], [c.torque_constant / (c.resistance * c.inertia)]])
    elif env == "cartpole":
        c = recipe.cartpole
        # state [x, theta, x_dot, theta_dot]; temp = (F + pml w^2 sin theta)/M is 0 with zero derivative at
        # theta = 0 whether w = theta (GRL) or theta_dot, so both models share this linearisation.
        M = c.cart_mass + c.pole_mass
        pml = c.pole_mass * c.half_length
        den = c.half_length * (4.0 / 3.0 - c.pole_mass / M)
        Ac = np.zeros((4, 4))
        Ac[0, 2] = Ac[1, 3] = 1.0
        Ac[3, 1] = c.gravity / den
        Ac[2, 1] = -pml * Ac[3, 1] / M
        Bc = np.zeros((4, 1))
        Bc[3, 0] = -1.0 / (M * den)
        Bc[2, 0] = 1.0 / M - pml * Bc[3, 0] / M
    else:
        c = recipe.flyer
        # x_ddot = -(2 off + aL + aR) sin(theta)/m, y_ddot = (...) cos(theta)/m - g,
        # theta_ddot = (aR - aL) l/I.
        # At theta = 0, a = 0 the flyer rises (not an equilibrium) but theta stays 0, so the variational
        # equation has these constant coefficients along the whole step and the ZOH formula is exact.
        I = c.mass * c.arm_length**2 / 3.0
        Ac = np.zeros((6, 6))
        Ac[0, 3] = Ac[1, 4] = Ac[2, 5] = 1.0
        Ac[3, 2] = -2.0 * c.thrust_offset / c.mass
        Bc = np.zeros((6, 2))
        Bc[4, :] = 1.0 / c.mass
        Bc[5, :] = [-c.arm_length / I, c.arm_length / I]
    return Ac, Bc


def _rk4_map(Ac: np.ndarray, Bc: np.ndarray, dt: float, substeps: int) -> tuple[np.ndarray, np.ndarray]:
    """The exact one-step map of ``substeps`` classical RK4 steps applied to the linear ZOH system."""
    n, m = Bc.shape
    Z = np.zeros((n + m, n + m))
    Z[:n, :n], Z[:n, n:] = Ac, Bc
    Z *= dt / substeps
    T4 = np.eye(n + m) + Z + Z @ Z / 2 + Z @ Z @ Z / 6 + Z @ Z @ Z @ Z / 24  # RK4 on x' = M x
    E = np.linalg.matrix_power(T4, substeps)
    return E[:n, :n], E[:n, n:]


@pytest.mark.parametrize("env", TASKS)
def test_central_differences_match_the_analytic_discretisation(recipe, controllers, env):
    task, lqr = controllers[env]
    Ac, Bc = _analytic(recipe, env)
    A_exp, B_exp = _zoh(Ac, Bc, task.control_step)
    A_rk4, B_rk4 = _rk4_map(Ac, Bc, task.control_step, task.integration_steps)
    # The accuracy the difference step h allows: the central difference of a smooth map is off by
    # (h/2)^2/6 f''' (round-off eps |f| / h ~ 1e-12 is negligible). The nonlinearities are sin/cos of the
    # angle, whose third derivative is of the order of the first, so |f'''| is taken as 4 max|A - I, B|.
    h = task.config.lqr.jacobian_step
    scale = max(np.abs(A_exp - np.eye(len(A_exp))).max(), np.abs(B_exp).max())
    tol_fd = (h / 2) ** 2 / 6 * 4 * scale + 1e-11
    # 1) against the Jacobian of what the task integrates (RK4, 5 sub-steps, on the analytic Ac, Bc)
    np.testing.assert_allclose(lqr.A, A_rk4, rtol=0, atol=tol_fd)
    np.testing.assert_allclose(lqr.B, B_rk4, rtol=0, atol=tol_fd)
    # 2) against the matrix exponential: add RK4's own truncation error (5e-7 for the pendulum)
    tol_rk4 = max(np.abs(A_rk4 - A_exp).max(), np.abs(B_rk4 - B_exp).max())
    assert tol_rk4 < 1e-6
    np.testing.assert_allclose(lqr.A, A_exp, rtol=0, atol=tol_fd + tol_rk4)
    np.testing.assert_allclose(lqr.B, B_exp, rtol=0, atol=tol_fd + tol_rk4)
    assert lqr.A.shape == (task.obs_dim, task.obs_dim) and lqr.B.shape == (task.obs_dim, task.action_dim)


def test_linearize_is_exact_on_a_linear_map_and_checks_shapes():
    rng = np.random.default_rng(1)
    A0, B0 = rng.normal(size=(3, 3)), rng.normal(size=(3, 2))
    x0, u0 = rng.normal(size=3), rng.normal(size=2)
    lin = linearize(lambda x, u: x @ A0.T + u @ B0.T + 1.0, x0, u0, 1e-3)
    np.testing.assert_allclose(lin.A, A0, atol=1e-10)
    np.testing.assert_allclose(lin.B, B0, atol=1e-10)

    # central, not one-sided: a quadratic term has no first-order bias at x0
    def square(x, u):
        return np.stack([x[:, 0] ** 2 + u[:, 0]], axis=1)

    quad = linearize(square, np.array([0.3]), np.zeros(1), 0.1)
    assert quad.A[0, 0] == pytest.approx(0.6, abs=1e-12)
    with pytest.raises(LqrreproError, match=r"expected .*\(6, 3\), found \(6, 2\)"):
        linearize(lambda x, u: x[:, :2], np.zeros(3), np.zeros(0), 1e-3)
    with pytest.raises(LqrreproError, match="step must be positive"):
        linearize(lambda x, u: x, np.zeros(1), np.zeros(1), 0.0)


@pytest.mark.parametrize("env", TASKS)
def test_dare_and_gain_on_every_task(controllers, env):
    task, lqr = controllers[env]
    Q, R = task.lqr_Q, task.lqr_R
    res = dare_residual(lqr.A, lqr.B, Q, R, lqr.P)
    rho = np.abs(np.linalg.eigvals(lqr.A - lqr.B @ lqr.K)).max()
    assert rho < 1.0
    np.testing.assert_allclose(lqr.P, lqr.P.T, atol=1e-12)
    # the gain is (R + B'PB)^-1 B'PA
    np.testing.assert_allclose((R + lqr.B.T @ lqr.P @ lqr.B) @ lqr.K, lqr.B.T @ lqr.P @ lqr.A, atol=1e-9)
    if env == "cartpole":
        # R = 0 is singular: GRL's iteration runs, with the recipe's tolerance sum|dX| < 1e-3. The residual
        # F(X) - X of the returned iterate is smaller than the last update, so sum|residual| < tolerance.
        assert lqr.method == "iteration"
        assert np.abs(res).sum() < task.config.lqr.dare_tolerance
        # with a tight tolerance the same iteration reaches the 1e-9 residual of an exact solver
        P_tight, _ = dare_iteration(lqr.A, lqr.B, Q, R, 1e-13, 100_000)
        assert np.abs(dare_residual(lqr.A, lqr.B, Q, R, P_tight)).max() < 1e-9
        np.testing.assert_allclose(lqr.P, P_tight, rtol=1e-4)
    else:
        assert lqr.method == "scipy"
        assert np.abs(res).max() < 1e-9


def test_pendulum_gain_matches_grl(controllers):
    # grl-facts 5.1: L = 7.28023 with the exact DARE, 7.28020 with GRL's iteration
    task, lqr = controllers["pendulum"]
    assert lqr.K[0, 0] == pytest.approx(7.28023, abs=5e-6)
    K_iter = lqr_gain(lqr.A, lqr.B, task.lqr_Q, task.lqr_R, method="iteration").K
    assert K_iter[0, 0] == pytest.approx(7.28020, abs=5e-6)


@pytest.mark.parametrize("env", ["pendulum", "flyer"])
def test_iteration_agrees_with_scipy_where_both_work(controllers, env):
    task, lqr = controllers[env]
    P_iter, iterations = dare_iteration(lqr.A, lqr.B, task.lqr_Q, task.lqr_R, 1e-3, 1000)
    assert 1 < iterations < 1000
    np.testing.assert_allclose(P_iter, lqr.P, rtol=1e-4, atol=1e-4 * np.abs(lqr.P).max())


def test_iteration_agrees_with_scipy_on_random_systems():
    rng = np.random.default_rng(7)
    for _ in range(20):
        n, m = rng.integers(1, 5), rng.integers(1, 3)
        A = rng.normal(size=(n, n)) * 0.6
        B = rng.normal(size=(n, m))
        G = rng.normal(size=(n, n))
        Q = G @ G.T + 0.1 * np.eye(n)
        R = np.diag(rng.uniform(0.1, 2.0, size=m))
        exact = solve_dare(A, B, Q, R)
        assert exact.method == "scipy"
        assert np.abs(dare_residual(A, B, Q, R, exact.P)).max() < 1e-9 * max(1.0, np.abs(exact.P).max())
        P_iter, _ = dare_iteration(A, B, Q, R, 1e-10, 100_000)
        np.testing.assert_allclose(P_iter, exact.P, rtol=1e-6, atol=1e-8)
        K = lqr_gain(A, B, Q, R).K
        assert np.abs(np.linalg.eigvals(A - B @ K)).max() < 1.0


def test_singular_R_falls_back_and_method_switch():
    A = np.array([[1.0, 0.05], [0.0, 1.0]])
    B = np.array([[0.00125], [0.05]])
    Q = np.eye(2)
    sol = solve_dare(A, B, Q, np.zeros((1, 1)))
    assert sol.method == "iteration"
    assert solve_dare(A, B, Q, np.eye(1), method="iteration").method == "iteration"
    assert solve_dare(A, B, Q, np.eye(1)).method == "scipy"
    with pytest.raises(LqrreproError, match="unknown DARE method 'slicot'; valid: scipy, iteration"):
        solve_dare(A, B, Q, np.eye(1), method="slicot")


def test_shape_validation_messages():
    A, B, Q, R = np.eye(2), np.ones((2, 1)), np.eye(2), np.eye(1)
    msg = r"B must have one row per state: expected \(2, m\), found \(3, 1\)"
    with pytest.raises(LqrreproError, match=msg):
        lqr_gain(A, np.ones((3, 1)), Q, R)
    with pytest.raises(LqrreproError, match=r"R has the wrong shape: expected \(1, 1\), found \(2, 2\)"):
        solve_dare(A, B, Q, np.eye(2))
    with pytest.raises(LqrreproError, match=r"A must be square: expected \(n, n\), found \(2, 3\)"):
        solve_dare(np.ones((2, 3)), B, Q, R)
    with pytest.raises(LqrreproError, match="Q contains non-finite"):
        solve_dare(A, B, np.full((2, 2), np.nan), R)


def test_feedforward(controllers):
    for env in ("pendulum", "cartpole"):
        assert np.all(controllers[env][1].u_ff == 0.0)
    task, lqr = controllers["flyer"]
    # hover: a_L + a_R = m g - 2 * 0.5 = -0.019, split evenly by the minimum-norm least-squares solve
    c = task.config
    np.testing.assert_allclose(lqr.u_ff, (c.mass * c.gravity - 2 * c.thrust_offset) / 2, atol=1e-7)
    assert lqr.u_ff[0] == pytest.approx(-0.0095, abs=1e-7)
    # the linear model with u_ff holds the vertical speed at the goal
    f0 = task.obs_step(task.goal_obs[None, :], task.goal_action[None, :])[0]
    assert abs((f0 + lqr.B @ lqr.u_ff)[4]) < 1e-9
    u = feedforward(np.array([[1.0, 0.0], [0.0, 2.0]]), np.array([1.0, 1.0]))
    np.testing.assert_allclose(u, [1, 0.5])
    msg = r"expected B \(n, m\) and residual \(n,\), found \(2, 2\) and \(3,\)"
    with pytest.raises(LqrreproError, match=msg):
        feedforward(np.eye(2), np.ones(3))


def test_lqr_action_batched_clipped_and_not_wrapped(controllers):
    task, lqr = controllers["pendulum"]
    S = 3
    K = np.broadcast_to(lqr.K, (S, 1, 2))
    u_ff = np.zeros((S, 1))
    obs = np.array([[0.0, 0.0], [np.pi - 0.01, 0.0], [2 * np.pi - 1e-3, 0.0]])
    u = lqr_action(K, u_ff, task.goal_obs, obs, task.action_low, task.action_high)
    assert u.shape == (S, 1)
    assert u[0, 0] == 3.0  # K pi > 3: clipped
    assert u[1, 0] == pytest.approx(lqr.K[0, 0] * 0.01)
    assert u[2, 0] == -3.0  # obs just below 2 pi: error -pi, not wrapped to ~+0
    # one gain per seed
    K2 = np.stack([lqr.K, 0.5 * lqr.K, 0 * lqr.K])
    u2 = lqr_action(K2, np.array([[0.0], [0.0], [0.25]]), task.goal_obs, obs[[1, 1, 1]], -3.0, 3.0)
    np.testing.assert_allclose(u2[:, 0], [lqr.K[0, 0] * 0.01, 0.5 * lqr.K[0, 0] * 0.01, 0.25])

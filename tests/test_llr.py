"""Locally linear regression of the dynamics at the goal (control/llr.py), batched over seeds."""

from __future__ import annotations

import numpy as np
import pytest

from lqrrepro.control.llr import llr_jacobian, state_change
from lqrrepro.control.lqr import known_model_lqr, lqr_gain
from lqrrepro.envs import make_task
from lqrrepro.errors import LqrreproError
from lqrrepro.recipe import load_recipe


def _linear_memory(rng, S, N, A0, B0, c0, z_q, scale=1.0):
    """Samples z = [s, a] around z_q of the affine model s' - s = c0 + (A0 - I)(s - s_q) + B0 (a - a_q)."""
    n = A0.shape[0]
    z = z_q + scale * rng.normal(size=(S, N, z_q.size))
    dz = z - z_q
    ds = c0 + dz[..., :n] @ (A0 - np.eye(n)).T + dz[..., n:] @ B0.T
    return z, ds


def _system(rng, n=3, m=2):
    return np.eye(n) + 0.1 * rng.normal(size=(n, n)), rng.normal(size=(n, m))


@pytest.mark.parametrize("intercept", [True, False])
def test_recovers_a_noiseless_linear_system(intercept):
    rng = np.random.default_rng(0)
    A0, B0 = _system(rng)
    z_q = np.array([0.3, -1.0, 2.0, 0.5, -0.5])
    # purely linear through the query (zero state change there), so the intercept-free fit is exact too
    z, ds = _linear_memory(rng, 4, 300, A0, B0, np.zeros(3), z_q)
    fit = llr_jacobian(z, ds, np.full(4, 300), z_q, neighbors=64, ridge=1e-12, intercept=intercept)
    assert fit.ok.all()
    assert fit.A.shape == (4, 3, 3) and fit.B.shape == (4, 3, 2)
    np.testing.assert_allclose(fit.A, np.broadcast_to(A0, (4, 3, 3)), atol=1e-8)
    np.testing.assert_allclose(fit.B, np.broadcast_to(B0, (4, 3, 2)), atol=1e-8)
    np.testing.assert_allclose(fit.delta, 0.0, atol=1e-8)


def test_intercept_matters_away_from_a_fixed_point():
    # With a nonzero state change at the query (the flyer at its goal with a = 0 keeps rising), the paper's
    # fit with the constant column is exact, and GRL's intercept-free slope is biased.
    rng = np.random.default_rng(1)
    A0, B0 = _system(rng)
    c0 = np.array([0.5, -0.2, 0.1])
    z_q = np.zeros(5)
    z = 0.3 + rng.normal(size=(1, 500, 5))  # samples not centred on the query
    ds = c0 + z[..., :3] @ (A0 - np.eye(3)).T + z[..., 3:] @ B0.T
    with_c = llr_jacobian(z, ds, np.array([500]), z_q, ridge=1e-12, intercept=True)
    without = llr_jacobian(z, ds, np.array([500]), z_q, ridge=1e-12, intercept=False)
    np.testing.assert_allclose(with_c.A[0], A0, atol=1e-8)
    np.testing.assert_allclose(with_c.delta[0], np.clip(c0, ds[0].min(0), ds[0].max(0)), atol=1e-8)
    assert np.abs(without.A[0] - A0).max() > 1e-2


def test_ridge_biases_towards_zero_slope():
    rng = np.random.default_rng(2)
    A0, B0 = _system(rng)
    z, ds = _linear_memory(rng, 1, 200, A0, B0, np.zeros(3), np.zeros(5), scale=0.01)
    exact = llr_jacobian(z, ds, np.array([200]), np.zeros(5), ridge=1e-14)
    ridged = llr_jacobian(z, ds, np.array([200]), np.zeros(5), ridge=1e-2)
    np.testing.assert_allclose(exact.B[0], B0, atol=1e-7)
    assert np.abs(ridged.B[0]).sum() < 0.5 * np.abs(B0).sum()  # X'X ~ 64 * 1e-4 is swamped by 1e-2


def test_only_the_k_nearest_valid_samples_count():
    rng = np.random.default_rng(3)
    A_near, B_near = _system(rng)
    A_far, B_far = _system(rng)
    z_q = np.zeros(5)
    near, ds_near = _linear_memory(rng, 1, 64, A_near, B_near, np.zeros(3), z_q, scale=0.1)
    far_dir = rng.normal(size=(1, 400, 5))
    far = 10.0 * far_dir / np.linalg.norm(far_dir, axis=2, keepdims=True)  # all at distance 10
    ds_far = far[..., :3] @ (A_far - np.eye(3)).T + far[..., 3:] @ B_far.T
    z = np.concatenate([far[:, :200], near, far[:, 200:]], axis=1)
    ds = np.concatenate([ds_far[:, :200], ds_near, ds_far[:, 200:]], axis=1)
    fit = llr_jacobian(z, ds, np.array([z.shape[1]]), z_q, neighbors=64, ridge=1e-12)
    np.testing.assert_allclose(fit.A[0], A_near, atol=1e-8)
    np.testing.assert_allclose(fit.B[0], B_near, atol=1e-8)
    # with 65 neighbours one far sample enters, with weight exp(-0.5)^0.5 at h: the fit is off
    fit65 = llr_jacobian(z, ds, np.array([z.shape[1]]), z_q, neighbors=65, ridge=1e-12)
    assert np.abs(fit65.A[0] - A_near).max() > 1e-4


def _reference_fit(z, ds, z_q, K, locality, ridge):
    """A direct, unbatched implementation of the decisions.md regression for one seed."""
    d2 = ((z - z_q) ** 2).sum(axis=1)
    order = np.argsort(d2)[:K]
    h2 = d2[order[-1]]
    w = np.sqrt(np.exp(-locality * d2[order] / h2))
    Phi = np.hstack([z[order] - z_q, np.ones((len(order), 1))]) * w[:, None]
    Y = ds[order] * w[:, None]
    X = np.linalg.solve(Phi.T @ Phi + ridge * np.eye(Phi.shape[1]), Phi.T @ Y)
    return X


def test_weights_and_per_seed_counts_match_a_direct_implementation():
    rng = np.random.default_rng(4)
    S, N, n, m = 3, 150, 2, 1
    z = rng.normal(size=(S, N, n + m))
    ds = np.stack([np.sin(z[..., 0]) * z[..., 2], np.cos(z[..., 1]) + z[..., 0] ** 2], axis=-1)  # nonlinear
    counts = np.array([150, 90, 40])
    z[1, 90:] = 1e6  # garbage beyond the valid rows must be ignored
    ds[1, 90:] = np.nan
    z_q = np.array([0.1, -0.2, 0.3])
    fit = llr_jacobian(z, ds, counts, z_q, neighbors=64, locality=0.5, ridge=1e-5)
    assert fit.ok.all()
    for s in range(S):
        X = _reference_fit(z[s, : counts[s]], ds[s, : counts[s]], z_q, 64, 0.5, 1e-5)
        np.testing.assert_allclose(fit.A[s], np.eye(n) + X[:n].T, atol=1e-10)
        np.testing.assert_allclose(fit.B[s], X[n : n + m].T, atol=1e-10)
    # seed 2 has fewer samples than K: all 40 are used (GRL), and h is the distance of the 40th


def test_empty_or_too_small_memory_is_not_ok():
    rng = np.random.default_rng(5)
    A0, B0 = _system(rng)
    z, ds = _linear_memory(rng, 3, 100, A0, B0, np.zeros(3), np.zeros(5))
    fit = llr_jacobian(z, ds, np.array([100, 0, 3]), np.zeros(5), ridge=1e-12, min_samples=6)
    assert fit.ok.tolist() == [True, False, False]
    assert np.isnan(fit.A[1]).all() and np.isnan(fit.B[2]).all()
    np.testing.assert_allclose(fit.A[0], A0, atol=1e-8)
    # a singular system without ridge fails its Cholesky solve
    flat = np.zeros((1, 10, 5))
    bad = llr_jacobian(flat, np.zeros((1, 10, 3)), np.array([10]), np.zeros(5), ridge=0.0)
    assert not bad.ok[0]


def test_shape_validation():
    z, ds = np.zeros((2, 10, 5)), np.zeros((2, 10, 3))
    with pytest.raises(LqrreproError, match=r"targets must be \(2, 10, n\), found \(2, 9, 3\)"):
        llr_jacobian(z, ds[:, :9], np.array([10, 10]), np.zeros(5))
    with pytest.raises(LqrreproError, match=r"query must be \(5,\) or \(2, 5\), found \(4,\)"):
        llr_jacobian(z, ds, np.array([10, 10]), np.zeros(4))
    with pytest.raises(LqrreproError, match=r"counts must be \(2,\) integers"):
        llr_jacobian(z, ds, np.array([10.0, 10.0]), np.zeros(5))


def test_state_change_wraps_angles_only():
    obs = np.array([[2 * np.pi - 0.01, 1.0, 3.1], [0.02, -1.0, -3.1]])
    nxt = np.array([[0.01, 1.5, -3.1], [2 * np.pi - 0.02, -1.5, 3.1]])
    d = state_change(obs, nxt, np.array([2 * np.pi, 0.0, 2 * np.pi]))
    np.testing.assert_allclose(d, [[0.02, 0.5, 2 * np.pi - 6.2], [-0.04, -0.5, 6.2 - 2 * np.pi]], atol=1e-12)


# ---- on the tasks' own transitions ------------------------------------------------------------------

SPREAD = {  # (obs deviation, action deviation) of the samples around the goal, per task
    "pendulum": ([0.05, 0.5], [0.5]),
    "cartpole": ([0.05, 0.05, 0.1, 0.1], [1.0]),
    "flyer": ([0.05, 0.05, 0.05, 0.1, 0.1, 0.2], [0.05, 0.05]),
}
ANGLE_DIMS = {"pendulum": [0], "cartpole": [1], "flyer": [2]}


def _task_fit(env, intercept):
    recipe = load_recipe("paper")
    task = make_task(recipe, env)
    ld = recipe.learned_dynamics
    rng = np.random.default_rng(6)
    S, N = 2, 2000
    obs_dev, act_dev = (np.array(v) for v in SPREAD[env])
    obs = task.goal_obs + obs_dev * rng.uniform(-1, 1, size=(S * N, task.obs_dim))
    act = task.goal_action + act_dev * rng.uniform(-1, 1, size=(S * N, task.action_dim))
    wrapping = np.zeros(task.obs_dim)
    wrapping[ANGLE_DIMS[env]] = 2 * np.pi
    ds = state_change(obs, task.obs_step(obs, act), wrapping)
    z = np.concatenate([obs, act], axis=1).reshape(S, N, -1)
    query = np.concatenate([task.goal_obs, task.goal_action])
    counts = np.full(S, N)
    fit = llr_jacobian(z, ds.reshape(S, N, -1), counts, query, ld.neighbors, ld.locality, ld.ridge, intercept)
    return task, known_model_lqr(task), fit


@pytest.mark.parametrize("env", ["pendulum", "cartpole", "flyer"])
def test_llr_on_task_transitions_gives_the_known_model_gain(env):
    # 2000 transitions per seed drawn uniformly around the goal; the recipe's K = 64, locality, ridge and
    # the paper's intercept. The 64 neighbours span a small ball, so the fit sees the local slope; what
    # is left is the curvature inside that ball and the ridge's pull on the small action spread.
    task, known, fit = _task_fit(env, intercept=True)
    assert fit.ok.all()
    for s in range(fit.A.shape[0]):
        np.testing.assert_allclose(fit.A[s], known.A, rtol=0, atol=5e-3)
        np.testing.assert_allclose(fit.B[s], known.B, rtol=0, atol=1e-2 * np.abs(known.B).max())
        K = lqr_gain(fit.A[s], fit.B[s], task.lqr_Q, task.lqr_R, method=known.method).K
        np.testing.assert_allclose(K, known.K, rtol=0, atol=0.02 * np.abs(known.K).max())
        assert np.abs(np.linalg.eigvals(known.A - known.B @ K)).max() < 1.0  # the learned gain stabilises


def test_grl_intercept_free_jacobian_is_biased_where_the_goal_is_not_a_fixed_point():
    # Pendulum and cart-pole goals are equilibria (zero state change), so dropping the constant column
    # changes little. The flyer at its goal with a = 0 rises (delta y_dot = 0.0095 per step), and the
    # intercept-free slope absorbs that constant.
    for env in ("pendulum", "cartpole"):
        _, known, fit = _task_fit(env, intercept=False)
        np.testing.assert_allclose(fit.A[0], known.A, rtol=0, atol=5e-3)
    task, known, fit = _task_fit("flyer", intercept=False)
    assert np.abs(fit.A[0] - known.A).max() > 0.05
    _, _, fit_c = _task_fit("flyer", intercept=True)
    c = task.config
    rise = (2 * c.thrust_offset / c.mass - c.gravity) * c.control_step  # 0.0095 m/s per step
    assert fit_c.delta[0, 4] == pytest.approx(rise, rel=0.05)

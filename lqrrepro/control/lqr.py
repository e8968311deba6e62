"""Discrete-time LQR at the goal: DARE, gain, feedforward and the clipped state-feedback action.

This is GRL's ``solver/policy/lqr`` with ``mapping/policy/parameterized/state_feedback``
(GRL c883b9e6 ``addons/lqr/src/lqr.cpp``), with scipy's exact DARE solver in front of GRL's fixed-point
iteration (docs/fidelity.md, Control, "DARE solver").
"""

from __future__ import annotations

import sys
from typing import Any, NamedTuple

import numpy as np
import scipy.linalg

from lqrrepro.control.linearize import linearize
from lqrrepro.errors import LqrreproError

DARE_METHODS = ("scipy", "iteration")
"'scipy': solve_discrete_are, GRL's iteration where it fails or R is singular; 'iteration': always GRL's"


class DareSolution(NamedTuple):
    """Stabilising solution of the discrete algebraic Riccati equation."""

    P: np.ndarray
    "(n, n) symmetric solution"
    method: str
    "'scipy' (solve_discrete_are) or 'iteration' (GRL's fixed-point iteration)"


class Lqr(NamedTuple):
    """An infinite-horizon discrete LQR: u = -K (x - x_goal)."""

    K: np.ndarray
    "(m, n) gain, K = (R + B'PB)^-1 B'PA"
    P: np.ndarray
    "(n, n) DARE solution"
    method: str
    "which DARE solver produced P"


class LqrController(NamedTuple):
    """The known-model LQR of a task, at its goal: u = clip(u_ff + K (goal_obs - obs))."""

    K: np.ndarray
    "(m, n) gain"
    u_ff: np.ndarray
    "(m,) feedforward action"
    A: np.ndarray
    "(n, n) discrete-time state Jacobian of one control step"
    B: np.ndarray
    "(n, m) discrete-time action Jacobian of one control step"
    P: np.ndarray
    "(n, n) DARE solution"
    method: str
    "which DARE solver produced P ('scipy' or 'iteration')"


# --------------------------------------------------------------------------------------------
# Validation.
# --------------------------------------------------------------------------------------------


def _matrix(name: str, M: Any, shape: tuple[int, int]) -> np.ndarray:
    M = np.asarray(M, dtype=float)
    if M.shape != shape:
        raise LqrreproError(f"{name} has the wrong shape: expected {shape}, found {M.shape}")
    if not np.all(np.isfinite(M)):
        raise LqrreproError(f"{name} contains non-finite entries")
    return M


def _check_system(A: Any, B: Any, Q: Any, R: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    A = np.asarray(A, dtype=float)
    if A.ndim != 2 or A.shape[0] != A.shape[1]:
        raise LqrreproError(f"A must be square: expected (n, n), found {A.shape}")
    n = A.shape[0]
    B = np.asarray(B, dtype=float)
    if B.ndim != 2 or B.shape[0] != n:
        raise LqrreproError(f"B must have one row per state: expected ({n}, m), found {B.shape}")
    m = B.shape[1]
    return _matrix("A", A, (n, n)), _matrix("B", B, (n, m)), _matrix("Q", Q, (n, n)), _matrix("R", R, (m, m))


def _solve_or_lstsq(M: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """M^-1 rhs by LU; the minimum-norm least-squares solution where M is singular."""
    try:
        X = np.linalg.solve(M, rhs)
        if np.all(np.isfinite(X)):
            return X
    except np.linalg.LinAlgError:
        pass
    return np.linalg.lstsq(M, rhs, rcond=None)[0]


# --------------------------------------------------------------------------------------------
# DARE.
# --------------------------------------------------------------------------------------------


def dare_residual(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray, P: np.ndarray) -> np.ndarray:
    r"""The DARE residual :math:`A^T P A - P - A^T P B (R + B^T P B)^{-1} B^T P A + Q` (0 at a solution)."""
    BtPA = B.T @ P @ A
    return A.T @ P @ A - P - BtPA.T @ _solve_or_lstsq(R + B.T @ P @ B, BtPA) + Q


def dare_iteration(
    A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray, tolerance: float, max_iterations: int
) -> tuple[np.ndarray, int]:
    r"""GRL's fixed-point iteration of the DARE (``addons/lqr/src/lqr.cpp``).

    .. math::
        X_{k+1} = Q + A^T X_k A - A^T X_k B (B^T X_k B + R)^{-1} B^T X_k A, \qquad X_0 = Q

    stopping after the first update with :math:`\sum_{ij} |X_{k+1} - X_k|_{ij} <` ``tolerance``, or after
    ``max_iterations`` updates. This is value iteration of the infinite-horizon LQR; it works with a
    singular R as long as B'XB + R stays invertible.

    Returns
    -------
    X : (n, n) ndarray
        The last iterate.
    iterations : int
        The number of updates performed.
    """
    X = Q.copy()
    for k in range(1, max_iterations + 1):
        BtXA = B.T @ X @ A
        X_next = Q + A.T @ X @ A - BtXA.T @ _solve_or_lstsq(B.T @ X @ B + R, BtXA)
        X_next = 0.5 * (X_next + X_next.T)
        done = np.abs(X_next - X).sum() < tolerance
        X = X_next
        if done or not np.all(np.isfinite(X)):
            return X, k
    return X, max_iterations


def _positive_definite(R: np.ndarray) -> bool:
    if R.size == 0:
        return True
    try:
        np.linalg.cholesky(0.5 * (R + R.T))
    except np.linalg.LinAlgError:
        return False
    return True


def solve_dare(
    A: np.ndarray,
    B: np.ndarray,
    Q: np.ndarray,
    R: np.ndarray,
    tolerance: float = 1e-3,
    max_iterations: int = 1000,
    method: str = "scipy",
) -> DareSolution:
    r"""Solve the discrete algebraic Riccati equation.

    .. math::
        A^T P A - P - A^T P B (R + B^T P B)^{-1} B^T P A + Q = 0

    With ``method='scipy'`` (the default; docs/fidelity.md, "DARE solver")
    :func:`scipy.linalg.solve_discrete_are` runs first. It counts as failed when it raises, returns
    non-finite values, or when R is not positive definite (R singular, e.g. the cart-pole's R = 0); GRL's
    fixed-point iteration (:func:`dare_iteration`) then runs instead. ``method='iteration'`` always runs
    GRL's iteration (GRL built without SLICOT).

    Parameters
    ----------
    A : (n, n) array_like
    B : (n, m) array_like
    Q : (n, n) array_like
        State cost, symmetric positive semi-definite.
    R : (m, m) array_like
        Action cost, symmetric positive semi-definite (singular allowed: iteration).
    tolerance : float
        Stopping threshold on sum|X_{k+1} - X_k| of the iteration (GRL's EPS = 1e-3).
    max_iterations : int
        Cap on the iteration's updates (GRL: 1000).
    method : {'scipy', 'iteration'}

    Returns
    -------
    DareSolution
        ``P`` (n, n) and ``method``, the solver that produced it.

    Raises
    ------
    LqrreproError
        On inconsistent shapes, non-finite inputs, an unknown method, or when the iteration diverges.

    Examples
    --------
    >>> import numpy as np
    >>> A, B = np.array([[1.0, 0.1], [0.0, 1.0]]), np.array([[0.005], [0.1]])
    >>> Q, R = np.eye(2), np.eye(1)
    >>> sol = solve_dare(A, B, Q, R)
    >>> sol.method, bool(np.abs(dare_residual(A, B, Q, R, sol.P)).max() < 1e-9)
    ('scipy', True)
    """
    A, B, Q, R = _check_system(A, B, Q, R)
    if method not in DARE_METHODS:
        raise LqrreproError(f"unknown DARE method {method!r}; valid: {', '.join(DARE_METHODS)}")
    if method == "scipy" and _positive_definite(R):
        try:
            P = scipy.linalg.solve_discrete_are(A, B, Q, R)
        except (np.linalg.LinAlgError, ValueError):
            P = None
        if P is not None and np.all(np.isfinite(P)):
            return DareSolution(P=0.5 * (P + P.T), method="scipy")
    P, _ = dare_iteration(A, B, Q, R, tolerance, max_iterations)
    if not np.all(np.isfinite(P)):
        raise LqrreproError("DARE: GRL's iteration diverged (is (A, B) stabilisable?)")
    return DareSolution(P=P, method="iteration")


def lqr_gain(
    A: np.ndarray,
    B: np.ndarray,
    Q: np.ndarray,
    R: np.ndarray,
    tolerance: float = 1e-3,
    max_iterations: int = 1000,
    method: str = "scipy",
) -> Lqr:
    r"""Infinite-horizon discrete LQR gain (GRL's ``L``; the paper's gain).

    .. math::
        K = (R + B^T P B)^{-1} B^T P A

    with P from :func:`solve_dare`. The control law is :math:`u = u_{ff} + K (x_{goal} - x)`. The
    linear system is solved, not inverted; where R + B'PB is singular the minimum-norm least-squares
    solution is used.

    Parameters
    ----------
    A : (n, n) array_like
    B : (n, m) array_like
    Q : (n, n) array_like
    R : (m, m) array_like
    tolerance, max_iterations, method
        Passed to :func:`solve_dare`.

    Returns
    -------
    Lqr
        ``K`` (m, n), ``P`` (n, n) and ``method``.

    Raises
    ------
    LqrreproError
        As :func:`solve_dare`.

    Examples
    --------
    >>> import numpy as np
    >>> A, B = np.array([[1.0, 0.1], [0.0, 1.0]]), np.array([[0.005], [0.1]])
    >>> lqr = lqr_gain(A, B, np.eye(2), np.eye(1))
    >>> bool(np.abs(np.linalg.eigvals(A - B @ lqr.K)).max() < 1)
    True
    """
    A, B, Q, R = _check_system(A, B, Q, R)
    P, used = solve_dare(A, B, Q, R, tolerance, max_iterations, method)
    K = _solve_or_lstsq(R + B.T @ P @ B, B.T @ P @ A)
    if not np.all(np.isfinite(K)):
        raise LqrreproError("LQR gain contains non-finite entries")
    return Lqr(K=K, P=P, method=used)


def feedforward(B: np.ndarray, residual: np.ndarray) -> np.ndarray:
    r"""Feedforward action: the least-squares (SVD) solution of :math:`B u_{ff} = r`.

    GRL (paper time) uses :math:`r = s_d - f(s_d, u_d) + B u_d`, so that the linear model
    :math:`f(s_d, u_d) + B (u_{ff} - u_d)` lands as close to the goal :math:`s_d` as the actuators
    allow. With :math:`u_d = 0` this is :math:`B u_{ff} = s_d - f(s_d, 0)`.

    Parameters
    ----------
    B : (n, m) array_like
    residual : (n,) array_like

    Returns
    -------
    u_ff : (m,) ndarray

    Examples
    --------
    >>> import numpy as np
    >>> feedforward(np.array([[0.0], [2.0]]), np.array([0.0, -1.0]))
    array([-0.5])
    """
    B = np.asarray(B, dtype=float)
    residual = np.asarray(residual, dtype=float)
    if B.ndim != 2 or residual.shape != (B.shape[0],):
        raise LqrreproError(
            f"feedforward: expected B (n, m) and residual (n,), found {B.shape} and {residual.shape}"
        )
    return np.linalg.lstsq(B, residual, rcond=None)[0] + 0.0  # + 0.0: no -0.0


def known_model_lqr(task: Any, method: str | None = None) -> LqrController:
    """The LQR of ``task`` from its known model, linearised at the goal (docs/fidelity.md, Control,
    "linearisation" and "feedforward").

    A, B are central differences (``task.config.lqr.jacobian_step``) of ``task.obs_step`` at
    ``(task.goal_obs, task.goal_action)``; Q, R are ``task.lqr_Q``, ``task.lqr_R``; the feedforward solves
    ``B u_ff = goal - f(goal, u_d) + B u_d``.

    Parameters
    ----------
    task : lqrrepro.envs Task
    method : {'scipy', 'iteration'}, optional
        DARE solver; default ``task.config.lqr.dare_method`` (the recipe's).

    Returns
    -------
    LqrController
    """
    cfg = task.config.lqr
    if method is None:
        method = cfg.dare_method
    x_d = np.asarray(task.goal_obs, dtype=float)
    u_d = np.asarray(task.goal_action, dtype=float)
    A, B = linearize(task.obs_step, x_d, u_d, cfg.jacobian_step)
    lqr = lqr_gain(A, B, task.lqr_Q, task.lqr_R, cfg.dare_tolerance, cfg.dare_max_iterations, method)
    f_d = np.asarray(task.obs_step(x_d[None, :], u_d[None, :]), dtype=float)[0]
    u_ff = feedforward(B, x_d - f_d + B @ u_d)
    return LqrController(K=lqr.K, u_ff=u_ff, A=A, B=B, P=lqr.P, method=lqr.method)


def lqr_action(K: Any, u_ff: Any, goal_obs: Any, obs: Any, low: Any, high: Any) -> Any:
    r"""The clipped LQR state-feedback action, batched over seeds (GRL's ``state_feedback``).

    .. math::
        u = \mathrm{clip}(u_{ff} + K (x_{goal} - x), u_{low}, u_{high})

    with **no angle wrapping** of :math:`x_{goal} - x` (GRL). The one definition of the LQR action: the
    rollouts and the probe call it on numpy arrays, the learner's embeddings on torch tensors
    (:func:`lqrrepro.learn.embed.lqr_actions`, which adds a state axis B: K (S, 1, m, n), u_ff (S, 1, m),
    obs (S, B, n), all float64 on one device); the operations are the same either way.

    Parameters
    ----------
    K : (S, m, n) or (m, n) array_like
    u_ff : (S, m) or (m,) array_like
    goal_obs : (n,) array_like
    obs : (S, n) array_like
    low, high : (m,) array_like

    Returns
    -------
    (S, m) ndarray (a tensor for tensor inputs)

    Examples
    --------
    >>> import numpy as np
    >>> lqr_action(np.array([[1.0, 2.0]]), np.zeros(1), np.zeros(2), np.array([[0.1, 0.0], [9.0, 0.0]]),
    ...            np.array([-1.0]), np.array([1.0]))
    array([[-0.1],
           [-1. ]])
    """
    torch = sys.modules.get("torch")  # only a caller that imported torch can pass tensors
    tensors = torch is not None and isinstance(obs, torch.Tensor)
    if not tensors:
        K, u_ff, goal_obs, obs = (np.asarray(a, dtype=float) for a in (K, u_ff, goal_obs, obs))
        if obs.ndim != 2 or K.shape[-1] != obs.shape[1]:
            raise LqrreproError(f"lqr_action: expected obs (S, {K.shape[-1]}), found {obs.shape}")
    err = goal_obs - obs  # (..., n)
    # an elementwise product and a sum over n (not a batched matmul): a seed's result must not depend on S
    u = u_ff + (K * err[..., None, :]).sum(-1)  # (..., m)
    if tensors:
        return torch.maximum(torch.minimum(u, high), low)
    return np.maximum(np.minimum(u, high), low)

"""Learned dynamics: locally linear regression (LLR) of the state change at the goal, batched over seeds.

This is GRL's ``projector/sample/ann`` + ``representation/llr`` as used by ``predictor/model`` and
``observation_model/fixed_reward`` (GRL c883b9e6 ``addons/llr/src/ann.cpp``, ``addons/llr/src/llr.cpp``,
``base/src/predictors/model.cpp``), with the paper's equation (intercept column) as the default and GRL's
intercept-free Jacobian as a switch (docs/fidelity.md, Control, "LLR intercept").

Differences from GRL: the neighbour search is **exact** kNN (a brute-force distance scan over each
seed's memory), where GRL uses ANN's approximate kd-tree search with ``error_bound`` (0.01 in the
template config); with at most 10 000 samples per seed the exact scan is cheap. Memory pruning by
relevance is the caller's (the memory here is whatever rows ``counts`` marks valid).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from lqrrepro.errors import LqrreproError


class LlrFit(NamedTuple):
    """Local linear model of one control step at the query, per seed: x' ~ x + delta + A' dx + B du."""

    A: np.ndarray
    "(S, n, n) A = I + d(delta s)/ds; NaN where not ok"
    B: np.ndarray
    "(S, n, m) B = d(delta s)/da; NaN where not ok"
    ok: np.ndarray
    "(S,) bool: enough samples and the Cholesky solve succeeded"
    delta: np.ndarray
    "(S, n) predicted state change at the query (intercept fit, clipped to the neighbours' range)"


def state_change(obs: np.ndarray, next_obs: np.ndarray, wrapping: np.ndarray) -> np.ndarray:
    """LLR targets: ``next_obs - obs``, wrapped into ``[-w/2, w/2)`` in every dimension with ``w != 0``.

    Parameters
    ----------
    obs, next_obs : (..., n) array_like
    wrapping : (n,) array_like
        Wrapping width per dimension (2 pi for an angle, 0 for none), GRL's ``wrapping``.

    Returns
    -------
    (..., n) ndarray

    Examples
    --------
    >>> import numpy as np
    >>> state_change(np.array([6.2, 1.0]), np.array([0.1, 3.0]), np.array([2 * np.pi, 0.0])).round(4)
    array([0.1832, 2.    ])
    """
    obs = np.asarray(obs, dtype=float)
    d = np.asarray(next_obs, dtype=float) - obs
    w = np.broadcast_to(np.asarray(wrapping, dtype=float), d.shape)
    wrapped = np.mod(d + w / 2, np.where(w != 0, w, 1.0)) - w / 2
    return np.where(w != 0, wrapped, d)


def _cholesky_solve(M: np.ndarray, rhs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Solve M x = rhs for a batch of SPD M (S, p, p) by Cholesky; ``ok`` (S,) marks the successes."""
    S, p, _ = M.shape
    x = np.full(rhs.shape, np.nan)
    ok = np.zeros(S, dtype=bool)
    finite = np.all(np.isfinite(M), axis=(1, 2)) & np.all(np.isfinite(rhs), axis=(1, 2))
    idx = np.flatnonzero(finite)
    if idx.size == 0:
        return x, ok
    try:
        L = np.linalg.cholesky(M[idx])
        good = idx
    except np.linalg.LinAlgError:
        # At least one is not positive definite: find which, seed by seed.
        Ls, good_list = [], []
        for s in idx:
            try:
                Ls.append(np.linalg.cholesky(M[s]))
                good_list.append(s)
            except np.linalg.LinAlgError:
                pass
        if not good_list:
            return x, ok
        L, good = np.stack(Ls), np.asarray(good_list)
    y = np.linalg.solve(L, rhs[good])  # L y = rhs
    x[good] = np.linalg.solve(np.swapaxes(L, 1, 2), y)  # L' x = y
    ok[good] = np.all(np.isfinite(x[good]), axis=(1, 2))
    return x, ok


def llr_jacobian(
    inputs: np.ndarray,
    targets: np.ndarray,
    counts: np.ndarray,
    query: np.ndarray,
    neighbors: int = 64,
    locality: float = 0.5,
    ridge: float = 1e-5,
    intercept: bool = True,
    min_samples: int = 1,
) -> LlrFit:
    r"""Fit a locally linear model of the state change at ``query``, one per seed.

    For each seed, take the K = ``neighbors`` nearest valid samples (Euclidean distance in raw
    [obs, action] coordinates; fewer if the memory holds fewer, as GRL), with squared distances
    :math:`d_i^2`, :math:`h^2 = d_K^2` and row weights

    .. math::
        w_i = \sqrt{\exp(-\lambda d_i^2 / h^2)}

    (:math:`\lambda` = ``locality``; all weights 1 when :math:`h = 0`). The weighted design has rows
    :math:`w_i [z_i - z_q, 1]` (the 1 only with ``intercept``), the targets rows :math:`w_i \Delta s_i`,
    and the Tikhonov-regularised normal equations

    .. math::
        (\Phi^T \Phi + \rho I) X = \Phi^T Y

    are solved by Cholesky (:math:`\rho` = ``ridge``). With X of shape (n+m[+1], n):
    :math:`A = I + X_{:n}^T` and :math:`B = X_{n:n+m}^T` (the paper's equation). With
    ``intercept=False`` the slope is fitted without the constant column (GRL's
    ``LLRRepresentation::jacobian``). ``delta`` is always the intercept of the fit *with* the constant
    column (GRL's prediction), clipped to the per-dimension range of the neighbours' targets.

    Parameters
    ----------
    inputs : (S, N, n+m) array_like
        Per-seed memory of [obs, action]; only the first ``counts[s]`` rows of seed s are used.
    targets : (S, N, n) array_like
        State changes s' - s (angles wrapped, see :func:`state_change`).
    counts : (S,) array_like of int
        Number of valid rows per seed (memories fill at different rates).
    query : (n+m,) or (S, n+m) array_like
        The operating point [goal_obs, goal_action].
    neighbors : int
        K (GRL and the paper: 64).
    locality : float
        :math:`\lambda` (0.5).
    ridge : float
        :math:`\rho` (1e-5).
    intercept : bool
        True: the paper's equation; False: GRL's Jacobian without the constant column.
    min_samples : int
        Seeds with fewer valid samples get ``ok = False`` (GRL: 1, i.e. only an empty memory fails).

    Returns
    -------
    LlrFit
        ``A (S, n, n)``, ``B (S, n, m)``, ``ok (S,)``, ``delta (S, n)``.

    Raises
    ------
    LqrreproError
        On inconsistent shapes or parameters.

    Examples
    --------
    >>> import numpy as np
    >>> rng = np.random.default_rng(0)
    >>> A0, B0 = np.array([[1.0, 0.1], [0.0, 1.0]]), np.array([[0.0], [0.1]])
    >>> z = rng.normal(size=(1, 200, 3))
    >>> ds = z[..., :2] @ (A0 - np.eye(2)).T + z[..., 2:] @ B0.T
    >>> fit = llr_jacobian(z, ds, np.array([200]), np.zeros(3), ridge=1e-12)
    >>> bool(fit.ok[0] and np.allclose(fit.A[0], A0) and np.allclose(fit.B[0], B0))
    True
    """
    inputs = np.asarray(inputs, dtype=float)
    targets = np.asarray(targets, dtype=float)
    counts = np.asarray(counts)
    if inputs.ndim != 3:
        raise LqrreproError(f"llr_jacobian: inputs must be (S, N, n+m), found {inputs.shape}")
    S, N, p = inputs.shape
    if targets.ndim != 3 or targets.shape[:2] != (S, N):
        raise LqrreproError(f"llr_jacobian: targets must be ({S}, {N}, n), found {targets.shape}")
    n = targets.shape[2]
    m = p - n
    if m < 1:
        raise LqrreproError(f"llr_jacobian: inputs have {p} columns, need n + m > n = {n}")
    if counts.shape != (S,) or not np.issubdtype(counts.dtype, np.integer):
        raise LqrreproError(
            f"llr_jacobian: counts must be ({S},) integers, found {counts.shape} {counts.dtype}"
        )
    query = np.asarray(query, dtype=float)
    if query.shape not in ((p,), (S, p)):
        raise LqrreproError(f"llr_jacobian: query must be ({p},) or ({S}, {p}), found {query.shape}")
    if neighbors < 1 or ridge < 0 or locality < 0:
        raise LqrreproError(
            "llr_jacobian: need neighbors >= 1, ridge >= 0, locality >= 0; "
            f"found {neighbors}, {ridge}, {locality}"
        )
    counts = np.clip(counts, 0, N)
    k = min(neighbors, N)

    # the k nearest stored inputs of each seed to the query (exact, not approximate)
    valid = np.arange(N)[None, :] < counts[:, None]  # (S, N)
    centred_all = inputs - np.broadcast_to(query, (S, p))[:, None, :]  # (S, N, p)
    d2_all = np.where(valid, np.einsum("snp,snp->sn", centred_all, centred_all), np.inf)  # (S, N)
    idx = np.argpartition(d2_all, k - 1, axis=1)[:, :k] if k < N else np.broadcast_to(np.arange(N), (S, N))
    d2 = np.take_along_axis(d2_all, idx, axis=1)  # (S, k), inf where invalid
    used = np.isfinite(d2)  # (S, k)
    Z = np.where(used[..., None], np.take_along_axis(centred_all, idx[..., None], axis=1), 0.0)  # (S, k, p)
    Y = np.where(used[..., None], np.take_along_axis(targets, idx[..., None], axis=1), 0.0)  # (S, k, n)

    # their weights w_i = sqrt(exp(-locality d_i^2 / h^2)), h = distance of the K-th neighbour
    h2 = np.max(np.where(used, d2, -np.inf), axis=1, initial=-np.inf)  # (S,)
    h2_safe = np.where(h2 > 0, h2, 1.0)[:, None]
    ratio = np.where(h2[:, None] > 0, np.where(used, d2, 0.0) / h2_safe, 0.0)
    w = np.where(used, np.sqrt(np.exp(-locality * ratio)), 0.0)  # (S, k)

    # weighted ridge regression with the constant column (the prediction, and the paper's slope)
    Phi = np.concatenate([Z, np.ones((S, k, 1))], axis=2) * w[..., None]  # (S, k, p+1)
    Yw = Y * w[..., None]  # (S, k, n)
    Pt = np.swapaxes(Phi, 1, 2)
    X1, ok1 = _cholesky_solve(Pt @ Phi + ridge * np.eye(p + 1), Pt @ Yw)  # (S, p+1, n)
    lo = np.min(np.where(used[..., None], Y, np.inf), axis=1)
    hi = np.max(np.where(used[..., None], Y, -np.inf), axis=1)
    delta = np.clip(X1[:, p, :], lo, hi)  # (S, n)

    if intercept:
        X, ok = X1[:, :p, :], ok1
    else:
        # GRL's Jacobian: strip the constant column and re-fit the slope.
        Phi0 = Phi[:, :, :p]
        P0t = np.swapaxes(Phi0, 1, 2)
        X, ok = _cholesky_solve(P0t @ Phi0 + ridge * np.eye(p), P0t @ Yw)  # (S, p, n)
    ok = ok & (counts >= max(min_samples, 1))
    Xt = np.swapaxes(X, 1, 2)  # (S, n, p)
    A = np.eye(n) + Xt[:, :, :n]
    B = Xt[:, :, n:p].copy()
    A[~ok] = np.nan
    B[~ok] = np.nan
    delta[~ok] = np.nan
    return LlrFit(A=A, B=B, ok=ok, delta=delta)

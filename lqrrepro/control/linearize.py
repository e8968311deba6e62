"""Central-difference linearisation of one full control step (GRL c883b9e6
``base/src/environments/observation.cpp``).

GRL's ``ObservationModel::jacobian`` perturbs every observation and action coordinate by
``+-jacobian_step/2`` and differences one full control step of the known model (obs -> state,
actuate, RK4, observe). The result is the *discrete-time* pair (A, B) in observation coordinates.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from lqrrepro.errors import LqrreproError

BatchedModel = Callable[[np.ndarray, np.ndarray], np.ndarray]
"f(obs (S, n), action (S, m)) -> next obs (S, n)"


class Linearization(NamedTuple):
    """Discrete-time linear model x' ~ f(x0, u0) + A (x - x0) + B (u - u0)."""

    A: np.ndarray
    "(n, n) state Jacobian df/dx at (x0, u0)"
    B: np.ndarray
    "(n, m) action Jacobian df/du at (x0, u0)"


def linearize(f: BatchedModel, x0: np.ndarray, u0: np.ndarray, step: float) -> Linearization:
    r"""Jacobians of a batched one-step model by central differences.

    .. math::
        A_{:,i} = \frac{f(x_0 + \tfrac{h}{2} e_i, u_0) - f(x_0 - \tfrac{h}{2} e_i, u_0)}{h}, \qquad
        B_{:,j} = \frac{f(x_0, u_0 + \tfrac{h}{2} e_j) - f(x_0, u_0 - \tfrac{h}{2} e_j)}{h}

    All ``2 (n + m)`` perturbed points go through ``f`` as one batch.

    Parameters
    ----------
    f : callable
        ``f(obs (S, n), action (S, m)) -> (S, n)``, one full control step of the model.
    x0 : (n,) array_like
        Operating point (observation coordinates).
    u0 : (m,) array_like
        Operating action.
    step : float
        Total difference step h (GRL's ``jacobian_step``); each coordinate moves by ``+-h/2``.

    Returns
    -------
    Linearization
        ``A (n, n)`` and ``B (n, m)``.

    Raises
    ------
    LqrreproError
        If ``step`` is not positive or ``f`` returns the wrong shape.

    Examples
    --------
    >>> import numpy as np
    >>> A0, B0 = np.array([[1.0, 0.1], [0.0, 1.0]]), np.array([[0.0], [0.1]])
    >>> lin = linearize(lambda x, u: x @ A0.T + u @ B0.T, np.zeros(2), np.zeros(1), 1e-3)
    >>> bool(np.allclose(lin.A, A0) and np.allclose(lin.B, B0))
    True
    """
    x0 = np.asarray(x0, dtype=float)
    u0 = np.asarray(u0, dtype=float)
    if x0.ndim != 1 or u0.ndim != 1:
        raise LqrreproError(f"linearize: x0 and u0 must be vectors, found shapes {x0.shape} and {u0.shape}")
    if not step > 0:
        raise LqrreproError(f"linearize: step must be positive, found {step!r}")
    n, m = x0.size, u0.size
    p = n + m
    E = np.eye(p) * (step / 2)
    points = np.concatenate([x0, u0])[None, :] + np.concatenate([E, -E])  # (2p, p): +h/2 rows, then -h/2
    out = np.asarray(f(points[:, :n], points[:, n:]), dtype=float)
    if out.shape != (2 * p, n):
        raise LqrreproError(f"linearize: f(obs, action) shape: expected ({2 * p}, {n}), found {out.shape}")
    J = ((out[:p] - out[p:]) / step).T  # (n, p)
    return Linearization(A=J[:, :n].copy(), B=J[:, n:].copy())

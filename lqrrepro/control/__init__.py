"""LQR at the goal (known model or learned dynamics) and fixed-controller episodes.

``linearize`` differences one control step, ``lqr`` solves the DARE and forms the gain, feedforward and
the clipped state-feedback action, ``llr`` fits the learned local model, ``rollout`` runs episodes.
"""

from lqrrepro.control.linearize import Linearization, linearize
from lqrrepro.control.llr import LlrFit, llr_jacobian, state_change
from lqrrepro.control.lqr import (
    DareSolution,
    Lqr,
    LqrController,
    dare_iteration,
    dare_residual,
    feedforward,
    known_model_lqr,
    lqr_action,
    lqr_gain,
    solve_dare,
)

__all__ = [
    "DareSolution",
    "Linearization",
    "LlrFit",
    "Lqr",
    "LqrController",
    "dare_iteration",
    "dare_residual",
    "feedforward",
    "known_model_lqr",
    "linearize",
    "llr_jacobian",
    "lqr_action",
    "lqr_gain",
    "solve_dare",
    "state_change",
]

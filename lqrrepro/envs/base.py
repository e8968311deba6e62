"""What every task shares: the step result, GRL's RK4 with zero-order hold, angle helpers, the Task base.

A task is a frozen object over numpy. Every array has a leading seed/batch axis ``S``; the internal
state carries no time (the caller counts integer steps) and keeps angles unwrapped, as GRL does, so the
integration is the same as GRL's. Nothing here opens a file, reads the clock or touches a global RNG:
randomness comes only from the ``np.random.Generator`` of each seed, passed in.
"""

from __future__ import annotations

import functools
import itertools
from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import ClassVar, NamedTuple

import numpy as np

from lqrrepro.errors import LqrreproError
from lqrrepro.recipe import TaskConfig

TWO_PI = 2.0 * np.pi

Derivative = Callable[[np.ndarray, np.ndarray], np.ndarray]
"deriv(state (S, ns), action (S, m)) -> d state / dt (S, ns)"


class UnknownTask(LqrreproError):
    """An environment name that is not one of the registered tasks."""


class StepResult(NamedTuple):
    """One control step of a batch of systems."""

    next_state: np.ndarray
    "(S, ns) internal state after the step (angles unwrapped)"
    reward: np.ndarray
    "(S,) reward, evaluated on the state GRL uses for this task (see the task's docstring)"
    terminated: np.ndarray
    """(S,) bool: the episode ends here; *non-absorbing* (the learner bootstraps) unless the task's
    ``exit_absorbing``; timeouts are the caller's"""


def rk4(deriv: Derivative, state: np.ndarray, action: np.ndarray, dt: float, substeps: int) -> np.ndarray:
    """Classical fourth-order Runge-Kutta over one control step, action held constant (zero-order hold).

    Performs ``substeps`` RK4 steps of size ``h = dt / substeps``, as GRL's ``DynamicalModel::step``.
    ``deriv`` is evaluated at every stage, so state-dependent rules inside it (end stops, walls, the
    flyer's obstacle) act at every stage, as in GRL.

    Parameters
    ----------
    deriv : callable
        ``deriv(state (S, ns), action (S, m)) -> (S, ns)``.
    state : (S, ns) ndarray
    action : (S, m) ndarray
    dt : float
        control step, seconds.
    substeps : int
        RK4 steps per control step.

    Returns
    -------
    (S, ns) ndarray, the state after ``dt``.
    """
    h = dt / substeps
    x = np.asarray(state, dtype=np.float64)
    for _ in range(substeps):
        k1 = deriv(x, action)
        k2 = deriv(x + 0.5 * h * k1, action)
        k3 = deriv(x + 0.5 * h * k2, action)
        k4 = deriv(x + h * k3, action)
        x = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return x


def wrap_to_two_pi(angle: np.ndarray) -> np.ndarray:
    """GRL's ``a = fmod(angle, 2 pi); if (a < 0) a += 2 pi``: an angle in [0, 2 pi)."""
    a = np.fmod(angle, TWO_PI)
    return np.where(a < 0.0, a + TWO_PI, a)


def angle_error(theta: np.ndarray) -> np.ndarray:
    """GRL's reward angle: ``a = fmod(|theta|, 2 pi); if (a > pi) a -= 2 pi``, in (-pi, pi].

    Its magnitude is the distance of ``theta`` to the nearest multiple of 2 pi (upright, theta = 0).
    """
    a = np.fmod(np.abs(theta), TWO_PI)
    return np.where(a > np.pi, a - TWO_PI, a)


def uniform_discretization(low: np.ndarray, high: np.ndarray, steps: Sequence[int]) -> np.ndarray:
    """All combinations of ``steps[j]`` evenly spaced values in [low_j, high_j]; (prod(steps), m).

    The first dimension varies slowest (``itertools.product`` order).
    """
    axes = [np.linspace(lo, hi, k) for lo, hi, k in zip(low, high, steps, strict=True)]
    return np.array(list(itertools.product(*axes)), dtype=np.float64).reshape(-1, len(axes))


def _frozen(array: np.ndarray) -> np.ndarray:
    array = np.array(array, dtype=np.float64)
    array.setflags(write=False)
    return array


def _check_batch(name: str, array: np.ndarray, width: int) -> np.ndarray:
    array = np.asarray(array, dtype=np.float64)
    if array.ndim != 2 or array.shape[1] != width:
        raise ValueError(f"{name} must have shape (S, {width}); found {array.shape}")
    return array


@dataclass(frozen=True)
class Task(ABC):
    """A task: dynamics, reward, starts, observation and network view, over a batch axis S.

    Subclasses set the class attributes and implement the abstract methods; the shared members
    (sizes, action range, discretisation, LQR matrices, capture box, action normalisation) come from
    the recipe section ``config``, an instance of ``config_class``. A subclass registered under the
    entry-point group ``lqrrepro.tasks`` is a task of every command (docs/tasks.md).
    """

    config: TaskConfig
    "the task's recipe section"

    config_class: ClassVar[type]
    "the dataclass of the task's recipe section ``[name]`` (:class:`~lqrrepro.recipe.TaskConfig`'s fields)"
    name: ClassVar[str]
    gym_id: ClassVar[str]
    "its Gymnasium id (``lqrrepro/Name-v0``)"
    default_recipe: ClassVar[str] = "paper"
    "a recipe (name or path) with this task's section: what Gymnasium builds it from, what errors point to"
    state_dim: ClassVar[int]
    "internal state size (no time)"
    obs_dim: ClassVar[int]
    "GRL observation size n"
    action_dim: ClassVar[int]
    "action size m"
    feature_dim: ClassVar[int]
    "network input size (sin/cos expand the angle)"
    title: ClassVar[str]
    "what tables and figures call the task"
    angle_indices: ClassVar[tuple[int, ...]]
    "the obs indices of the wrapped angles"
    angle_interval: ClassVar[tuple[float, float]]
    "the interval the observation's angle wrapping keeps each angle in (its width is 2 pi)"

    @property
    def obs_wrapping(self) -> np.ndarray:
        """(n,) the wrapping width of each obs dimension: 2 pi at the angles, 0 (no wrapping) elsewhere."""
        width = np.zeros(self.obs_dim)
        width[list(self.angle_indices)] = self.angle_interval[1] - self.angle_interval[0]
        return width

    @property
    def observation_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """((n,), (n,)) the bounds the observation stays within: the angle interval at the angles, and
        +-inf elsewhere; a task whose dynamics clip a dimension overrides this (Gymnasium's Box)."""
        low, high = np.full(self.obs_dim, -np.inf), np.full(self.obs_dim, np.inf)
        low[list(self.angle_indices)], high[list(self.angle_indices)] = self.angle_interval
        return low, high

    # ---- recipe-derived constants -------------------------------------------------------------

    @property
    def control_step(self) -> float:
        """Seconds per control step."""
        return self.config.control_step

    @property
    def integration_steps(self) -> int:
        """RK4 sub-steps per control step."""
        return self.config.integration_steps

    @property
    def steps_per_episode(self) -> int:
        """Episode length in control steps (the timeout, counted by the caller)."""
        return self.config.steps_per_episode

    @functools.cached_property
    def action_high(self) -> np.ndarray:
        """(m,) upper action bound."""
        return _frozen(self.config.action_max)

    @functools.cached_property
    def action_low(self) -> np.ndarray:
        """(m,) lower action bound (symmetric range)."""
        return _frozen(-np.asarray(self.config.action_max))

    @functools.cached_property
    def discrete_actions(self) -> np.ndarray:
        """(k, m) the uniform discretisation {min, ..., max} per dimension (recipe discrete_steps)."""
        steps = self.config.protocol.discrete_steps
        if len(steps) != self.action_dim:
            raise ValueError(
                f"{self.name}.protocol.discrete_steps must have {self.action_dim} entries; found {len(steps)}"
            )
        return _frozen(uniform_discretization(self.action_low, self.action_high, steps))

    @functools.cached_property
    def goal_action(self) -> np.ndarray:
        """(m,) the LQR operating action."""
        return _frozen(np.zeros(self.action_dim))

    @functools.cached_property
    def lqr_Q(self) -> np.ndarray:
        """(n, n) LQR state cost, diagonal from the recipe."""
        return _frozen(np.diag(self.config.lqr.Q))

    @functools.cached_property
    def lqr_R(self) -> np.ndarray:
        """(m, m) LQR action cost, diagonal from the recipe."""
        return _frozen(np.diag(self.config.lqr.R))

    @functools.cached_property
    def capture_half_width(self) -> np.ndarray:
        """(n,) half width of the capture box around ``goal_obs``."""
        return _frozen(self.config.capture.half_width)

    @property
    def exit_absorbing(self) -> bool:
        """Whether a termination (``StepResult.terminated``) is terminal absorbing; no task but the flyer
        terminates, and the flyer's exit is absorbing only with ``flyer.exit_absorbing = true``."""
        return False

    @property
    @abstractmethod
    def goal_obs(self) -> np.ndarray:
        """(n,) the LQR operating point in observation coordinates."""

    # ---- dynamics -----------------------------------------------------------------------------

    @abstractmethod
    def state_derivative(self, state: np.ndarray, action: np.ndarray) -> np.ndarray:
        """(S, ns) d state / dt, with the task's state-dependent rules (end stops, walls, obstacle)."""

    @abstractmethod
    def step(self, state: np.ndarray, action: np.ndarray) -> StepResult:
        """One control step (RK4, zero-order hold) from ``state`` (S, ns) with ``action`` (S, m)."""

    def integrate(self, state: np.ndarray, action: np.ndarray) -> np.ndarray:
        """(S, ns) the state one control step later, the action applied as given."""
        return rk4(self.state_derivative, state, action, self.control_step, self.integration_steps)

    # ---- starts -------------------------------------------------------------------------------

    @abstractmethod
    def learning_start(self, rngs: Sequence[np.random.Generator]) -> np.ndarray:
        """(S, ns) start of a learning episode, one draw per seed from its own generator."""

    @abstractmethod
    def test_start(self, S: int) -> np.ndarray:
        """(S, ns) the deterministic start of a test episode."""

    # ---- observation ----------------------------------------------------------------------------

    @abstractmethod
    def observe(self, state: np.ndarray) -> np.ndarray:
        """(S, n) the GRL observation of internal states (S, ns)."""

    @abstractmethod
    def state_from_obs(self, obs: np.ndarray) -> np.ndarray:
        """(S, ns) the internal state of observations (S, n), GRL's ``invert``."""

    @abstractmethod
    def features(self, obs: np.ndarray) -> np.ndarray:
        """(S, feature_dim) what the networks see (GRL's normalizing + geometric projectors)."""

    def obs_step(self, obs: np.ndarray, action: np.ndarray) -> np.ndarray:
        """(S, n) the known model in observation coordinates: observe(step(state_from_obs(obs), a))."""
        return self.observe(self.step(self.state_from_obs(obs), action).next_state)

    def in_capture(self, obs: np.ndarray) -> np.ndarray:
        """(S,) bool: ``all(|obs - goal_obs| <= capture_half_width)``."""
        obs = _check_batch("obs", obs, self.obs_dim)
        return np.all(np.abs(obs - self.goal_obs) <= self.capture_half_width, axis=1)

"""Pendulum swing-up: GRL's ``dynamics/pendulum`` with ``task/pendulum/swingup`` (GRL c883b9e6
``base/src/environments/pendulum.cpp``).

## Description
A DC motor drives a pendulum (a disc with an off-centre mass) that starts hanging down and must be swung
up and held upright. The motor is too weak to lift it in one go. Internal state ``[theta, theta_dot]``;
theta = 0 is upright, theta = pi hangs down. theta is kept unwrapped, as in GRL.

    theta_ddot = (m g l sin(theta) - b theta_dot - (K^2 / R) theta_dot + (K / R) u) / J

with every constant from the recipe section ``[pendulum]`` (J, m, g, l, b, K, R). One control step is
``control_step`` = 0.03 s of ``integration_steps`` = 5 RK4 sub-steps with u held constant.

## Action Space
| Num | Action        | Min | Max |
|-----|---------------|-----|-----|
| 0   | motor voltage | -3  | 3   |

The task clips u to [-action_max, action_max] before integrating (GRL's ``actuate``); the reward charges
the clipped u. Discrete learners use {-3, 0, 3} (``protocol.discrete_steps``).

## Observation Space
| Num | Observation                                         | Min     | Max    |
|-----|-----------------------------------------------------|---------|--------|
| 0   | angle a = fmod(theta + pi, 2 pi) in [0, 2 pi)       | 0       | 2 pi   |
| 1   | angular velocity theta_dot (rad/s)                  | -12 pi  | 12 pi  |

**Note:** the upright goal is obs angle a = pi and hanging down is a = 0 (or 2 pi). The velocity range is
GRL's normalisation range (``velocity_range``), not a bound; nothing is clipped. The networks see
``features(obs) = [sin a, cos a, (theta_dot + 12 pi) / (24 pi)]``.

## Rewards
Evaluated on the **next** state (after the step) and the applied, clipped action:

    a' = fmod(|theta'|, 2 pi), minus 2 pi if a' > pi        (angle error in (-pi, pi])
    r  = -5 a'^2 - 0.1 theta_dot'^2 - u^2

(weights ``reward_state_weights``, ``reward_action_weights``). Within the velocity range the minimum is
-5 pi^2 - 0.1 (12 pi)^2 - 9 = -200.47; the maximum is 0, upright at rest with u = 0. Hanging still with
u = 0 costs -5 pi^2 = -49.35 per step, so a do-nothing episode returns -4934.8.

## Starting State
Hanging at rest, ``[pi, 0]``, for learning and test episodes alike (GRL's ``randomization: 0``).

## Episode End
1. Truncation: 100 steps (``steps_per_episode``; GRL's ``timeout: 2.99`` s). Counted by the caller.

There is no termination; ``terminated`` is always false.

## Arguments
Every constant comes from the recipe section ``[pendulum]`` (``PendulumConfig``):

>>> from lqrrepro.envs import make_task
>>> from lqrrepro.recipe import load_recipe
>>> task = make_task(load_recipe("paper"), "pendulum")
>>> task.observe(task.test_start(1))
array([[0., 0.]])
>>> round(float(task.step(task.test_start(1), np.zeros((1, 1))).reward[0]), 3)
-49.348

## Version History
- v0: GRL's paper-time code (c883b9e6, 2019-10-21).

## Deviations from the textbook model
None in the dynamics. GRL scores the next state (Gymnasium's pendulum scores the previous one), and the
action cost is on the clipped voltage.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from lqrrepro.envs.base import StepResult, Task, _check_batch, _frozen, angle_error, wrap_to_two_pi
from lqrrepro.recipe import PendulumConfig


@dataclass(frozen=True)
class PendulumTask(Task):
    """Pendulum swing-up over a batch axis; see the module docstring for the tables."""

    config: PendulumConfig

    config_class: ClassVar[type] = PendulumConfig

    name: ClassVar[str] = "pendulum"
    gym_id: ClassVar[str] = "lqrrepro/PendulumSwingup-v0"
    state_dim: ClassVar[int] = 2
    obs_dim: ClassVar[int] = 2
    action_dim: ClassVar[int] = 1
    feature_dim: ClassVar[int] = 3
    title: ClassVar[str] = "pendulum swing-up"
    angle_indices: ClassVar[tuple[int, ...]] = (0,)
    angle_interval: ClassVar[tuple[float, float]] = (0.0, 2 * np.pi)

    @property
    def goal_obs(self) -> np.ndarray:
        """(2,) upright at rest: obs angle pi, velocity 0."""
        return _frozen([np.pi, 0.0])

    def state_derivative(self, state: np.ndarray, action: np.ndarray) -> np.ndarray:
        """(S, 2) [theta_dot, theta_ddot] for voltage ``action`` (S, 1), applied as given."""
        c = self.config
        theta, theta_dot = state[:, 0], state[:, 1]
        u = action[:, 0]
        theta_ddot = (
            c.mass * c.gravity * c.length * np.sin(theta)
            - c.damping * theta_dot
            - (c.torque_constant**2 / c.resistance) * theta_dot
            + (c.torque_constant / c.resistance) * u
        ) / c.inertia
        return np.stack([theta_dot, theta_ddot], axis=1)

    def actuate(self, action: np.ndarray) -> np.ndarray:
        """(S, 1) the voltage actually applied: ``action`` clipped to the action range (GRL)."""
        return np.clip(action, self.action_low, self.action_high)

    def reward(self, next_state: np.ndarray, applied_action: np.ndarray) -> np.ndarray:
        """(S,) GRL's swing-up reward on the next state and the applied (clipped) action."""
        w_angle, w_velocity = self.config.reward_state_weights
        (w_action,) = self.config.reward_action_weights
        error = angle_error(next_state[:, 0])
        return -w_angle * error**2 - w_velocity * next_state[:, 1] ** 2 - w_action * applied_action[:, 0] ** 2

    def step(self, state: np.ndarray, action: np.ndarray) -> StepResult:
        """Clip the voltage, integrate one control step, score the next state."""
        state = _check_batch("state", state, self.state_dim)
        applied = self.actuate(_check_batch("action", action, self.action_dim))
        next_state = self.integrate(state, applied)
        reward = self.reward(next_state, applied)
        return StepResult(next_state, reward, np.zeros(state.shape[0], dtype=bool))

    def learning_start(self, rngs: Sequence[np.random.Generator]) -> np.ndarray:
        """(S, 2) hanging at rest; deterministic, the generators are not drawn from."""
        return self.test_start(len(rngs))

    def test_start(self, S: int) -> np.ndarray:
        """(S, 2) hanging at rest, ``[pi, 0]``."""
        return np.tile([np.pi, 0.0], (S, 1))

    def observe(self, state: np.ndarray) -> np.ndarray:
        """(S, 2) ``[fmod(theta + pi, 2 pi) in [0, 2 pi), theta_dot]``."""
        return np.stack([wrap_to_two_pi(state[:, 0] + np.pi), state[:, 1]], axis=1)

    def state_from_obs(self, obs: np.ndarray) -> np.ndarray:
        """(S, 2) ``[a - pi, theta_dot]``."""
        return np.stack([obs[:, 0] - np.pi, obs[:, 1]], axis=1)

    def features(self, obs: np.ndarray) -> np.ndarray:
        """(S, 3) ``[sin a, cos a, (theta_dot + V) / (2 V)]`` with V = ``velocity_range``."""
        v = self.config.velocity_range
        # GRL normalises a over [0, 2 pi] to [0, 1], then takes sin/cos of 2 pi times that: of a itself.
        a = obs[:, 0]
        return np.stack([np.sin(a), np.cos(a), (obs[:, 1] + v) / (2.0 * v)], axis=1)

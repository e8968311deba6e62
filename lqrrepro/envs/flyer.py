"""2-D flyer with obstacle: GRL's ``dynamics/flyer2d`` (``obstacle: 1``) with ``task/flyer2d/regulator``.

## Description
A planar quadrotor-like rod with a thruster at each end must fly from below-left of an obstacle slab to
the origin and hover there (GRL c883b9e6 ``base/src/environments/flyer2d.cpp``, config
``cfg/flyer2d/ddpg_obstacle.yaml``). Internal state
``[x, y, theta, x_dot, y_dot, theta_dot]``, theta kept unwrapped. With actions a = [a_L, a_R] the thrust
per side is ``thrust_offset + a`` (0.5 N + a):

    x_ddot     = -(2 * 0.5 + a_L + a_R) sin(theta) / m
    y_ddot     =  (2 * 0.5 + a_L + a_R) cos(theta) / m - g
    theta_ddot =  (a_R - a_L) l / I,        I = m l^2 / 3

Hovering needs a_L = a_R = (m g - 1) / 2 = -0.0095; at a = 0 the flyer accelerates upward at 0.19 m/s^2.
One control step is ``control_step`` = 0.05 s of 5 RK4 sub-steps with a held constant. Two rules act
inside the equations of motion, at every RK4 stage:

- **Walls** at |x| = |y| = ``wall`` = 1: if x > 1, dx/dt > 0 becomes 0 and x_ddot > 0 becomes 0
  (independently); mirrored for x < -1 and for y.
- **Obstacle** (``obstacle = true``), the open box -0.4 < x < 0.1, -0.3 < y < -0.2 (strict inequalities,
  ``obstacle_low``, ``obstacle_high``): inside it, if dy/dt > 0 then dy/dt = 0 and, if y_ddot > 0, also
  y_ddot = 0. Coming up from below the flyer cannot rise through the slab (it stays at y ~ -0.2995 with
  y_dot frozen); it can slide out sideways, fall, or pass down from above. Velocities are never reset.

## Action Space
| Num | Action                     | Min  | Max |
|-----|----------------------------|------|-----|
| 0   | left thrust change a_L (N) | -0.1 | 0.1 |
| 1   | right thrust change a_R (N)| -0.1 | 0.1 |

Applied as given (GRL's task does not clip; policies clip). Discrete learners use {-0.1, 0, 0.1}^2 (9).

## Observation Space
| Num | Observation                               | Min    | Max   |
|-----|-------------------------------------------|--------|-------|
| 0   | x (m)                                     | -1     | 1     |
| 1   | y (m)                                     | -1     | 1     |
| 2   | theta wrapped to [-pi, pi)                | -pi    | pi    |
| 3   | x_dot (m/s)                               | -10    | 10    |
| 4   | y_dot (m/s)                               | -10    | 10    |
| 5   | theta_dot (rad/s)                         | -10 pi | 10 pi |

**Note:** the ranges are GRL's normalisation ranges (``position_range``, ``velocity_range``,
``angular_velocity_range``), not bounds. The networks see
``features(obs) = [x, y, sin theta, cos theta, x_dot/10, y_dot/10, theta_dot/(10 pi)]`` (GRL's DDPG flyer
projector); ``feature_scaling = "unsigned"`` maps every range to [0, 1] as GRL's DQN configs do.

## Rewards
GRL's regulator reward, evaluated on the state **before** the step (the pre-transition state) and the
action, after replacing theta by ``fmod(theta, pi)`` (C's fmod of the unwrapped angle):

    r = -0.5 (q . s^2) - 0.5 (r . a^2) = -0.5 (x^2 + y^2 + fmod(theta, pi)^2) - 0.5 (a_L^2 + a_R^2)

(q = ``reward_state_weights`` = [1, 1, 1, 0, 0, 0], r = ``reward_action_weights`` = [1, 1], goal 0). The
maximum is 0 at the origin, level, with a = 0; inside the area the minimum is -0.5 (2 + pi^2) - 0.01.

## Starting State
- Learning episodes: N(``start``, ``start_stddev``) per seed from its own generator,
  start = [-0.4, -0.4, 0, 0, 0, 0], stddev = [0.1, 0.1, 0.1, 0, 0, 0]; about 6.8 % start inside the slab.
- Test episodes: exactly ``start``. A level flyer with equal thrusts stays at x = -0.4 exactly, which is
  *not* inside the strict obstacle box, so a zero-action test flyer rises past the slab's left edge.

## Episode End
1. Termination (**non-absorbing**): |x| >= ``area`` or |y| >= ``area`` (1) after the step. GRL treats it
   like a timeout (``terminal = 1``): the learner bootstraps from the last state. With
   ``exit_absorbing = true`` it is terminal absorbing instead (GRL's ``terminal = 2`` before d4f267d7):
   no bootstrap, and the Gymnasium wrapper reports ``terminated``.
2. Truncation: 400 steps (``steps_per_episode``; GRL's ``timeout: 20`` s). Counted by the caller.

## Arguments
Every constant comes from the recipe section ``[flyer]`` (``FlyerConfig``); ``obstacle = false`` removes
the slab:

>>> from lqrrepro.envs import make_task
>>> from lqrrepro.recipe import load_recipe
>>> task = make_task(load_recipe("paper"), "flyer")
>>> task.learning_start([np.random.default_rng(123)])
array([[-0.49891214, -0.43677867,  0.12879253,  0.        ,  0.        ,
         0.        ]])
>>> task.test_start(1)
array([[-0.4, -0.4,  0. ,  0. ,  0. ,  0. ]])
>>> round(float(task.step(task.test_start(1), np.zeros((1, 2))).reward[0]), 2)
-0.16

## Version History
- v0: GRL's paper-time code (c883b9e6, 2019-10-21; obstacle and non-absorbing exit from d4f267d7).

## Deviations from the textbook model
- Leaving the area ends the episode without being absorbing (GRL since d4f267d7).
- ``fmod(theta, pi)`` in the reward makes the angle cost zero upside down (theta = +-pi) and depends on the
  number of turns (theta is unwrapped).
- The reward scores the pre-transition state, and has the 0.5 factors (the LQR's Q, R omit them).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from lqrrepro.envs.base import TWO_PI, StepResult, Task, _check_batch, _frozen
from lqrrepro.recipe import FlyerConfig


@dataclass(frozen=True)
class FlyerTask(Task):
    """2-D flyer with obstacle over a batch axis; see the module docstring for the tables."""

    config: FlyerConfig

    config_class: ClassVar[type] = FlyerConfig

    name: ClassVar[str] = "flyer"
    gym_id: ClassVar[str] = "lqrrepro/Flyer2D-v0"
    state_dim: ClassVar[int] = 6
    obs_dim: ClassVar[int] = 6
    action_dim: ClassVar[int] = 2
    feature_dim: ClassVar[int] = 7
    title: ClassVar[str] = "2d flyer"
    angle_indices: ClassVar[tuple[int, ...]] = (2,)
    angle_interval: ClassVar[tuple[float, float]] = (-np.pi, np.pi)

    @property
    def exit_absorbing(self) -> bool:
        """Leaving the area is terminal absorbing (``exit_absorbing``; GRL before d4f267d7)."""
        return self.config.exit_absorbing

    @property
    def goal_obs(self) -> np.ndarray:
        """(6,) hovering level at the origin."""
        return _frozen(np.zeros(6))

    def state_derivative(self, state: np.ndarray, action: np.ndarray) -> np.ndarray:
        """(S, 6) d state/dt with the walls and the obstacle, thrust changes ``action`` (S, 2) as given."""
        c = self.config
        x, y, theta = state[:, 0], state[:, 1], state[:, 2]
        x_dot, y_dot, theta_dot = state[:, 3], state[:, 4], state[:, 5]
        a_left, a_right = action[:, 0], action[:, 1]
        inertia = c.mass * c.arm_length**2 / 3.0  # GRL: m * 4 l^2 / 12, a rod of length 2 l
        thrust = 2.0 * c.thrust_offset + a_left + a_right
        dx_dt, dy_dt = x_dot, y_dot
        x_ddot = -thrust * np.sin(theta) / c.mass
        y_ddot = thrust * np.cos(theta) / c.mass - c.gravity
        theta_ddot = (a_right - a_left) * c.arm_length / inertia

        # Walls: keep position and velocity from growing outward (they cannot be reset inside the EOM).
        wall = c.wall
        dx_dt = np.where(((x > wall) & (dx_dt > 0.0)) | ((x < -wall) & (dx_dt < 0.0)), 0.0, dx_dt)
        x_ddot = np.where(((x > wall) & (x_ddot > 0.0)) | ((x < -wall) & (x_ddot < 0.0)), 0.0, x_ddot)
        dy_dt = np.where(((y > wall) & (dy_dt > 0.0)) | ((y < -wall) & (dy_dt < 0.0)), 0.0, dy_dt)
        y_ddot = np.where(((y > wall) & (y_ddot > 0.0)) | ((y < -wall) & (y_ddot < 0.0)), 0.0, y_ddot)

        if c.obstacle:
            (x_low, y_low), (x_high, y_high) = c.obstacle_low, c.obstacle_high
            inside = (x > x_low) & (x < x_high) & (y > y_low) & (y < y_high)
            rising = inside & (dy_dt > 0.0)
            dy_dt = np.where(rising, 0.0, dy_dt)
            y_ddot = np.where(rising & (y_ddot > 0.0), 0.0, y_ddot)

        return np.stack([dx_dt, dy_dt, theta_dot, x_ddot, y_ddot, theta_ddot], axis=1)

    def reward(self, state: np.ndarray, action: np.ndarray) -> np.ndarray:
        """(S,) GRL's regulator reward on the pre-transition ``state``, with theta -> fmod(theta, pi)."""
        q = np.asarray(self.config.reward_state_weights)
        r = np.asarray(self.config.reward_action_weights)
        scored = np.array(state, dtype=np.float64)
        scored[:, 2] = np.fmod(state[:, 2], np.pi)
        # elementwise sums, not BLAS: a seed's reward must not depend on the batch it is in
        return -0.5 * np.sum(q * scored**2, axis=1) - 0.5 * np.sum(r * np.asarray(action) ** 2, axis=1)

    def left_area(self, state: np.ndarray) -> np.ndarray:
        """(S,) bool: |x| >= area or |y| >= area."""
        area = self.config.area
        return (np.abs(state[:, 0]) >= area) | (np.abs(state[:, 1]) >= area)

    def step(self, state: np.ndarray, action: np.ndarray) -> StepResult:
        """Score the current state, integrate one control step, end (non-absorbing) on leaving the area."""
        state = _check_batch("state", state, self.state_dim)
        action = _check_batch("action", action, self.action_dim)
        reward = self.reward(state, action)
        next_state = self.integrate(state, action)
        return StepResult(next_state, reward, self.left_area(next_state))

    def learning_start(self, rngs: Sequence[np.random.Generator]) -> np.ndarray:
        """(S, 6) one draw of N(start, start_stddev) per seed, from that seed's generator."""
        mean = np.asarray(self.config.start, dtype=np.float64)
        stddev = np.asarray(self.config.start_stddev, dtype=np.float64)
        return np.stack([rng.normal(mean, stddev) for rng in rngs]).reshape(len(rngs), self.state_dim)

    def test_start(self, S: int) -> np.ndarray:
        """(S, 6) exactly ``start``."""
        return np.tile(np.asarray(self.config.start, dtype=np.float64), (S, 1))

    def observe(self, state: np.ndarray) -> np.ndarray:
        """(S, 6) the state, theta wrapped to [-pi, pi) (GRL: fmod(theta + pi, 2 pi), +2 pi if < 0, - pi)."""
        obs = np.array(state, dtype=np.float64)
        wrapped = np.fmod(state[:, 2] + np.pi, TWO_PI)
        obs[:, 2] = np.where(wrapped < 0.0, wrapped + TWO_PI, wrapped) - np.pi
        return obs

    def state_from_obs(self, obs: np.ndarray) -> np.ndarray:
        """(S, 6) the observation is the state (theta wrapped)."""
        return np.array(obs, dtype=np.float64)

    def features(self, obs: np.ndarray) -> np.ndarray:
        """(S, 7) ``[x/P, y/P, sin theta, cos theta, x_dot/V, y_dot/V, theta_dot/W]`` (recipe ranges).

        With ``feature_scaling = "unsigned"`` (GRL's DQN projector pattern) each range maps to [0, 1]
        instead, ``(v/R + 1)/2``, and the angle, normalised to [0, 1] first, is read as
        ``sin, cos of 2 pi (theta + pi)/(2 pi)`` = ``-sin theta, -cos theta``."""
        c = self.config
        p, v, w = c.position_range, c.velocity_range, c.angular_velocity_range
        theta = obs[:, 2]
        signed = np.stack([obs[:, 0] / p, obs[:, 1] / p, obs[:, 3] / v, obs[:, 4] / v, obs[:, 5] / w], axis=1)
        if c.feature_scaling == "unsigned":
            ranged, sin, cos = (signed + 1.0) / 2.0, np.sin(theta + np.pi), np.cos(theta + np.pi)
        else:
            ranged, sin, cos = signed, np.sin(theta), np.cos(theta)
        return np.concatenate([ranged[:, :2], sin[:, None], cos[:, None], ranged[:, 2:]], axis=1)

"""The acrobot swing-up and balance: a two-link pendulum driven at the elbow only, as an lqrrepro task.

Written only against lqrrepro's public task interface (``lqrrepro.envs.base.Task`` and the recipe's
``LqrConfig``, ``CaptureConfig``, ``ProtocolConfig``); registered by this package's ``pyproject.toml``
under the entry-point group ``lqrrepro.tasks``. docs/tasks.md walks through it.

## Description
Two links hang from a fixed pivot; a motor at the joint between them (the elbow) applies a torque, the
shoulder is passive. The acrobot starts hanging down and must be swung up and held with both links
upright, a standard underactuated control exercise: an energy-pumping swing-up, then an LQR at the top
(Spong 1995, "The swing up control problem for the Acrobot", IEEE Control Systems 15(1)). The equations
and the constants are Sutton & Barto's (Reinforcement Learning: An Introduction, 1998, section 11.3; the
"book" dynamics of Gymnasium's ``Acrobot-v1``, which tests/test_acrobot.py checks them against):

    d1 = m1 lc1^2 + m2 (l1^2 + lc2^2 + 2 l1 lc2 cos th2) + I1 + I2
    d2 = m2 (lc2^2 + l1 lc2 cos th2) + I2
    phi2 = m2 lc2 g cos(th1 + th2 - pi/2)
    phi1 = -m2 l1 lc2 th2'^2 sin th2 - 2 m2 l1 lc2 th2' th1' sin th2
           + (m1 lc1 + m2 l1) g cos(th1 - pi/2) + phi2
    th2'' = (tau + d2/d1 phi1 - m2 l1 lc2 th1'^2 sin th2 - phi2) / (m2 lc2^2 + I2 - d2^2 / d1)
    th1'' = -(d2 th2'' + phi1) / d1

Internal state ``[th1, th2, th1', th2']``, unwrapped: th1 is the shoulder angle from hanging down, th2 the
elbow angle relative to the first link. The constants (:data:`SUTTON_BARTO`: m1 = m2 = 1 kg, l1 = 1 m,
lc1 = lc2 = 0.5 m, I1 = I2 = 1 kg m^2, g = 9.8 m/s^2) are named once and are not recipe keys: the recipe
section holds what a study varies (torque, step, reward, LQR, protocol).

## Action Space
| Num | Action        | Min  | Max |
|-----|---------------|------|-----|
| 0   | elbow torque  | -10  | 10  |  N m (``acrobot.action_max``)

Clipped to the range before integrating, like the pendulum. Discrete learners use {-10, 0, 10}.

## Observation Space
| Num | Observation                                   | Min   | Max  |
|-----|-----------------------------------------------|-------|------|
| 0   | shoulder a1 = th1 wrapped to [0, 2 pi)        | 0     | 2 pi |
| 1   | elbow a2 = th2 + pi wrapped to [0, 2 pi)      | 0     | 2 pi |
| 2   | shoulder velocity th1' (rad/s), clipped       | -4 pi | 4 pi |
| 3   | elbow velocity th2' (rad/s), clipped          | -9 pi | 9 pi |

The upright goal is obs ``[pi, pi, 0, 0]``: both angles sit mid-interval, away from the wrap. The
velocities are clipped after every control step (Sutton & Barto's bounds), so they are true bounds of the
Gymnasium Box. The networks see ``[sin a1, cos a1, sin a2, cos a2, th1' / 4 pi, th2' / 9 pi]``.

## Rewards
On the next state and the applied torque, as the pendulum's (the LQR's Q, R are this Hessian):

    r = -w0 e1^2 - w1 e2^2 - w2 th1'^2 - w3 th2'^2 - wu tau^2,   e1 = angle error of th1 - pi, e2 of th2

Hanging still costs -w0 pi^2 per step (-9870 over an episode with the recipe's w0 = 5); upright at rest
with no torque is 0.

## Starting State
Learning: hanging, each state coordinate uniform in +-``start_noise`` (Sutton & Barto's 0.1), one draw per
seed from its own generator. Test: hanging at rest, ``[0, 0, 0, 0]``.

## Episode End
Truncation at ``steps_per_episode`` (the caller's). No termination (Sutton & Barto end at a height; here
the task is to stay up).

## Deviations from Sutton & Barto
A control step of 0.05 s of 5 RK4 sub-steps (theirs: 0.2 s, four RK4 steps in the book, one in
Gymnasium), and a torque of +-10 N m (theirs: +-1): the LQR's region of attraction at the top shrinks
with the torque (at +-2 N m it holds under a third of the starts in the recipe's capture box, at +-10 N m
98 %), and the capture region is where the LQR is meant to be in control. The reward is quadratic
(theirs: -1 per step until the tip is a link length above the pivot).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar, NamedTuple

import numpy as np

from lqrrepro.envs.base import StepResult, Task, angle_error, wrap_to_two_pi
from lqrrepro.recipe import CaptureConfig, LqrConfig, ProtocolConfig


class AcrobotConstants(NamedTuple):
    """The physical constants of the two links (SI units)."""

    m1: float
    "mass of link 1, kg"
    m2: float
    "mass of link 2, kg"
    l1: float
    "length of link 1, m (link 2's length does not enter the dynamics)"
    lc1: float
    "pivot to the centre of mass of link 1, m"
    lc2: float
    "elbow to the centre of mass of link 2, m"
    I1: float
    "moment of inertia of link 1 about its centre of mass, kg m^2"
    I2: float
    "moment of inertia of link 2, kg m^2"
    g: float
    "gravity, m/s^2"
    max_velocity_1: float
    "|th1'| is clipped to this, rad/s"
    max_velocity_2: float
    "|th2'| is clipped to this, rad/s"


SUTTON_BARTO = AcrobotConstants(
    m1=1.0,
    m2=1.0,
    l1=1.0,
    lc1=0.5,
    lc2=0.5,
    I1=1.0,
    I2=1.0,
    g=9.8,
    max_velocity_1=4 * np.pi,
    max_velocity_2=9 * np.pi,
)
"Sutton & Barto (1998), section 11.3; Gymnasium's Acrobot-v1"

RECIPE = str(Path(__file__).resolve().parent.parent / "acrobot.toml")
"the example's recipe, examples/acrobot/acrobot.toml of this checkout (the paper's plus [acrobot])"


@dataclass(frozen=True)
class AcrobotConfig:
    """The recipe section ``[acrobot]``."""

    control_step: float
    "seconds per control step"
    integration_steps: int
    "RK4 sub-steps per control step"
    steps_per_episode: int
    action_max: tuple[float, ...]
    "|tau| <= action_max, N m"
    reward_state_weights: tuple[float, ...]
    "w0..w3 on [e1^2, e2^2, th1'^2, th2'^2]"
    reward_action_weights: tuple[float, ...]
    "wu on tau^2"
    start_noise: float
    "learning starts: every state coordinate uniform in +-start_noise around hanging at rest"
    lqr: LqrConfig
    capture: CaptureConfig
    protocol: ProtocolConfig


def derivative(state: np.ndarray, torque: np.ndarray, c: AcrobotConstants = SUTTON_BARTO) -> np.ndarray:
    """(S, 4) d/dt ``[th1, th2, th1', th2']`` under elbow torque (S,): the module docstring's equations."""
    th1, th2, w1, w2 = state.T
    d1 = c.m1 * c.lc1**2 + c.m2 * (c.l1**2 + c.lc2**2 + 2 * c.l1 * c.lc2 * np.cos(th2)) + c.I1 + c.I2
    d2 = c.m2 * (c.lc2**2 + c.l1 * c.lc2 * np.cos(th2)) + c.I2
    phi2 = c.m2 * c.lc2 * c.g * np.cos(th1 + th2 - np.pi / 2)
    phi1 = (
        -c.m2 * c.l1 * c.lc2 * w2**2 * np.sin(th2)
        - 2 * c.m2 * c.l1 * c.lc2 * w2 * w1 * np.sin(th2)
        + (c.m1 * c.lc1 + c.m2 * c.l1) * c.g * np.cos(th1 - np.pi / 2)
        + phi2
    )
    dw2 = (torque + d2 / d1 * phi1 - c.m2 * c.l1 * c.lc2 * w1**2 * np.sin(th2) - phi2) / (
        c.m2 * c.lc2**2 + c.I2 - d2**2 / d1
    )
    dw1 = -(d2 * dw2 + phi1) / d1
    return np.stack([w1, w2, dw1, dw2], axis=1)


@dataclass(frozen=True)
class AcrobotTask(Task):
    """Acrobot swing-up and balance over a batch axis; see the module docstring for the tables."""

    config: AcrobotConfig

    config_class: ClassVar[type] = AcrobotConfig
    name: ClassVar[str] = "acrobot"
    gym_id: ClassVar[str] = "lqrrepro/Acrobot-v0"
    default_recipe: ClassVar[str] = RECIPE
    title: ClassVar[str] = "acrobot swing-up"
    state_dim: ClassVar[int] = 4
    obs_dim: ClassVar[int] = 4
    action_dim: ClassVar[int] = 1
    feature_dim: ClassVar[int] = 6
    angle_indices: ClassVar[tuple[int, ...]] = (0, 1)
    angle_interval: ClassVar[tuple[float, float]] = (0.0, 2 * np.pi)

    @property
    def goal_obs(self) -> np.ndarray:
        """(4,) both links upright at rest: obs ``[pi, pi, 0, 0]``."""
        return np.array([np.pi, np.pi, 0.0, 0.0])

    @property
    def observation_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """The angles' interval and the clipped velocities' bounds."""
        high = np.array([2 * np.pi, 2 * np.pi, SUTTON_BARTO.max_velocity_1, SUTTON_BARTO.max_velocity_2])
        return np.array([0.0, 0.0, -high[2], -high[3]]), high

    def state_derivative(self, state: np.ndarray, action: np.ndarray) -> np.ndarray:
        """(S, 4) the state's time derivative for torque ``action`` (S, 1), applied as given."""
        return derivative(state, action[:, 0])

    def step(self, state: np.ndarray, action: np.ndarray) -> StepResult:
        """Clip the torque, integrate one control step, clip the velocities, score the next state."""
        state, action = np.asarray(state, dtype=np.float64), np.asarray(action, dtype=np.float64)
        applied = np.clip(action, self.action_low, self.action_high)
        next_state = self.integrate(state, applied)
        next_state[:, 2] = np.clip(
            next_state[:, 2], -SUTTON_BARTO.max_velocity_1, SUTTON_BARTO.max_velocity_1
        )
        next_state[:, 3] = np.clip(
            next_state[:, 3], -SUTTON_BARTO.max_velocity_2, SUTTON_BARTO.max_velocity_2
        )
        w = self.config.reward_state_weights
        (wu,) = self.config.reward_action_weights
        reward = (
            -w[0] * angle_error(next_state[:, 0] - np.pi) ** 2
            - w[1] * angle_error(next_state[:, 1]) ** 2
            - w[2] * next_state[:, 2] ** 2
            - w[3] * next_state[:, 3] ** 2
            - wu * applied[:, 0] ** 2
        )
        return StepResult(next_state, reward, np.zeros(state.shape[0], dtype=bool))

    def learning_start(self, rngs: Sequence[np.random.Generator]) -> np.ndarray:
        """(S, 4) hanging, each coordinate uniform in +-start_noise, one draw per seed's generator."""
        noise = self.config.start_noise
        return np.stack([rng.uniform(-noise, noise, self.state_dim) for rng in rngs])

    def test_start(self, S: int) -> np.ndarray:
        """(S, 4) hanging at rest."""
        return np.zeros((S, self.state_dim))

    def observe(self, state: np.ndarray) -> np.ndarray:
        """(S, 4) ``[wrap(th1), wrap(th2 + pi), th1', th2']``."""
        return np.stack(
            [wrap_to_two_pi(state[:, 0]), wrap_to_two_pi(state[:, 1] + np.pi), state[:, 2], state[:, 3]],
            axis=1,
        )

    def state_from_obs(self, obs: np.ndarray) -> np.ndarray:
        """(S, 4) ``[a1, a2 - pi, th1', th2']``."""
        return np.stack([obs[:, 0], obs[:, 1] - np.pi, obs[:, 2], obs[:, 3]], axis=1)

    def features(self, obs: np.ndarray) -> np.ndarray:
        """(S, 6) ``[sin a1, cos a1, sin a2, cos a2, th1' / 4 pi, th2' / 9 pi]``, each in [-1, 1]."""
        a1, a2 = obs[:, 0], obs[:, 1]
        return np.stack(
            [
                np.sin(a1),
                np.cos(a1),
                np.sin(a2),
                np.cos(a2),
                obs[:, 2] / SUTTON_BARTO.max_velocity_1,
                obs[:, 3] / SUTTON_BARTO.max_velocity_2,
            ],
            axis=1,
        )

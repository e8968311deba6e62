"""Cart-pole swing-up: GRL's ``dynamics/cart_pole`` (``end_stop: 1``) with ``task/cart_pole/swingup``.

## Description
Barto, Sutton and Anderson's (1983) cart-pole, started with the pole hanging down; a horizontal force on
the cart must swing the pole up and balance it with the cart near the centre (GRL c883b9e6
``base/src/environments/cart_pole.cpp``). Internal
state ``[x, theta, x_dot, theta_dot]`` (GRL's order with end stops); theta = 0 is upright, theta = pi hangs
down, kept unwrapped.

    temp        = (F + m_p l w^2 sin(theta)) / (m_c + m_p)
    theta_ddot  = (g sin(theta) - cos(theta) temp) / (l (4/3 - m_p cos^2(theta) / (m_c + m_p)))
    x_ddot      = temp - m_p l theta_ddot cos(theta) / (m_c + m_p)

with l the half pole length. **w = theta (GRL, the default), not theta_dot**: see the deviations below.
One control step is ``control_step`` = 0.05 s of 5 RK4 sub-steps with F held constant.

End stops at |x| = ``end_stop`` = 2.4, applied at every RK4 stage: if x > 2.4 and x_dot > 0, then
dx/dt = 0 and, if x_ddot > 0, also x_ddot = 0 (mirrored for x < -2.4). Position and velocity are never
reset: the cart freezes at the stop while its velocity state stays non-zero.

## Action Space
| Num | Action          | Min | Max |
|-----|-----------------|-----|-----|
| 0   | force on cart N | -15 | 15  |

Applied as given (GRL's task does not clip; policies clip). Discrete learners use {-15, 0, 15}.

## Observation Space
| Num | Observation                                    | Min    | Max   |
|-----|------------------------------------------------|--------|-------|
| 0   | cart position x (m)                            | -2.4   | 2.4   |
| 1   | pole angle a = (theta + pi) mod 2 pi           | 0      | 2 pi  |
| 2   | cart velocity x_dot (m/s)                      | -10    | 10    |
| 3   | pole angular velocity theta_dot (rad/s)        | -5 pi  | 5 pi  |

**Note:** upright is obs angle a = pi. The ranges are GRL's normalisation ranges (``position_range``,
``velocity_range``, ``angular_velocity_range``), not bounds; x can slightly exceed 2.4 at the stops. The
networks see ``features(obs) = [(x + 2.4)/4.8, sin a, cos a, (x_dot + 10)/20, (theta_dot + 5 pi)/(10 pi)]``.

## Rewards
Evaluated on the **next** state (GRL's ``potential(next)``, ``shaping: 0``):

    a' = fmod(|theta'|, 2 pi), minus 2 pi if a' > pi        (angle error in (-pi, pi])
    r  = -2 x'^2 - 0.1 x_dot'^2 - a'^2 - 0.1 theta_dot'^2

(weights ``reward_state_weights`` in the order [x, angle, x_dot, theta_dot]). No action cost
(``reward_action_weights = [0]``; a non-zero w adds -w F^2) and no end-stop penalty (GRL's DDPG config:
``action_penalty: 0``, ``end_stop_penalty: 0``). Within the ranges the minimum is
-2 (2.4)^2 - 0.1 (10)^2 - pi^2 - 0.1 (5 pi)^2 = -56.06; the maximum is 0.

## Starting State
Hanging at rest, ``[0, pi, 0, 0]``, for learning and test episodes (GRL's ``randomization: 0``).

## Episode End
1. Truncation: 200 steps (``steps_per_episode``; GRL's ``timeout: 9.99`` s). Counted by the caller.

No termination: reaching the end stops neither ends the episode nor costs anything.

## Arguments
Every constant comes from the recipe section ``[cartpole]`` (``CartPoleConfig``);
``correct_dynamics = true`` selects Barto's centripetal term:

>>> from lqrrepro.envs import make_task
>>> from lqrrepro.recipe import load_recipe
>>> task = make_task(load_recipe("paper"), "cartpole")
>>> task.observe(task.test_start(1))
array([[0., 0., 0., 0.]])
>>> round(float(task.step(task.test_start(1), np.zeros((1, 1))).reward[0]), 4)
-9.8696

## Version History
- v0: GRL's paper-time code (c883b9e6, 2019-10-21), ``end_stop: 1``, ``shaping: 0``.

## Deviations from the textbook model
- **Centripetal term.** GRL reads ``dtheta = state[3 - 2*end_stop]``, which with end stops is the angle
  theta, not the angular velocity: the term is m_p l theta^2 sin(theta). This is the model the paper's
  numbers came from (GRL's own returns are reproduced only with it). ``cartpole.correct_dynamics = true``
  uses theta_dot, Barto's model.
- End stops as described above (Barto's task fails at |x| > 2.4 instead).
- No action cost in the reward, although the paper prints D = 1/15 as the cost matrix
  (``cartpole.reward_action_weights = [0.0666666666666667]`` adds it).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from lqrrepro.envs.base import StepResult, Task, _check_batch, _frozen, angle_error, wrap_to_two_pi
from lqrrepro.recipe import CartPoleConfig


@dataclass(frozen=True)
class CartPoleTask(Task):
    """Cart-pole swing-up over a batch axis; see the module docstring for the tables."""

    config: CartPoleConfig

    config_class: ClassVar[type] = CartPoleConfig

    name: ClassVar[str] = "cartpole"
    gym_id: ClassVar[str] = "lqrrepro/CartPoleSwingup-v0"
    state_dim: ClassVar[int] = 4
    obs_dim: ClassVar[int] = 4
    action_dim: ClassVar[int] = 1
    feature_dim: ClassVar[int] = 5
    title: ClassVar[str] = "cart-pole swing-up"
    angle_indices: ClassVar[tuple[int, ...]] = (1,)
    angle_interval: ClassVar[tuple[float, float]] = (0.0, 2 * np.pi)

    @property
    def goal_obs(self) -> np.ndarray:
        """(4,) cart centred, pole upright (obs angle pi), at rest."""
        return _frozen([0.0, np.pi, 0.0, 0.0])

    def state_derivative(self, state: np.ndarray, action: np.ndarray) -> np.ndarray:
        """(S, 4) d[x, theta, x_dot, theta_dot]/dt with the end stops, force ``action`` (S, 1) as given."""
        c = self.config
        x, theta, x_dot, theta_dot = state[:, 0], state[:, 1], state[:, 2], state[:, 3]
        force = action[:, 0]
        total_mass = c.cart_mass + c.pole_mass
        pole_mass_length = c.pole_mass * c.half_length
        # GRL's bug: the centripetal term squares theta instead of theta_dot (cart_pole.cpp reads
        # ``dtheta = state[3-2*end_stop_]``, the angle when end stops are on; docs/fidelity.md).
        omega = theta_dot if c.correct_dynamics else theta
        sin_theta, cos_theta = np.sin(theta), np.cos(theta)
        temp = (force + pole_mass_length * omega * omega * sin_theta) / total_mass
        theta_ddot = (c.gravity * sin_theta - cos_theta * temp) / (
            c.half_length * (4.0 / 3.0 - c.pole_mass * cos_theta * cos_theta / total_mass)
        )
        x_ddot = temp - pole_mass_length * theta_ddot * cos_theta / total_mass

        # End stops: stop outward motion beyond |x| = end_stop; position and velocity are not reset.
        beyond_high = (x > c.end_stop) & (x_dot > 0.0)
        beyond_low = (x < -c.end_stop) & (x_dot < 0.0)
        stopped = beyond_high | beyond_low
        dx_dt = np.where(stopped, 0.0, x_dot)
        pushing_out = (beyond_high & (x_ddot > 0.0)) | (beyond_low & (x_ddot < 0.0))
        x_ddot = np.where(pushing_out, 0.0, x_ddot)
        return np.stack([dx_dt, theta_dot, x_ddot, theta_ddot], axis=1)

    def reward(self, next_state: np.ndarray, action: np.ndarray) -> np.ndarray:
        """(S,) GRL's swing-up reward on the next state; action cost ``reward_action_weights`` (GRL: 0)."""
        w_x, w_angle, w_x_dot, w_theta_dot = self.config.reward_state_weights
        (w_force,) = self.config.reward_action_weights
        error = angle_error(next_state[:, 1])
        return (
            -w_x * next_state[:, 0] ** 2
            - w_x_dot * next_state[:, 2] ** 2
            - w_angle * error**2
            - w_theta_dot * next_state[:, 3] ** 2
            - w_force * action[:, 0] ** 2
        )

    def step(self, state: np.ndarray, action: np.ndarray) -> StepResult:
        """Integrate one control step with the force as given, score the next state."""
        state = _check_batch("state", state, self.state_dim)
        action = _check_batch("action", action, self.action_dim)
        next_state = self.integrate(state, action)
        reward = self.reward(next_state, action)
        return StepResult(next_state, reward, np.zeros(state.shape[0], dtype=bool))

    def learning_start(self, rngs: Sequence[np.random.Generator]) -> np.ndarray:
        """(S, 4) hanging at rest; deterministic, the generators are not drawn from."""
        return self.test_start(len(rngs))

    def test_start(self, S: int) -> np.ndarray:
        """(S, 4) hanging at rest, ``[0, pi, 0, 0]``."""
        return np.tile([0.0, np.pi, 0.0, 0.0], (S, 1))

    def observe(self, state: np.ndarray) -> np.ndarray:
        """(S, 4) ``[x, (theta + pi) mod 2 pi, x_dot, theta_dot]``."""
        obs = np.array(state, dtype=np.float64)
        obs[:, 1] = wrap_to_two_pi(state[:, 1] + np.pi)
        return obs

    def state_from_obs(self, obs: np.ndarray) -> np.ndarray:
        """(S, 4) ``[x, a - pi, x_dot, theta_dot]``."""
        state = np.array(obs, dtype=np.float64)
        state[:, 1] = obs[:, 1] - np.pi
        return state

    def features(self, obs: np.ndarray) -> np.ndarray:
        """(S, 5) ``[(x + X)/(2X), sin a, cos a, (x_dot + V)/(2V), (theta_dot + W)/(2W)]`` (recipe ranges)."""
        c = self.config
        x_range, v_range, w_range = c.position_range, c.velocity_range, c.angular_velocity_range
        a = obs[:, 1]
        return np.stack(
            [
                (obs[:, 0] + x_range) / (2.0 * x_range),
                np.sin(a),
                np.cos(a),
                (obs[:, 2] + v_range) / (2.0 * v_range),
                (obs[:, 3] + w_range) / (2.0 * w_range),
            ],
            axis=1,
        )

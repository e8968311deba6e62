"""Gymnasium wrappers over the same task functions (``lqrrepro.envs``), one seed per environment.

Every registered task gets an id (``Task.gym_id``) on import, via :func:`register_envs`; the paper's:

| id                              | task       | steps per episode |
|---------------------------------|------------|-------------------|
| ``lqrrepro/PendulumSwingup-v0`` | pendulum   | 100               |
| ``lqrrepro/CartPoleSwingup-v0`` | cart-pole  | 200               |
| ``lqrrepro/Flyer2D-v0``         | 2-D flyer  | 400               |

and a plug-in's its own (``lqrrepro/Acrobot-v0`` for examples/acrobot). Each environment is built from the
task's ``default_recipe`` (the paper recipe for the paper's tasks) unless a ``recipe`` is passed
(``gymnasium.make("lqrrepro/Flyer2D-v0", recipe=load_recipe("paper", ["flyer.obstacle=false"]))``); the
registration's ``max_episode_steps`` is that recipe's ``steps_per_episode``. The dynamics, rewards and
starts are those of the task modules; see their docstrings for the tables.

- Observation: the GRL observation, ``Box(float64)`` over ``Task.observation_bounds``: angles bounded by
  their wrapping range, a dimension the dynamics clip by its clip (the acrobot's velocities), the others
  unbounded (the paper tasks' ranges are GRL's normalisation ranges, not limits: nothing clips them).
- Action: ``Box(float64)`` over the task's action range, applied as the task applies it (the pendulum clips).
- ``reset(seed=...)`` seeds ``self.np_random`` (``np.random.default_rng``-equivalent PCG64) and draws the
  learning start from it; ``reset(options={"test": True})`` starts at the deterministic test start.
- ``terminated`` is False by default: no task has an absorbing state. ``truncated`` is True at
  ``steps_per_episode`` and when the flyer leaves the area; Gymnasium's *truncation* is exactly GRL's
  non-absorbing end (bootstrap from the last observation). ``info["left_area"]`` tells the two apart.
  With ``flyer.exit_absorbing = true`` leaving the area is ``terminated`` (absorbing) instead.
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces

from lqrrepro.envs import make_task
from lqrrepro.envs.base import Task
from lqrrepro.envs.registry import task_classes
from lqrrepro.recipe import Recipe, load_recipe

ENV_IDS: dict[str, str] = {cls.gym_id: name for name, cls in task_classes().items()}
"Gymnasium id -> task name, for every registered task"


class TaskEnv(gymnasium.Env[np.ndarray, np.ndarray]):
    """One seed of a task as a Gymnasium environment; truncation at the task's ``steps_per_episode``."""

    metadata: dict[str, Any] = {"render_modes": []}
    task_name: str = ""

    def __init__(self, recipe: Recipe | None = None, task_name: str | None = None) -> None:
        name = task_name or self.task_name
        if recipe is None:
            recipe = load_recipe(task_classes()[name].default_recipe)
        self.task: Task = make_task(recipe, name)
        low, high = self.task.observation_bounds
        self.observation_space = spaces.Box(low, high, dtype=np.float64)
        self.action_space = spaces.Box(
            np.array(self.task.action_low), np.array(self.task.action_high), dtype=np.float64
        )
        self._state: np.ndarray | None = None  # (1, ns)
        self._steps = 0

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode: a learning start from ``self.np_random``, or the test start."""
        super().reset(seed=seed)
        test = bool((options or {}).get("test", False))
        self._state = self.task.test_start(1) if test else self.task.learning_start([self.np_random])
        self._steps = 0
        return self.task.observe(self._state)[0], {"test": test}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """One control step of the task; see the module docstring for terminated/truncated."""
        if self._state is None:
            raise RuntimeError(f"{type(self).__name__}.step called before reset")
        action = np.asarray(action, dtype=np.float64).reshape(1, self.task.action_dim)
        result = self.task.step(self._state, action)
        self._state = result.next_state
        self._steps += 1
        left_area = bool(result.terminated[0])
        terminated = left_area and self.task.exit_absorbing
        truncated = not terminated and (left_area or self._steps >= self.task.steps_per_episode)
        info = {"left_area": left_area, "steps": self._steps}
        return self.task.observe(self._state)[0], float(result.reward[0]), terminated, truncated, info


class PendulumSwingupEnv(TaskEnv):
    """Pendulum swing-up (``lqrrepro.envs.pendulum``) as a Gymnasium environment.

    >>> env = PendulumSwingupEnv()
    >>> env.reset(seed=123)[0]
    array([0., 0.])
    """

    task_name = "pendulum"


class CartPoleSwingupEnv(TaskEnv):
    """Cart-pole swing-up (``lqrrepro.envs.cartpole``) as a Gymnasium environment.

    >>> env = CartPoleSwingupEnv()
    >>> env.reset(seed=123)[0]
    array([0., 0., 0., 0.])
    """

    task_name = "cartpole"


class Flyer2DEnv(TaskEnv):
    """2-D flyer with obstacle (``lqrrepro.envs.flyer``) as a Gymnasium environment.

    >>> env = Flyer2DEnv()
    >>> env.reset(options={"test": True})[0]
    array([-0.4, -0.4,  0. ,  0. ,  0. ,  0. ])
    """

    task_name = "flyer"


def register_envs() -> None:
    """Register every task's id with Gymnasium (idempotent), truncating at its default recipe's episode
    length (``TaskEnv`` truncates there too; the registration declares it)."""
    for env_id, name in ENV_IDS.items():
        if env_id not in gymnasium.registry:
            cls = task_classes()[name]
            steps = load_recipe(cls.default_recipe).task(name).steps_per_episode
            gymnasium.register(
                id=env_id,
                entry_point=f"{__name__}:TaskEnv",
                kwargs={"task_name": name},
                max_episode_steps=steps,
            )


register_envs()

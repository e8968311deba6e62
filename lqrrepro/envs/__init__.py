"""The three tasks of the paper, as GRL's paper-time code ran them: pendulum, cart-pole, 2-D flyer.

``make_task(recipe, "flyer")`` returns a frozen :class:`Task` over numpy with a leading batch axis;
``lqrrepro.envs.gym`` wraps the same functions as Gymnasium environments.
"""

from __future__ import annotations

from lqrrepro.envs.base import StepResult, Task, UnknownTask, rk4
from lqrrepro.envs.cartpole import CartPoleTask
from lqrrepro.envs.flyer import FlyerTask
from lqrrepro.envs.pendulum import PendulumTask
from lqrrepro.recipe import Recipe

TASKS = ("pendulum", "cartpole", "flyer")

_TASK_CLASSES: dict[str, type[Task]] = {
    "pendulum": PendulumTask,
    "cartpole": CartPoleTask,
    "flyer": FlyerTask,
}


def make_task(recipe: Recipe, env: str) -> Task:
    """The task ``env`` (one of :data:`TASKS`) built from its recipe section.

    Raises
    ------
    UnknownTask
        ``env`` is not one of ``pendulum, cartpole, flyer``.
    """
    task_class = _TASK_CLASSES.get(env)
    if task_class is None:
        raise UnknownTask(f"unknown environment {env!r}; known: {', '.join(TASKS)}")
    return task_class(getattr(recipe, env))


__all__ = [
    "TASKS",
    "CartPoleTask",
    "FlyerTask",
    "PendulumTask",
    "StepResult",
    "Task",
    "UnknownTask",
    "make_task",
    "rk4",
]

"""The three tasks of the paper, as GRL's paper-time code ran them: pendulum, cart-pole, 2-D flyer.

``make_task(recipe, "flyer")`` returns a frozen :class:`Task` over numpy with a leading batch axis;
``lqrrepro.envs.gym`` wraps the same functions as Gymnasium environments.
"""

from __future__ import annotations

from lqrrepro.envs.base import StepResult, Task, UnknownTask, rk4
from lqrrepro.envs.cartpole import CartPoleTask
from lqrrepro.envs.flyer import FlyerTask
from lqrrepro.envs.pendulum import PendulumTask
from lqrrepro.recipe import TASK_NAMES, Recipe

TASK_CLASSES: dict[str, type[Task]] = {cls.name: cls for cls in (PendulumTask, CartPoleTask, FlyerTask)}
"the tasks by name, in the order of the paper's Table 1 columns (the recipe's sections name them too)"
assert tuple(TASK_CLASSES) == TASK_NAMES, "a task class for every recipe task section, same order"

TASKS = TASK_NAMES


def make_task(recipe: Recipe, env: str) -> Task:
    """The task ``env`` (one of :data:`TASKS`) built from its recipe section.

    Raises
    ------
    UnknownTask
        ``env`` is not one of ``pendulum, cartpole, flyer``.
    """
    task_class = TASK_CLASSES.get(env)
    if task_class is None:
        raise UnknownTask(f"unknown environment {env!r}; known: {', '.join(TASKS)}")
    return task_class(getattr(recipe, env))


__all__ = [
    "TASKS",
    "TASK_CLASSES",
    "CartPoleTask",
    "FlyerTask",
    "PendulumTask",
    "StepResult",
    "Task",
    "UnknownTask",
    "make_task",
    "rk4",
]

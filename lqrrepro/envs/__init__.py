"""The tasks: the paper's three (pendulum, cart-pole, 2-D flyer, as GRL's paper-time code ran them) and
any other a package registers under the entry-point group ``lqrrepro.tasks`` (``envs.registry``).

``make_task(recipe, "flyer")`` returns a frozen :class:`Task` over numpy with a leading batch axis;
``lqrrepro.envs.gym`` wraps the same functions as Gymnasium environments.
"""

from __future__ import annotations

from lqrrepro.envs.base import StepResult, Task, UnknownTask, rk4
from lqrrepro.envs.cartpole import CartPoleTask
from lqrrepro.envs.flyer import FlyerTask
from lqrrepro.envs.pendulum import PendulumTask
from lqrrepro.envs.registry import TaskPluginError, check_task, require_env, task_classes, task_names
from lqrrepro.recipe import PAPER_TASKS, Recipe

TASKS = PAPER_TASKS
"the paper's three tasks (:func:`task_names` lists every registered one)"


def make_task(recipe: Recipe, env: str) -> Task:
    """The task ``env`` (a registered one) built from its recipe section, its shapes checked once.

    Raises
    ------
    UnknownTask
        the recipe has no section for ``env`` (no task of that name is registered, or the recipe lacks it).
    TaskPluginError
        the task's methods return arrays of the wrong shapes (``registry.check_task``).
    """
    require_env(recipe, env)
    task_class, config = task_classes()[env], recipe.task(env)
    check_task(task_class, config)
    return task_class(config)


__all__ = [
    "TASKS",
    "CartPoleTask",
    "FlyerTask",
    "PendulumTask",
    "StepResult",
    "Task",
    "TaskPluginError",
    "UnknownTask",
    "make_task",
    "rk4",
    "task_classes",
    "task_names",
]

"""The task registry: every task is a plug-in, found through the entry-point group ``lqrrepro.tasks``.

An entry point maps a task name to ``module:Class``, a :class:`~lqrrepro.envs.base.Task` subclass whose
``config_class`` is its recipe section. lqrrepro's own ``pyproject.toml`` registers the paper's three
tasks this way; a package that registers another (``examples/acrobot``) adds it to every command.
docs/tasks.md walks through writing one.

What the loader checks, each failure a :class:`TaskPluginError` of one line that names the plug-in:
the entry point imports; it names a concrete ``Task`` subclass (no abstract method left) whose ``name`` is
the entry point's; its class attributes are set; its ``config_class`` is a dataclass with the fields every
task section has (:data:`SECTION_FIELDS`); no two plug-ins claim one name and none claims a name the
recipe uses for a shared section. :func:`check_task` then steps a built task once and checks the shapes
of what it returns (the recipe section's sizes against the class's, too).
"""

from __future__ import annotations

import dataclasses
import functools
import inspect
import typing
from importlib.metadata import EntryPoint, entry_points

import numpy as np

from lqrrepro.envs.base import Task, UnknownTask
from lqrrepro.errors import LqrreproError
from lqrrepro.recipe import PAPER_TASKS, RESERVED_SECTIONS, CaptureConfig, LqrConfig, ProtocolConfig, Recipe

ENTRY_POINT_GROUP = "lqrrepro.tasks"
"the entry-point group lqrrepro reads its tasks from (name -> ``module:Class``)"

CLASS_ATTRIBUTES: dict[str, type] = {
    "name": str,
    "title": str,
    "state_dim": int,
    "obs_dim": int,
    "action_dim": int,
    "feature_dim": int,
    "angle_indices": tuple,
    "angle_interval": tuple,
    "default_recipe": str,
    "gym_id": str,
}
"the class attributes a task sets, and their types"

SECTION_FIELDS: dict[str, object] = {
    "control_step": float,
    "integration_steps": int,
    "steps_per_episode": int,
    "action_max": tuple[float, ...],
    "lqr": LqrConfig,
    "capture": CaptureConfig,
    "protocol": ProtocolConfig,
}
"the fields every task's config dataclass has (what lqrrepro itself reads from a task section)"

PROBE_SEEDS = 2
"the batch :func:`check_task` steps (two, so a task that drops the seed axis is caught)"


class TaskPluginError(LqrreproError):
    """A registered task that cannot be used: its entry point, class, config or shapes are wrong."""


def _origin(ep: EntryPoint) -> str:
    dist = getattr(ep, "dist", None)
    where = f" from {dist.name}" if dist is not None else ""
    return f"task plug-in {ep.name!r} ({ep.value}{where})"


def _check_config_class(origin: str, cls: type[Task]) -> None:
    config_class = getattr(cls, "config_class", None)
    if not (isinstance(config_class, type) and dataclasses.is_dataclass(config_class)):
        raise TaskPluginError(f"{origin}: config_class must be a dataclass (its recipe section)")
    hints = typing.get_type_hints(config_class)
    for field, expected in SECTION_FIELDS.items():
        if hints.get(field) != expected:
            found = "missing" if field not in hints else f"of type {hints[field]}"
            raise TaskPluginError(
                f"{origin}: {config_class.__name__}.{field} must be a field of type {expected} (every task "
                f"section has it), found {found}"
            )


def load_entry_point(ep: EntryPoint) -> type[Task]:
    """The task class of one entry point, checked (see the module docstring)."""
    origin = _origin(ep)
    try:
        cls = ep.load()
    except Exception as e:  # noqa: BLE001 - any failure to import a plug-in is that plug-in's one-line error
        raise TaskPluginError(f"{origin}: does not import: {type(e).__name__}: {e}") from None
    if not (inspect.isclass(cls) and issubclass(cls, Task)):
        raise TaskPluginError(f"{origin}: {cls!r} is not a subclass of lqrrepro.envs.base.Task")
    if inspect.isabstract(cls):
        missing = ", ".join(sorted(cls.__abstractmethods__))
        raise TaskPluginError(f"{origin}: {cls.__name__} does not implement {missing}")
    for attribute, kind in CLASS_ATTRIBUTES.items():
        value = getattr(cls, attribute, None)
        if not isinstance(value, kind) or isinstance(value, bool):
            raise TaskPluginError(
                f"{origin}: {cls.__name__}.{attribute} must be a {kind.__name__} class attribute"
            )
    if cls.name != ep.name:
        raise TaskPluginError(
            f"{origin}: the class's name is {cls.name!r}; the entry point's name must match"
        )
    if not all(isinstance(i, int) and 0 <= i < cls.obs_dim for i in cls.angle_indices):
        raise TaskPluginError(f"{origin}: angle_indices must be obs indices in [0, {cls.obs_dim})")
    _check_config_class(origin, cls)
    return cls


def env_order(name: str) -> tuple[int, str]:
    """Sort key of a task name: the paper's tasks first, in Table 1's column order; any other after them, by
    name."""
    return (PAPER_TASKS.index(name), "") if name in PAPER_TASKS else (len(PAPER_TASKS), name)


@functools.cache
def task_classes() -> dict[str, type[Task]]:
    """Every registered task by name: the paper's three in Table 1's order, then the others by name.

    Raises
    ------
    TaskPluginError
        a plug-in is broken (module docstring), two claim one name, or none is registered at all.
    """
    by_name: dict[str, EntryPoint] = {}
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        if ep.name in RESERVED_SECTIONS:
            raise TaskPluginError(
                f"{_origin(ep)}: {ep.name!r} is a shared recipe section; a task needs another name"
            )
        other = by_name.get(ep.name)
        if other is not None and other.value != ep.value:
            raise TaskPluginError(
                f"{_origin(ep)}: the name {ep.name!r} is already registered by {_origin(other)}"
            )
        by_name[ep.name] = ep
    if not by_name:
        raise TaskPluginError(
            f"no task is registered under the entry-point group {ENTRY_POINT_GROUP!r}: is lqrrepro installed "
            "(pip install -e .)?"
        )
    return {name: load_entry_point(by_name[name]) for name in sorted(by_name, key=env_order)}


def task_names() -> tuple[str, ...]:
    """The registered tasks' names, in :func:`task_classes`' order."""
    return tuple(task_classes())


def order_envs(envs: typing.Iterable[str]) -> tuple[str, ...]:
    """``envs`` without repeats in the tasks' order (the paper's first; unregistered names last)."""
    return tuple(sorted(dict.fromkeys(envs), key=env_order))


def _expect(task: Task, what: str, array: object, shape: tuple[int, ...]) -> None:
    found = np.shape(array)
    if found != shape:
        raise TaskPluginError(f"task {task.name!r}: {what} must have shape {shape}, found {found}")


def check_task(cls: type[Task], config: object) -> None:
    """Build ``cls(config)`` and check the shapes of what it returns on a batch of :data:`PROBE_SEEDS`.

    The recipe section's per-dimension lists (action range, Q, R, capture box) must match the class's
    sizes; one step from the test start must return a (S, ns) state, (S,) rewards and (S,) booleans;
    observe, state_from_obs and features must keep the seed axis. Pure: nothing is stored or drawn from a
    shared generator. Checked once per (class, section) where the section is hashable.

    Raises
    ------
    TaskPluginError
        a shape is wrong, or a method raised (its one line names the method).
    """
    try:
        hash(config)
    except TypeError:
        _probe(cls, config)
    else:
        _probe_once(cls, config)


@functools.cache
def _probe_once(cls: type[Task], config: object) -> None:
    _probe(cls, config)


def _probe(cls: type[Task], config: object) -> None:
    what = "its constructor"
    try:
        task = cls(config)  # type: ignore[arg-type]
        S, n, m, ns = PROBE_SEEDS, cls.obs_dim, cls.action_dim, cls.state_dim
        what = "the section's sizes"
        _expect(task, f"{cls.name}.action_max", task.action_high, (m,))
        _expect(task, f"{cls.name}.lqr.Q", task.lqr_Q, (n, n))
        _expect(task, f"{cls.name}.lqr.R", task.lqr_R, (m, m))
        _expect(task, f"{cls.name}.capture.half_width", task.capture_half_width, (n,))
        what = "goal_obs"
        _expect(task, "goal_obs", task.goal_obs, (n,))
        what = "goal_action"
        _expect(task, "goal_action", task.goal_action, (m,))
        what = "test_start"
        start = task.test_start(S)
        _expect(task, f"test_start({S})", start, (S, ns))
        what = "learning_start"
        rngs = [np.random.default_rng(seed) for seed in range(S)]
        _expect(task, "learning_start", task.learning_start(rngs), (S, ns))
        what = "step"
        result = task.step(start, np.zeros((S, m)))
        if not (isinstance(result, tuple) and len(result) == 3):
            raise TaskPluginError(
                f"task {cls.name!r}: step must return a StepResult (next_state, reward, terminated)"
            )
        next_state, reward, terminated = result
        _expect(task, "step(...).next_state", next_state, (S, ns))
        _expect(task, "step(...).reward", reward, (S,))
        _expect(task, "step(...).terminated", terminated, (S,))
        if np.asarray(terminated).dtype != np.bool_:
            raise TaskPluginError(f"task {cls.name!r}: step(...).terminated must be a bool array")
        what = "observe"
        obs = task.observe(next_state)
        _expect(task, "observe(state)", obs, (S, n))
        what = "state_from_obs"
        _expect(task, "state_from_obs(obs)", task.state_from_obs(obs), (S, ns))
        what = "features"
        _expect(task, "features(obs)", task.features(obs), (S, cls.feature_dim))
        what = "observation_bounds"
        _expect(task, "observation_bounds", np.stack(task.observation_bounds), (2, n))
    except TaskPluginError:
        raise
    except Exception as e:  # noqa: BLE001 - a plug-in's failure on the probe is its one-line error
        raise TaskPluginError(f"task {cls.name!r}: {what} raised {type(e).__name__}: {e}") from None


def require_env(recipe: Recipe, env: str) -> None:
    """Raise :class:`UnknownTask` unless ``recipe`` has a section for task ``env``.

    The message lists the recipe's tasks and, for a registered task the recipe lacks, the recipe that has
    its section (``Task.default_recipe``).
    """
    if env in recipe.tasks:
        return
    cls = task_classes().get(env)
    hint = f" (a registered task without a section here: pass --recipe {cls.default_recipe})" if cls else ""
    raise UnknownTask(f"unknown environment {env!r}; valid: {', '.join(recipe.tasks)}{hint}")

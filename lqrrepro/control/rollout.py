"""Fixed-controller episodes: the zero action or the known-model LQR, from a task's start.

Pure functions; an episode is :func:`lqrrepro.envs.episode.run_episode` (the runner the learner's test
episodes use too) with the controller as the policy.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

from lqrrepro.control.lqr import LqrController, known_model_lqr, lqr_action
from lqrrepro.errors import LqrreproError
from lqrrepro.recipe import Recipe

if TYPE_CHECKING:
    from lqrrepro.envs.episode import Episode, Policy

CONTROLLERS = ("zero", "lqr")


class Rollout(NamedTuple):
    """A single test episode of a named controller."""

    env: str
    controller: str
    return_: float
    steps: int
    lqr: LqrController | None
    "the known-model LQR (controller 'lqr'), else None"
    episode: Episode


def zero_policy(task: Any) -> Policy:
    """The do-nothing policy: action 0 (for the flyer, thrust 0.5 N per side)."""
    m = task.action_dim
    return lambda obs: np.zeros((np.shape(obs)[0], m))


def lqr_policy(task: Any, lqr: LqrController) -> Policy:
    """GRL's state-feedback policy: ``clip(u_ff + K (goal_obs - obs))``, no angle wrapping."""
    return lambda obs: lqr_action(lqr.K, lqr.u_ff, task.goal_obs, obs, task.action_low, task.action_high)


def run_test_episode(recipe: Recipe, env: str, controller: str) -> Rollout:
    """One test episode of ``controller`` ('zero' or 'lqr') on task ``env``, from its test start.

    Raises
    ------
    LqrreproError
        For an unknown environment or controller.
    """
    from lqrrepro.envs import make_task  # the envs import the recipe; keep control importable alone
    from lqrrepro.envs.episode import run_episode
    from lqrrepro.envs.registry import require_env

    require_env(recipe, env)
    if controller not in CONTROLLERS:
        raise LqrreproError(f"unknown controller {controller!r}; valid: {', '.join(CONTROLLERS)}")

    task = make_task(recipe, env)
    lqr = known_model_lqr(task) if controller == "lqr" else None
    policy = lqr_policy(task, lqr) if lqr is not None else zero_policy(task)
    episode = run_episode(task, policy, task.test_start(1))
    return Rollout(
        env=env,
        controller=controller,
        return_=float(episode.return_[0]),
        steps=int(episode.steps[0]),
        lqr=lqr,
        episode=episode,
    )

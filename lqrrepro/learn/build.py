"""A variant's row -> the algorithm and loop hooks the cohort loop runs (the only place both meet).

Plain DQN and DDPG come from :mod:`lqrrepro.learn.dqn` / :mod:`lqrrepro.learn.ddpg` with no embedding
(:class:`~lqrrepro.learn.algorithm.NoEmbedding`); an embedded row adds its candidate sets and hooks from
:mod:`lqrrepro.learn.embed`. The loop itself imports neither.
"""

from __future__ import annotations

from lqrrepro.envs import Task
from lqrrepro.learn import ddpg, dqn
from lqrrepro.learn.algorithm import Algorithm, LoopHooks, NoEmbedding
from lqrrepro.learn.variants import Variant
from lqrrepro.recipe import Recipe


def make_algorithm(recipe: Recipe, variant: Variant, task: Task, device: str) -> Algorithm:
    """Plain DQN or DDPG (the variant's algorithm, without its embedding) with the recipe's settings."""
    if variant.algorithm == "dqn":
        return dqn.Dqn(recipe, task, device=device)
    return ddpg.Ddpg(recipe, task, device=device)


def build_algorithm(recipe: Recipe, variant: Variant, task: Task, device: str) -> tuple[Algorithm, LoopHooks]:
    """The variant's algorithm and its loop hooks (:class:`NoEmbedding` for plain DQN and DDPG)."""
    if variant.embedding == "none":
        return make_algorithm(recipe, variant, task, device), NoEmbedding()
    from lqrrepro.learn.embed import embed_algorithm  # control/ (scipy) loads only for an embedding

    return embed_algorithm(recipe, variant, task, device)

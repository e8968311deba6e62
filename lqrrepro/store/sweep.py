"""From a recipe and a selection to the runs to queue, with a rough compute estimate.

No SQL here: :func:`expand` builds :class:`RunSpec` rows that :meth:`Store.queue` inserts.
"""

from __future__ import annotations

import json
import re
from collections.abc import Sequence
from dataclasses import dataclass

from lqrrepro.errors import LqrreproError
from lqrrepro.recipe import TASK_NAMES, Recipe
from lqrrepro.store.errors import UnknownSelection
from lqrrepro.store.store import RunFilter, RunSpec

UPDATES_PER_CORE_SECOND = 250.0
"""minibatch updates per second of one CPU core for a lone seed of the paper's (400, 300) networks,
rounded from a measurement on a busy 2-core machine (DQN 210, DDPG 170 per s; in cohorts of 4 seeds
780 and 430 per seed and s). For ``queue --dry-run`` estimates only: cohorts run several times faster."""


@dataclass(frozen=True)
class Selection:
    variants: tuple[str, ...]
    envs: tuple[str, ...]
    seeds: tuple[int, ...]


@dataclass(frozen=True)
class GroupEstimate:
    variant: str
    env: str
    seeds: tuple[int, ...]
    learning_steps: int
    "upper bound per run (episodes end at their timeout)"
    updates: int
    "minibatch updates per run"


@dataclass(frozen=True)
class Estimate:
    groups: tuple[GroupEstimate, ...]

    @property
    def runs(self) -> int:
        return sum(len(g.seeds) for g in self.groups)

    @property
    def learning_steps(self) -> int:
        return sum(g.learning_steps * len(g.seeds) for g in self.groups)

    @property
    def updates(self) -> int:
        return sum(g.updates * len(g.seeds) for g in self.groups)

    @property
    def core_hours(self) -> float:
        return self.updates / UPDATES_PER_CORE_SECOND / 3600.0


def parse_seeds(text: str) -> tuple[int, ...]:
    """``"0-19"``, ``"3"``, ``"0,2,5-7"`` -> sorted unique seeds."""
    seeds: set[int] = set()
    for part in text.split(","):
        part = part.strip()
        m = re.fullmatch(r"(\d+)(?:\s*-\s*(\d+))?", part)
        if not m:
            raise UnknownSelection(f"bad --seeds {text!r}: expected seeds like 0-19 or 0,3,5-7")
        lo = int(m.group(1))
        hi = int(m.group(2)) if m.group(2) is not None else lo
        if hi < lo:
            raise UnknownSelection(f"bad --seeds {text!r}: range {part} is empty")
        seeds.update(range(lo, hi + 1))
    return tuple(sorted(seeds))


def format_seeds(seeds: Sequence[int]) -> str:
    """(0, 1, 2, 5) -> "0-2,5"."""
    out: list[str] = []
    ss = sorted(seeds)
    i = 0
    while i < len(ss):
        j = i
        while j + 1 < len(ss) and ss[j + 1] == ss[j] + 1:
            j += 1
        out.append(str(ss[i]) if i == j else f"{ss[i]}-{ss[j]}")
        i = j + 1
    return ",".join(out)


def canonical_variants(recipe: Recipe | None, names: Sequence[str]) -> tuple[str, ...]:
    """Variant names for ``names`` (case-insensitive), of ``recipe``'s sweep or else of every known variant;
    an unknown one is an error listing the valid."""
    valid = tuple(recipe.sweep.variants) if recipe is not None else known_variants()
    known = {v.lower(): v for v in valid}
    out = []
    for name in names:
        v = known.get(name.strip().lower())
        if v is None:
            where = f"recipe {recipe.name} has" if recipe is not None else "there is"
            raise UnknownSelection(f"{where} no variant {name!r}; known: {', '.join(known.values())}")
        out.append(v)
    return tuple(dict.fromkeys(out))


def canonical_envs(recipe: Recipe | None, names: Sequence[str]) -> tuple[str, ...]:
    valid = recipe.sweep.envs if recipe is not None else TASK_NAMES
    out = []
    for name in names:
        e = name.strip().lower()
        if e not in valid:
            where = f"recipe {recipe.name} has" if recipe is not None else "there is"
            raise UnknownSelection(f"{where} no task {name!r}; known: {', '.join(valid)}")
        out.append(e)
    return tuple(dict.fromkeys(out))


def select(
    recipe: Recipe, variants: Sequence[str] = (), envs: Sequence[str] = (), seeds: str | None = None
) -> Selection:
    """The runs of ``recipe``'s sweep narrowed by the given filters (empty: the whole dimension)."""
    return Selection(
        variants=canonical_variants(recipe, variants) if variants else tuple(recipe.sweep.variants),
        envs=canonical_envs(recipe, envs) if envs else tuple(recipe.sweep.envs),
        seeds=parse_seeds(seeds) if seeds else tuple(range(recipe.sweep.seeds)),
    )


def known_variants() -> tuple[str, ...]:
    """Every variant name lqrrepro knows: the paper recipe's sweep and the learner's registry."""
    names: list[str] = []
    try:
        from lqrrepro.recipe import load_recipe

        names.extend(load_recipe("paper").sweep.variants)
    except LqrreproError:
        pass
    try:
        from lqrrepro.learn.variants import VARIANTS

        names.extend(VARIANTS)
    except ImportError:
        pass
    return tuple(dict.fromkeys(names))


def run_filter(
    recipe_name: str | None, variants: Sequence[str], envs: Sequence[str], seeds: str | None
) -> RunFilter:
    """A :class:`RunFilter` from CLI filters; variant and task names are checked against the known ones."""
    return RunFilter(
        recipe_name=recipe_name,
        variants=canonical_variants(None, variants) if variants else (),
        envs=canonical_envs(None, envs) if envs else (),
        seeds=parse_seeds(seeds) if seeds else (),
    )


def expand(recipe: Recipe, selection: Selection) -> list[RunSpec]:
    """One :class:`RunSpec` per (variant, env, seed) of the selection."""
    content = json.dumps(recipe.to_dict(), sort_keys=True, separators=(",", ":"))
    specs = []
    for variant in selection.variants:
        for env in selection.envs:
            cohort = recipe.cohort_key(variant, env)
            for seed in selection.seeds:
                specs.append(
                    RunSpec(
                        run_key=recipe.run_key(variant, env, seed),
                        cohort_key=cohort,
                        recipe_name=recipe.name,
                        recipe_content=content,
                        variant=variant,
                        env=env,
                        seed=seed,
                        max_attempts=recipe.sweep.max_attempts,
                    )
                )
    return specs


def estimate(recipe: Recipe, selection: Selection) -> Estimate:
    """Learning steps and minibatch updates of the selection (an upper bound: no early episode ends)."""
    groups = []
    for variant in selection.variants:
        for env in selection.envs:
            task = recipe.task(env)
            p = task.protocol
            steps = p.learning_steps or p.learning_episodes * task.steps_per_episode
            groups.append(
                GroupEstimate(variant, env, selection.seeds, steps, steps * recipe.replay.updates_per_step)
            )
    return Estimate(tuple(groups))

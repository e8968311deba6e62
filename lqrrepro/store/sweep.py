"""From a recipe and a selection to the runs to queue, with a rough compute estimate.

No SQL here: :func:`expand` builds :class:`RunSpec` rows that :meth:`Store.queue` inserts.
"""

from __future__ import annotations

import json
import re
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from lqrrepro.errors import LqrreproError
from lqrrepro.recipe import TASK_NAMES, Recipe, run_length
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


# ------------------------------------------------------------------------------------------------
# Sensitivity grids: ``queue --grid KEY=V1,V2`` (repeatable; the cartesian product of the axes)
# ------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class GridAxis:
    """One ``--grid`` option: a key (or ``:``-joined keys varied together) and its values."""

    keys: tuple[str, ...]
    values: tuple[tuple[Any, ...], ...]
    "one tuple per value, an entry per key"

    @property
    def name(self) -> str:
        return ":".join(self.keys)


GridPoint = dict[str, Any]
"{dotted recipe key: value}: one recipe variation of a grid"

_NOT_GRIDDABLE = ("name", "sweep")


def _split_outside_brackets(text: str, sep: str) -> list[str]:
    """``"[1,2],3"`` split on ``,`` -> ``["[1,2]", "3"]``: separators inside [] or quotes do not count."""
    parts, depth, quote, cur = [], 0, "", []
    for ch in text:
        if quote:
            quote = "" if ch == quote else quote
        elif ch in "\"'":
            quote = ch
        elif ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
        elif ch == sep and depth == 0:
            parts.append("".join(cur))
            cur = []
            continue
        cur.append(ch)
    parts.append("".join(cur))
    return [p.strip() for p in parts]


def grid_key_error(recipe: Recipe, key: str, item: str) -> str | None:
    """Why ``key`` cannot be a grid key of ``recipe`` (None if it can)."""
    from lqrrepro.recipe import ANALYSIS_ONLY_FIELDS

    parts = key.split(".")
    if parts[0] in _NOT_GRIDDABLE:
        return f"bad --grid {item!r}: {key} selects runs, not a setting of them; use --variant/--env/--seeds"
    node: Any = recipe.to_dict()
    for i, part in enumerate(parts):
        if not isinstance(node, dict) or part not in node:
            here = ".".join(parts[:i]) or "the top level"
            valid = ", ".join(sorted(node)) if isinstance(node, dict) else "none (not a table)"
            return f"bad --grid {item!r}: no recipe key {key!r} ({here} has: {valid})"
        node = node[part]
    if isinstance(node, dict):
        return f"bad --grid {item!r}: {key} is a table; name one of its keys: {', '.join(sorted(node))}"
    generic = ".".join(["task", *parts[1:]]) if parts[0] in TASK_NAMES else key
    if generic in ANALYSIS_ONLY_FIELDS or key.endswith(".threshold"):
        return (
            f"bad --grid {item!r}: {key} only changes the analysis, not the runs; pass it to "
            "table/compare/sensitivity instead (--rise-at, --threshold)"
        )
    return None


def parse_grid(recipe: Recipe, items: Sequence[str]) -> tuple[GridAxis, ...]:
    """``["ddpg.tau=0.01,0.1", "replay.batch_size:replay.updates_per_step=16:4,64:1"]`` -> grid axes.

    Values are TOML (``1e-3``, ``true``, ``[3, 3]``); each value of every axis is checked by building
    the recipe with it, so a bad key or value is an error before anything is queued.
    """
    from lqrrepro.recipe import RecipeError, parse_override

    axes: list[GridAxis] = []
    seen: set[str] = set()
    for item in items:
        if "=" not in item:
            raise UnknownSelection(f"bad --grid {item!r}: expected KEY=V1,V2,... (e.g. ddpg.tau=0.01,0.1)")
        key_text, values_text = item.split("=", 1)
        keys = tuple(k.strip() for k in key_text.split(":"))
        for key in keys:
            why = grid_key_error(recipe, key, item)
            if why:
                raise UnknownSelection(why)
            if key in seen:
                raise UnknownSelection(f"bad --grid {item!r}: {key} is already a grid key")
            seen.add(key)
        values: list[tuple[Any, ...]] = []
        for text in _split_outside_brackets(values_text, ","):
            fields = _split_outside_brackets(text, ":") if len(keys) > 1 else [text]
            if not text or len(fields) != len(keys):
                raise UnknownSelection(
                    f"bad --grid {item!r}: value {text!r} needs {len(keys)} ':'-separated parts, one per key"
                )
            value = tuple(parse_override(f"{k}={f}")[1] for k, f in zip(keys, fields, strict=True))
            try:
                recipe.replace(dict(zip(keys, value, strict=True)))
            except RecipeError as e:
                raise UnknownSelection(f"bad --grid {item!r}: {str(e).split(': ', 1)[-1]}") from None
            if value not in values:
                values.append(value)
        axes.append(GridAxis(keys, tuple(values)))
    return tuple(axes)


def grid_points(axes: Sequence[GridAxis]) -> list[GridPoint]:
    """The cartesian product of the axes, as {key: value} points (one empty point for no axes)."""
    points: list[GridPoint] = [{}]
    for axis in axes:
        points = [{**p, **dict(zip(axis.keys, value, strict=True))} for p in points for value in axis.values]
    return points


def grid_point_json(point: GridPoint) -> str | None:
    return json.dumps(point, sort_keys=True, separators=(",", ":")) if point else None


def expand(recipe: Recipe, selection: Selection, grid_point: GridPoint | None = None) -> list[RunSpec]:
    """One :class:`RunSpec` per (variant, env, seed) of the selection.

    With ``grid_point``, the runs are those of ``recipe`` varied by the point (their own run keys), and
    the point is stored with them; a point equal to the recipe's own values names the recipe's runs.
    """
    point_json = None
    if grid_point:
        base = recipe
        recipe = recipe.replace(grid_point)
        if recipe.to_dict() != base.to_dict():
            point_json = grid_point_json(grid_point)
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
                        grid_point=point_json,
                    )
                )
    return specs


def estimate(recipe: Recipe, selection: Selection) -> Estimate:
    """Learning steps and minibatch updates of the selection (an upper bound: no early episode ends)."""
    groups = []
    for variant in selection.variants:
        for env in selection.envs:
            steps = run_length(recipe.task(env)).expected_steps
            groups.append(
                GroupEstimate(variant, env, selection.seeds, steps, steps * recipe.replay.updates_per_step)
            )
    return Estimate(tuple(groups))

"""From a recipe and a selection to the runs to queue, with a compute and wall-time estimate.

No SQL here: :func:`expand` builds :class:`RunSpec` rows that :meth:`Store.queue` inserts.

Wall time (``queue --dry-run``): a run's cost is its learning steps at the rate its cohort trains them,
in seed-steps per wall second of one worker, on the path users run (tests, sinks, checkpoints, the
database). :func:`measured_rates` takes those rates from the cohorts the last ``work`` on the database
finished (:meth:`Store.cohort_rates`); where there are none, ``queue`` measures them with a short
calibration (:func:`lqrrepro.learn.calibrate.calibrate`). A rate is keyed by what decides the cost
(:func:`cost_key`: algorithm, task, network widths, matrix-product precision, minibatch size and count),
so a smoke sweep's small networks never price the paper's. :func:`wall_estimate` splits each (variant,
task, grid point) into the cohorts ``work --cohort C`` claims and hands them, in queue order, to the
first free of J workers, as ``work -j J`` does.
"""

from __future__ import annotations

import heapq
import json
import math
import re
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from lqrrepro.errors import LqrreproError
from lqrrepro.learn.variants import ALGORITHMS, parse_variant
from lqrrepro.recipe import Recipe, run_length
from lqrrepro.store.errors import UnknownSelection
from lqrrepro.store.store import RunFilter, RunSpec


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
    from lqrrepro.envs.registry import task_names

    valid = recipe.sweep.envs if recipe is not None else task_names()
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
    generic = ".".join(["task", *parts[1:]]) if parts[0] in recipe.tasks else key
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


# --------------------------------------------------------------------------------------------
# Wall time from measured rates.
# --------------------------------------------------------------------------------------------

CostKey = tuple[Any, ...]
"(algorithm, task, hidden widths, matmul precision, batch size, updates per step): what a step costs"


def cost_key(recipe: Recipe, variant: str, env: str) -> CostKey:
    """What decides the cost of a learning step of (variant, env) under ``recipe`` (module docstring)."""
    return (
        ALGORITHMS[parse_variant(variant).algorithm],
        env,
        tuple(recipe.network.hidden),
        recipe.network.matmul_precision,
        recipe.replay.batch_size,
        recipe.replay.updates_per_step,
    )


VariantCostKey = tuple[CostKey, str]
"""(cost key, variant): one variant's own measured rate. An embedding changes a step's cost (a seed in
its capture region takes the LQR's action, not the network's; -LD fits a local model), so a variant's
rate, once work has measured it, prices its runs before the rate its algorithm's variants pool."""


def rate_for(
    rates: Mapping[CostKey | VariantCostKey, Rate], recipe: Recipe, variant: str, env: str
) -> Rate | None:
    """The rate that prices (variant, env) under ``recipe``: the variant's own measured one, else the
    rate of its cost key (its algorithm's cohorts pooled, or a calibration of the plain algorithm)."""
    key = cost_key(recipe, variant, env)
    return rates.get((key, variant)) or rates.get(key)


def describe_cost_key(key: CostKey) -> str:
    algorithm, env, hidden, precision, batch, updates = key
    return f"{algorithm} {env} ({'x'.join(map(str, hidden))}, {precision}, {updates} x {batch} per step)"


@dataclass(frozen=True)
class Rate:
    """Seed-steps per wall second of one worker training a cohort of ``cohort_size`` seeds."""

    seed_steps_per_s: float
    cohort_size: int
    source: str
    "where the number comes from (the work on the database, or a calibration), for the output"


def measured_rates(cohorts: Iterable[Any]) -> dict[CostKey | VariantCostKey, Rate]:
    """Rates from :meth:`Store.cohort_rates`, the cohorts of the last ``work`` there: per cost key (all
    of its variants' cohorts) and per (cost key, variant) (:data:`VariantCostKey`; :func:`rate_for`).

    The "last work" of a key is its cohorts that finished on the host of its latest cohort, within the
    day before it; their seed-steps over their summed wall seconds, at their most common size.
    """
    by_key: dict[CostKey | VariantCostKey, list[Any]] = {}
    recipes: dict[str, Recipe] = {}
    for c in cohorts:
        try:
            if c.recipe_content not in recipes:
                recipes[c.recipe_content] = Recipe.from_dict(json.loads(c.recipe_content))
            key = cost_key(recipes[c.recipe_content], c.variant, c.env)
        except (LqrreproError, ValueError, TypeError):
            continue  # a recipe or variant this lqrrepro cannot read (another version): no rate from it
        by_key.setdefault(key, []).append(c)
        by_key.setdefault((key, c.variant), []).append(c)
    rates: dict[CostKey | VariantCostKey, Rate] = {}
    for key, group in by_key.items():
        last = max(group, key=lambda c: c.finished_at)
        recent = [c for c in group if c.host == last.host and c.finished_at >= last.finished_at - 86400.0]
        steps, wall = sum(c.seed_steps for c in recent), sum(c.wall_s for c in recent)
        if wall <= 0:
            continue
        sizes = [c.cohort_size for c in recent]
        size = max(set(sizes), key=sizes.count)
        n = len(recent)
        rates[key] = Rate(
            steps / wall, size, f"work on {last.host}: {n} cohort{'s' if n > 1 else ''} of {size} seeds"
        )
    return rates


@dataclass(frozen=True)
class CohortEstimate:
    variant: str
    env: str
    seeds: int
    seconds: float
    rate: Rate


@dataclass(frozen=True)
class WallEstimate:
    seconds: float
    "wall seconds of ``work -j jobs`` for the whole selection"
    worker_seconds: float
    "the sum over cohorts (what one worker alone would take)"
    cohorts: tuple[CohortEstimate, ...]
    missing: tuple[CostKey, ...]
    "cost keys with no rate: their runs are not in the estimate"


def cohort_seconds(rate: Rate, seeds: int, steps: int) -> float:
    """Wall seconds one worker takes to train a cohort of ``seeds`` runs of ``steps`` learning steps each
    (for a resumed cohort: the steps its furthest-behind run has left) at ``rate``."""
    return seeds * steps / rate.seed_steps_per_s


def wall_estimate(
    runs: Sequence[tuple[Recipe, str, str, int]],
    rates: Mapping[CostKey | VariantCostKey, Rate],
    jobs: int,
    cohort_size: int,
) -> WallEstimate:
    """Wall time of ``work -j jobs --cohort cohort_size`` for ``runs``: (recipe, variant, env, number of
    seeds) in queue order, one entry per (variant, task, grid point).

    Each entry becomes ceil(seeds / cohort_size) cohorts as equal as the claim makes them (full ones
    first); a cohort takes its seeds x learning steps per run / its rate (:func:`rate_for`: the measured
    seed-steps per second of one worker, taken as independent of the cohort size: the rate's own cohort
    size is printed beside it); cohorts go in order to the first free worker.
    """
    cohorts: list[CohortEstimate] = []
    missing: list[CostKey] = []
    for recipe, variant, env, n_seeds in runs:
        key = cost_key(recipe, variant, env)
        rate = rate_for(rates, recipe, variant, env)
        if rate is None or not rate.seed_steps_per_s > 0:
            if key not in missing:
                missing.append(key)
            continue
        steps = run_length(recipe.task(env)).expected_steps
        left = n_seeds
        while left > 0:
            size = min(cohort_size, left)
            left -= size
            cohorts.append(CohortEstimate(variant, env, size, cohort_seconds(rate, size, steps), rate))
    free = [0.0] * max(1, jobs)
    for c in cohorts:
        heapq.heapreplace(free, free[0] + c.seconds)  # the first worker to become free takes it
    return WallEstimate(max(free), math.fsum(c.seconds for c in cohorts), tuple(cohorts), tuple(missing))


DEFAULT_CALIBRATE_S = 3.0
"seconds of training that price a cost key with no measured rate (``queue --dry-run``, ``work --for``)"

CALIBRATION_SOURCE = "calibration here, {seconds:g} s of training (no tests, database, checkpoints)"


def sweep_wall_time(
    recipe: Recipe,
    points: Sequence[GridPoint],
    selection: Selection,
    cohorts: Iterable[Any],
    *,
    jobs: int,
    cohort_size: int,
    calibrate_s: float,
    on_calibrate: Callable[[CostKey, int], None] | None = None,
) -> tuple[WallEstimate, dict[CostKey | VariantCostKey, Rate], list[CostKey]]:
    """``queue --dry-run``'s wall time: the selection at every grid point, in queue order, priced by the
    rates of ``cohorts`` (:meth:`Store.cohort_rates`) and, for a cost key they lack, by a calibration of
    ``calibrate_s`` seconds of its plain algorithm at the cohort size the selection gives (none if 0).
    -> (the estimate, the rates used, the cost keys of the selection in order)."""
    runs = [
        (recipe.replace(p) if p else recipe, variant, env, len(selection.seeds))
        for p in points
        for variant in selection.variants
        for env in selection.envs
    ]
    rates = measured_rates(cohorts)
    wanted: dict[CostKey, tuple[Recipe, str]] = {}
    for r, variant, env, _ in runs:
        wanted.setdefault(cost_key(r, variant, env), (r, env))
    if calibrate_s > 0:
        from lqrrepro.learn.calibrate import calibrate

        size = min(cohort_size, len(selection.seeds))
        for key, (r, env) in wanted.items():
            if key in rates:
                continue
            if on_calibrate is not None:
                on_calibrate(key, size)
            rate = calibrate(r, key[0], env, size, calibrate_s)  # the plain algorithm for its variants
            rates[key] = Rate(rate, size, CALIBRATION_SOURCE.format(seconds=calibrate_s))
    return wall_estimate(runs, rates, jobs, cohort_size), rates, list(wanted)

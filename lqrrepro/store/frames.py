"""Results as pandas frames: the one way analysis reads the database.

``test_episodes_frame`` has one row per test episode with the columns analysis needs
(``run_id, variant, env, seed, test_index, learning_time, return``) plus the other record fields and
the run's ``recipe`` and ``state``. Pass ``states=("done",)`` to keep finished runs only.
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import pandas as pd
from sqlalchemy import ColumnElement, and_, select

from lqrrepro.paths import make_dir
from lqrrepro.recipe import Recipe
from lqrrepro.records import RECORD_FIELDS, column_name
from lqrrepro.store.models import DiagnosticModel, RunModel, RunState, TestEpisodeModel, TraceModel
from lqrrepro.store.store import RunFilter, Store


def _filter(
    recipe: str | None,
    variants: Iterable[str] | None,
    envs: Iterable[str] | None,
    seeds: Iterable[int] | None,
) -> RunFilter:
    return RunFilter(
        recipe_name=recipe,
        variants=tuple(variants or ()),
        envs=tuple(envs or ()),
        seeds=tuple(int(s) for s in seeds or ()),
    )


def _where(
    recipe: str | None,
    variants: Iterable[str] | None,
    envs: Iterable[str] | None,
    seeds: Iterable[int] | None,
    states: Iterable[str] | None,
) -> ColumnElement[bool]:
    """The run filter of the frame functions, narrowed to ``states`` when given."""
    clause = _filter(recipe, variants, envs, seeds).clause()
    if states is not None:
        clause = and_(clause, RunModel.state.in_([RunState(s) for s in states]))
    return clause


def _read(store: Store, stmt: Any) -> pd.DataFrame:
    """The rows of ``stmt`` as a frame whose columns are the statement's column names (or labels)."""
    with store.session(write=False) as s:
        rows = s.execute(stmt).all()
    df = pd.DataFrame([tuple(r) for r in rows], columns=list(stmt.selected_columns.keys()))
    if "state" in df:
        df["state"] = df["state"].map(lambda v: v.value if isinstance(v, RunState) else v)
    return df


def _runs_select() -> Any:
    """Every run column, ``recipe_name`` labelled ``recipe`` (the frames' column names are these labels)."""
    return select(
        RunModel.run_id,
        RunModel.run_key,
        RunModel.cohort_key,
        RunModel.recipe_name.label("recipe"),
        RunModel.variant,
        RunModel.env,
        RunModel.seed,
        RunModel.state,
        RunModel.attempts,
        RunModel.max_attempts,
        RunModel.worker,
        RunModel.host,
        RunModel.created_at,
        RunModel.started_at,
        RunModel.finished_at,
        RunModel.test_index,
        RunModel.learning_episodes,
        RunModel.learning_steps,
        RunModel.learning_time,
        RunModel.last_error,
        RunModel.grid_point,
    )


def _episodes_select() -> Any:
    """Test episodes joined with their run: ``run_id, recipe, variant, env, seed, state`` and the
    :class:`~lqrrepro.records.TestRecord` fields by their stored names."""
    t = TestEpisodeModel
    return select(
        t.run_id,
        RunModel.recipe_name.label("recipe"),
        RunModel.variant,
        RunModel.env,
        RunModel.seed,
        RunModel.state,
        *(getattr(t, f).label(column_name(f)) for f in RECORD_FIELDS if f != "seed"),
    ).join(RunModel, RunModel.run_id == t.run_id)


RUN_FRAME_COLUMNS: tuple[str, ...] = tuple(_runs_select().selected_columns.keys())
"the columns of :func:`runs_frame`, from its statement's labels"
EPISODE_FRAME_COLUMNS: tuple[str, ...] = tuple(_episodes_select().selected_columns.keys())
"the columns of :func:`test_episodes_frame`, from its statement's labels"


def runs_frame(
    url: str,
    *,
    recipe: str | None = None,
    variants: Iterable[str] | None = None,
    envs: Iterable[str] | None = None,
    seeds: Iterable[int] | None = None,
    states: Iterable[str] | None = None,
) -> pd.DataFrame:
    """One row per run (the columns of :func:`_runs_select`); timestamps are unix seconds of the database
    clock."""
    with Store.open(url, create=False) as store:
        stmt = _runs_select().where(_where(recipe, variants, envs, seeds, states))
        return _read(store, stmt.order_by(RunModel.run_id))


def test_episodes_frame(
    url: str,
    *,
    recipe: str | None = None,
    variants: Iterable[str] | None = None,
    envs: Iterable[str] | None = None,
    seeds: Iterable[int] | None = None,
    states: Iterable[str] | None = None,
) -> pd.DataFrame:
    """One row per test episode joined with its run (the columns of :func:`_episodes_select`), ordered by
    run and test."""
    with Store.open(url, create=False) as store:
        t = TestEpisodeModel
        stmt = _episodes_select().where(_where(recipe, variants, envs, seeds, states))
        df = _read(store, stmt.order_by(t.run_id, t.test_index))
    return df.astype({"return": float, "jerk": float, "wall_time": float}) if len(df) else df


def recipe_run_keys(recipe: Recipe, variants: Iterable[str], envs: Iterable[str], seeds: int) -> list[str]:
    """The run keys of a recipe's own runs (its content, not only its name) for seeds ``0..seeds-1``."""
    return [recipe.run_key(v, e, s) for v in variants for e in envs for s in range(seeds)]


def recipe_runs(
    url: str, recipe: Recipe, variants: Iterable[str], envs: Iterable[str], seeds: int
) -> pd.DataFrame:
    """The finished runs of ``recipe`` (one query by run key: a grid point or an edited recipe of the same
    name has other keys), columns as :func:`runs_frame`."""
    keys = recipe_run_keys(recipe, list(variants), list(envs), seeds)
    with Store.open(url, create=False) as store:
        stmt = _runs_select().where(RunModel.run_key.in_(keys), RunModel.state == RunState.done)
        return _read(store, stmt.order_by(RunModel.run_id))


def recipe_test_episodes(
    url: str, recipe: Recipe, variants: Iterable[str], envs: Iterable[str], seeds: int
) -> pd.DataFrame:
    """The test episodes of the finished runs of ``recipe`` (see :func:`recipe_runs`), columns as
    :func:`test_episodes_frame`: what ``table``, ``compare`` and ``figures`` read."""
    keys = recipe_run_keys(recipe, list(variants), list(envs), seeds)
    with Store.open(url, create=False) as store:
        t = TestEpisodeModel
        stmt = _episodes_select().where(RunModel.run_key.in_(keys), RunModel.state == RunState.done)
        df = _read(store, stmt.order_by(t.run_id, t.test_index))
    return df.astype({"return": float, "jerk": float, "wall_time": float}) if len(df) else df


test_episodes_frame.__test__ = False  # type: ignore[attr-defined]  # not a pytest test despite its name


def traces(
    url: str,
    *,
    run_id: int | None = None,
    test_index: int | None = None,
    recipe: str | None = None,
    variants: Iterable[str] | None = None,
    envs: Iterable[str] | None = None,
    seeds: Iterable[int] | None = None,
) -> pd.DataFrame:
    """Stored test-episode traces in long form: one row per (trace, step).

    Columns: ``run_id, variant, env, seed, test_index, step`` and one column per trace entry; an entry
    whose per-step value is a vector ``obs`` becomes ``obs_0, obs_1, ...``.
    """
    with Store.open(url, create=False) as store:
        stmt = (
            select(
                TraceModel.run_id,
                RunModel.variant,
                RunModel.env,
                RunModel.seed,
                TraceModel.test_index,
                TraceModel.data,
            )
            .join(RunModel, RunModel.run_id == TraceModel.run_id)
            .where(_filter(recipe, variants, envs, seeds).clause())
        )
        if run_id is not None:
            stmt = stmt.where(TraceModel.run_id == run_id)
        if test_index is not None:
            stmt = stmt.where(TraceModel.test_index == test_index)
        with store.session(write=False) as s:
            rows = s.execute(stmt.order_by(TraceModel.run_id, TraceModel.test_index)).all()
    parts = []
    for r in rows:
        data = json.loads(r.data)
        n = max((len(v) for v in data.values() if isinstance(v, list)), default=0)
        cols: dict[str, Any] = {}
        for key, values in data.items():
            if not isinstance(values, list):
                cols[key] = [values] * n
            elif values and isinstance(values[0], list):
                width = len(values[0])
                for j in range(width):
                    cols[f"{key}_{j}"] = [v[j] for v in values] + [None] * (n - len(values))
            else:
                cols[key] = list(values) + [None] * (n - len(values))
        frame = pd.DataFrame(cols)
        frame.insert(0, "step", range(n))
        for pos, (name, value) in enumerate(
            [("run_id", r.run_id), ("variant", r.variant), ("env", r.env), ("seed", r.seed)]
        ):
            frame.insert(pos, name, value)
        frame.insert(4, "test_index", r.test_index)
        parts.append(frame)
    if not parts:
        return pd.DataFrame(columns=["run_id", "variant", "env", "seed", "test_index", "step"])
    return pd.concat(parts, ignore_index=True)


def diagnostics(url: str, *, run_id: int | None = None) -> pd.DataFrame:
    """Learner diagnostics per run: ``run_id, variant, env, seed, attempt`` and ``data`` (a dict)."""
    with Store.open(url, create=False) as store:
        stmt = select(
            DiagnosticModel.run_id,
            RunModel.variant,
            RunModel.env,
            RunModel.seed,
            DiagnosticModel.attempt,
            DiagnosticModel.data,
        ).join(RunModel, RunModel.run_id == DiagnosticModel.run_id)
        if run_id is not None:
            stmt = stmt.where(DiagnosticModel.run_id == run_id)
        df = _read(store, stmt.order_by(DiagnosticModel.run_id))
    df["data"] = df["data"].map(json.loads)
    return df


def export_csv(url: str, directory: Path) -> tuple[Path, Path, int, int]:
    """Write ``runs.csv`` and ``test_episodes.csv`` into ``directory``; (paths..., row counts)."""
    runs = runs_frame(url)
    episodes = test_episodes_frame(url)
    make_dir(directory, f"export {directory}")
    runs_path, episodes_path = directory / "runs.csv", directory / "test_episodes.csv"
    runs.to_csv(runs_path, index=False)
    episodes.to_csv(episodes_path, index=False)
    return runs_path, episodes_path, len(runs), len(episodes)

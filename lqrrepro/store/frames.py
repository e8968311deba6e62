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

from lqrrepro.store.models import DiagnosticModel, RunModel, RunState, TestEpisodeModel, TraceModel
from lqrrepro.store.store import RunFilter, Store

RUN_COLUMNS = [
    "run_id",
    "run_key",
    "cohort_key",
    "recipe",
    "variant",
    "env",
    "seed",
    "state",
    "attempts",
    "max_attempts",
    "worker",
    "host",
    "created_at",
    "started_at",
    "finished_at",
    "test_index",
    "learning_episodes",
    "learning_steps",
    "learning_time",
    "last_error",
    "grid_point",
]
EPISODE_COLUMNS = [
    "run_id",
    "recipe",
    "variant",
    "env",
    "seed",
    "state",
    "test_index",
    "learning_episodes",
    "learning_steps",
    "learning_time",
    "return",
    "steps",
    "jerk",
    "wall_time",
]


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


def _read(store: Store, stmt: Any, columns: list[str]) -> pd.DataFrame:
    with store.session(write=False) as s:
        rows = s.execute(stmt).all()
    df = pd.DataFrame([tuple(r) for r in rows], columns=columns)
    if "state" in df:
        df["state"] = df["state"].map(lambda v: v.value if isinstance(v, RunState) else v)
    return df


def runs_frame(
    url: str,
    *,
    recipe: str | None = None,
    variants: Iterable[str] | None = None,
    envs: Iterable[str] | None = None,
    seeds: Iterable[int] | None = None,
    states: Iterable[str] | None = None,
) -> pd.DataFrame:
    """One row per run (columns ``RUN_COLUMNS``); timestamps are unix seconds of the database clock."""
    with Store.open(url, create=False) as store:
        stmt = select(
            RunModel.run_id,
            RunModel.run_key,
            RunModel.cohort_key,
            RunModel.recipe_name,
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
        ).where(_where(recipe, variants, envs, seeds, states))
        return _read(store, stmt.order_by(RunModel.run_id), RUN_COLUMNS)


def test_episodes_frame(
    url: str,
    *,
    recipe: str | None = None,
    variants: Iterable[str] | None = None,
    envs: Iterable[str] | None = None,
    seeds: Iterable[int] | None = None,
    states: Iterable[str] | None = None,
) -> pd.DataFrame:
    """One row per test episode joined with its run (columns ``EPISODE_COLUMNS``), ordered by run, test."""
    with Store.open(url, create=False) as store:
        t = TestEpisodeModel
        stmt = (
            select(
                t.run_id,
                RunModel.recipe_name,
                RunModel.variant,
                RunModel.env,
                RunModel.seed,
                RunModel.state,
                t.test_index,
                t.learning_episodes,
                t.learning_steps,
                t.learning_time,
                t.return_,
                t.steps,
                t.jerk,
                t.wall_time,
            )
            .join(RunModel, RunModel.run_id == t.run_id)
            .where(_where(recipe, variants, envs, seeds, states))
        )
        df = _read(store, stmt.order_by(t.run_id, t.test_index), EPISODE_COLUMNS)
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
        columns = ["run_id", "variant", "env", "seed", "attempt", "data"]
        df = _read(store, stmt.order_by(DiagnosticModel.run_id), columns)
    df["data"] = df["data"].map(json.loads)
    return df


def export_csv(url: str, directory: Path) -> tuple[Path, Path, int, int]:
    """Write ``runs.csv`` and ``test_episodes.csv`` into ``directory``; (paths..., row counts)."""
    runs = runs_frame(url)
    episodes = test_episodes_frame(url)
    directory.mkdir(parents=True, exist_ok=True)
    runs_path, episodes_path = directory / "runs.csv", directory / "test_episodes.csv"
    runs.to_csv(runs_path, index=False)
    episodes.to_csv(episodes_path, index=False)
    return runs_path, episodes_path, len(runs), len(episodes)

"""Results as pandas frames: the one way analysis reads the database, or an ``lqrrepro export`` of one.

``test_episodes_frame`` has one row per test episode with the columns analysis needs
(``run_id, variant, env, seed, test_index, learning_time, return``) plus the other record fields and
the run's ``recipe`` and ``state``. Pass ``states=("done",)`` to keep finished runs only.

:func:`open_results` gives the commands one object with these readers (:class:`DatabaseResults` or
:class:`ExportResults`), so ``table``, ``compare``, ``figures`` and ``sensitivity`` read a database
(``--db``) or an export directory (``--from-export``) through the same calls. An export's frames are
those of the database it was exported from: :func:`read_export` parses its CSVs exactly (every float
round-trips) and orders them as the database does; ``run_id`` is the source database's. Several exports
read as one (``--from-export`` given more than once) are :func:`read_exports`.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any, Protocol

import pandas as pd
from sqlalchemy import ColumnElement, and_, select

from lqrrepro.recipe import Recipe
from lqrrepro.records import RECORD_FIELDS, column_name
from lqrrepro.store import export_files
from lqrrepro.store.errors import BadExport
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
    return traces_long([(r.run_id, r.variant, r.env, r.seed, r.test_index, r.data) for r in rows])


TRACE_KEY_COLUMNS = ("run_id", "variant", "env", "seed", "test_index", "step")
"the first columns of :func:`traces`; the trace's own entries follow"


def traces_long(rows: Iterable[tuple[int, str, str, int, int, str]]) -> pd.DataFrame:
    """Stored traces ``(run_id, variant, env, seed, test_index, data JSON)`` in the long form of
    :func:`traces`: one row per step, a vector entry ``obs`` as ``obs_0, obs_1, ...``."""
    parts = []
    for run_id, variant, env, seed, test_index, text in rows:
        data = json.loads(text)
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
            [("run_id", run_id), ("variant", variant), ("env", env), ("seed", seed)]
        ):
            frame.insert(pos, name, value)
        frame.insert(4, "test_index", test_index)
        parts.append(frame)
    if not parts:
        return pd.DataFrame(columns=list(TRACE_KEY_COLUMNS))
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


# ------------------------------------------------------------------------------------------------
# The same frames from an export directory (``lqrrepro export``: runs.csv, test_episodes.csv,
# traces.jsonl), with no database.

_EXPORT_FILES = (export_files.RUNS, export_files.TEST_EPISODES)
_EXACT: dict[str, Any] = {} if int(pd.__version__.split(".")[0]) >= 3 else {"float_precision": "round_trip"}
"read_csv's exact float parser: the default from pandas 3 on (where the argument is deprecated)"
_FLOATS = {"return": float, "jerk": float, "wall_time": float}


def read_export(directory: Path) -> tuple[pd.DataFrame, pd.DataFrame]:
    """``(runs, test episodes)`` of an ``lqrrepro export`` directory: the frames :func:`runs_frame` and
    :func:`test_episodes_frame` give for the whole database it was exported from, plus ``run_key`` on
    every episode.

    Floats are parsed exactly (pandas' round-trip parser: the export writes each as its shortest
    round-trip repr), so the statistics equal those of a database the export was imported into. Older
    exports (runs.csv and test_episodes.csv only, without ``run_key`` on the episodes) read too.
    Raises :class:`BadExport` (one line) for a missing directory or one without those files.
    """
    if not directory.is_dir():
        raise BadExport(f"--from-export {directory}: not a directory (give one that lqrrepro export wrote)")
    for name in _EXPORT_FILES:
        if not (directory / name).is_file():
            raise BadExport(
                f"--from-export {directory}: no {name} there, so not an lqrrepro export (write one with "
                "lqrrepro export DIR)"
            )
    try:
        read = {"keep_default_na": False, "na_values": [""], **_EXACT}  # only an empty field is NULL
        text = {"grid_point": "string", "last_error": "string"}
        runs = pd.read_csv(directory / export_files.RUNS, dtype=text, **read)
        episodes = pd.read_csv(directory / export_files.TEST_EPISODES, **read)
    except (pd.errors.ParserError, UnicodeDecodeError, ValueError) as e:
        raise BadExport(f"--from-export {directory}: unreadable CSV ({str(e).splitlines()[0]})") from None
    for frame, name, columns in ((runs, export_files.RUNS, RUN_FRAME_COLUMNS),
                                 (episodes, export_files.TEST_EPISODES, EPISODE_FRAME_COLUMNS)):  # fmt: skip
        missing = [c for c in columns if c not in frame.columns]
        if missing:
            raise BadExport(
                f"--from-export {directory}: {name} lacks column(s) {', '.join(missing)}, so it is not an "
                "lqrrepro export"
            )
    for column in ("grid_point", "last_error"):
        runs[column] = runs[column].astype(object).where(runs[column].notna(), None)
    runs = runs.sort_values("run_id", kind="stable").reset_index(drop=True)
    if "run_key" not in episodes.columns:  # an older export (the two CSVs only): the key from the run
        episodes = episodes.merge(runs[["run_id", "run_key"]], on="run_id", how="left")
    episodes = episodes[[*EPISODE_FRAME_COLUMNS, "run_key"]]
    episodes = episodes.sort_values(["run_id", "test_index"], kind="stable").reset_index(drop=True)
    return runs, episodes.astype(_FLOATS) if len(episodes) else episodes


def _select(
    frame: pd.DataFrame,
    recipe: str | None = None,
    variants: Iterable[str] | None = None,
    envs: Iterable[str] | None = None,
    seeds: Iterable[int] | None = None,
    states: Iterable[str] | None = None,
) -> pd.DataFrame:
    """The rows of a runs or episodes frame that :func:`_where` selects (empty filters select all)."""
    keep = pd.Series(True, index=frame.index)
    if recipe:
        keep &= frame["recipe"] == recipe
    for column, values in (("variant", variants), ("env", envs), ("seed", seeds)):
        chosen = list(values or ())
        if chosen:
            keep &= frame[column].isin(chosen)
    if states is not None:
        keep &= frame["state"].isin(list(states))
    return frame[keep].reset_index(drop=True)


class Results(Protocol):
    """What analysis reads: the frame functions of this module, over a database or an export."""

    def runs_frame(self, *, recipe: str | None = None, variants: Iterable[str] | None = None,
                   envs: Iterable[str] | None = None, seeds: Iterable[int] | None = None,
                   states: Iterable[str] | None = None) -> pd.DataFrame: ...  # fmt: skip

    def test_episodes_frame(self, *, recipe: str | None = None, variants: Iterable[str] | None = None,
                            envs: Iterable[str] | None = None, seeds: Iterable[int] | None = None,
                            states: Iterable[str] | None = None) -> pd.DataFrame: ...  # fmt: skip

    def recipe_runs(self, recipe: Recipe, variants: Iterable[str], envs: Iterable[str], seeds: int
                    ) -> pd.DataFrame: ...  # fmt: skip

    def recipe_test_episodes(self, recipe: Recipe, variants: Iterable[str], envs: Iterable[str], seeds: int
                             ) -> pd.DataFrame: ...  # fmt: skip

    def traces(self, *, run_id: int | None = None, test_index: int | None = None, recipe: str | None = None,
               variants: Iterable[str] | None = None, envs: Iterable[str] | None = None,
               seeds: Iterable[int] | None = None) -> pd.DataFrame: ...  # fmt: skip


class DatabaseResults:
    """:class:`Results` of the database at ``url`` (the module's functions)."""

    def __init__(self, url: str) -> None:
        self.url = url

    def runs_frame(self, **where: Any) -> pd.DataFrame:
        return runs_frame(self.url, **where)

    def test_episodes_frame(self, **where: Any) -> pd.DataFrame:
        return test_episodes_frame(self.url, **where)

    def recipe_runs(self, recipe: Recipe, variants: Iterable[str], envs: Iterable[str], seeds: int
                    ) -> pd.DataFrame:  # fmt: skip
        return recipe_runs(self.url, recipe, variants, envs, seeds)

    def recipe_test_episodes(self, recipe: Recipe, variants: Iterable[str], envs: Iterable[str], seeds: int
                             ) -> pd.DataFrame:  # fmt: skip
        return recipe_test_episodes(self.url, recipe, variants, envs, seeds)

    def traces(self, **where: Any) -> pd.DataFrame:
        return traces(self.url, **where)


class ExportResults:
    """:class:`Results` of one export directory, or of several read as one (:func:`read_exports`; traces
    from each one's ``traces.jsonl``)."""

    def __init__(self, directories: Path | Sequence[Path]) -> None:
        self.directories = [directories] if isinstance(directories, Path) else list(directories)
        self.runs, self.episodes = read_exports(self.directories)

    def runs_frame(self, **where: Any) -> pd.DataFrame:
        return _select(self.runs, **where)[list(RUN_FRAME_COLUMNS)]

    def test_episodes_frame(self, **where: Any) -> pd.DataFrame:
        return _select(self.episodes, **where)[list(EPISODE_FRAME_COLUMNS)]

    def _by_keys(self, frame: pd.DataFrame, recipe: Recipe, variants: Iterable[str], envs: Iterable[str],
                 seeds: int) -> pd.DataFrame:  # fmt: skip
        keys = recipe_run_keys(recipe, list(variants), list(envs), seeds)
        return frame[frame["run_key"].isin(keys) & (frame["state"] == "done")].reset_index(drop=True)

    def recipe_runs(self, recipe: Recipe, variants: Iterable[str], envs: Iterable[str], seeds: int
                    ) -> pd.DataFrame:  # fmt: skip
        return self._by_keys(self.runs, recipe, variants, envs, seeds)[list(RUN_FRAME_COLUMNS)]

    def recipe_test_episodes(self, recipe: Recipe, variants: Iterable[str], envs: Iterable[str], seeds: int
                             ) -> pd.DataFrame:  # fmt: skip
        return self._by_keys(self.episodes, recipe, variants, envs, seeds)[list(EPISODE_FRAME_COLUMNS)]

    def traces(self, *, run_id: int | None = None, test_index: int | None = None, **where: Any
               ) -> pd.DataFrame:  # fmt: skip
        """The stored traces of the selected runs (none from an export without ``traces.jsonl``)."""
        runs = _select(self.runs, **where)
        if run_id is not None:
            runs = runs[runs["run_id"] == run_id]
        rows = []
        for source, directory in enumerate(self.directories):
            path = export_files.find(directory, export_files.TRACES)
            # a run read from an earlier export keeps that export's traces only
            by_key = {r.run_key: r for r in runs[runs[_SOURCE] == source].itertuples(index=False)}
            if not (path.is_file() and by_key):
                continue
            with export_files.open_text(path) as f:
                for i, line in enumerate(f, start=1):
                    try:
                        t = json.loads(line)
                    except json.JSONDecodeError as e:
                        raise BadExport(f"{path}:{i}: not JSON ({e.msg})") from None
                    r = by_key.get(t["run_key"])
                    if r is not None and (test_index is None or int(t["test_index"]) == test_index):
                        rows.append((int(r.run_id), r.variant, r.env, int(r.seed), int(t["test_index"]),
                                     t["data"]))  # fmt: skip
        rows.sort(key=lambda row: (row[0], row[4]))
        return traces_long(rows)


_SOURCE = "export_index"
"the column of ExportResults' frames that says which of its directories a run was read from"


def read_exports(directories: Sequence[Path]) -> tuple[pd.DataFrame, pd.DataFrame]:
    """``(runs, test episodes)`` of several exports read as one, as if imported in this order into one
    database (``--from-export A --from-export B``): each export's ``run_id`` is shifted past the ids of
    those before it (the first keeps its own, so one export reads exactly as :func:`read_export`), and
    a run key in more than one export is read once: where it is done, from the first export that has it
    done. Two exports that hold the same run done with different test returns are refused, as ``import``
    refuses them (:class:`BadExport`, one line). Both frames carry the column ``export_index``."""
    if not directories:
        raise BadExport("--from-export: no directory given (give one that lqrrepro export wrote)")
    all_runs, all_episodes, offset = [], [], 0
    for source, directory in enumerate(directories):
        runs, episodes = read_export(directory)
        runs = runs.assign(run_id=runs["run_id"] + offset, **{_SOURCE: source})
        episodes = episodes.assign(run_id=episodes["run_id"] + offset, **{_SOURCE: source})
        offset = int(runs["run_id"].max()) if len(runs) else offset
        all_runs.append(runs)
        all_episodes.append(episodes)
    if len(directories) == 1:
        return all_runs[0], all_episodes[0]
    runs = pd.concat(all_runs, ignore_index=True)
    episodes = pd.concat(all_episodes, ignore_index=True)
    done = runs["state"] == "done"
    # per key: the first done copy, else the first copy
    chosen = runs.assign(_not_done=~done).sort_values(["_not_done", _SOURCE], kind="stable")
    chosen = chosen.drop_duplicates("run_key", keep="first").drop(columns="_not_done")
    twice = runs[done & runs["run_key"].duplicated(keep=False)]
    shared = episodes[episodes["run_id"].isin(twice["run_id"])]
    returns = {run_id: list(g) for run_id, g in shared.groupby("run_id")["return"]}  # in test order
    for key, copies in twice.groupby("run_key"):
        (first_id, *other_ids), sources = list(copies["run_id"]), list(copies[_SOURCE])
        for other_id, other in zip(other_ids, sources[1:], strict=True):
            if returns.get(first_id, []) != returns.get(other_id, []):
                a, b = directories[sources[0]], directories[other]
                raise BadExport(
                    f"--from-export {a} and {b}: run {key} is done in both with different test returns "
                    "(read them one at a time)"
                )
    keep = set(chosen["run_id"])
    runs = chosen.sort_values("run_id", kind="stable").reset_index(drop=True)
    episodes = episodes[episodes["run_id"].isin(keep)]
    return runs, episodes.sort_values(["run_id", "test_index"], kind="stable").reset_index(drop=True)


def open_results(url: str, exports: Path | Sequence[Path] | None = None) -> Results:
    """The results a command reads: the export directories when given (``--from-export``, repeatable: read
    as one), else the database."""
    if isinstance(exports, Path):
        exports = [exports]
    return ExportResults(exports) if exports else DatabaseResults(url)


def figure_frames(
    source: Results, recipe: Recipe, variants: Sequence[str], envs: Sequence[str], seeds: int, seed: int,
    path_variants: Sequence[str],
) -> tuple[pd.DataFrame, pd.DataFrame, pd.DataFrame]:  # fmt: skip
    """What ``analysis.figures.paper_figures`` draws from: the test episodes of the recipe's finished runs,
    their stored flyer traces of ``seed`` (Figures 1-2), and those of every seed of ``path_variants`` (the
    flight paths; each run's last stored trace is what they draw). The traces are empty without the flyer."""
    episodes = source.recipe_test_episodes(recipe, variants, envs, seeds)
    empty = pd.DataFrame(columns=["run_id", "variant", "env", "seed", "test_index", "step"])
    if "flyer" not in envs:
        return episodes, empty, empty
    run_ids = set(source.recipe_runs(recipe, variants, envs, seeds)["run_id"])
    states = source.traces(recipe=recipe.name, variants=variants, envs=("flyer",), seeds=(seed,))
    paths = (
        source.traces(recipe=recipe.name, variants=path_variants, envs=("flyer",)) if path_variants else empty
    )
    return episodes, states[states["run_id"].isin(run_ids)], paths[paths["run_id"].isin(run_ids)]

"""``table``, ``compare``, ``figures`` and ``sensitivity`` read an export as they read the database.

A real sweep (the smoke recipe, DQN and DDPG on the pendulum, 2 seeds, one worker) is worked
into a SQLite file, exported with ``lqrrepro export`` and imported into a fresh SQLite file with
``lqrrepro import``; every command must print the same bytes from ``--from-export DIR`` as from the
imported database, and the figures must be the same PNG files.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from lqrrepro.analysis.table import format_mean_ci
from lqrrepro.cli import app
from lqrrepro.recipe import load_recipe


def _cli(*args: str) -> str:
    result = CliRunner().invoke(app, list(args))
    assert result.exit_code == 0, result.output
    return result.stdout


class Sweep:
    """A worked smoke sweep of ``variants`` on ``env``: source database, export, imported database."""

    def __init__(self, root: Path, variants: tuple[str, ...], env: str) -> None:
        self.source = f"sqlite:///{root / 'source.db'}"
        self.imported = f"sqlite:///{root / 'imported.db'}"
        self.export = root / "export"
        queue = ["--db", self.source, "queue", "--recipe", "smoke", "--env", env]
        for v in variants:
            queue += ["--variant", v]
        _cli(*queue)
        _cli("--db", self.source, "work", "-j", "1", "--checkpoint-dir", str(root / "ckpt"))
        _cli(*queue, "--seeds", "2")  # a queued run: in the export, never in a table
        _cli("--db", self.source, "export", str(self.export))
        _cli("--db", self.imported, "import", str(self.export))

    def both(self, *args: str) -> tuple[str, str]:
        """``args`` on the imported database and from the export."""
        return _cli("--db", self.imported, *args), _cli(*args, "--from-export", str(self.export))


@pytest.fixture(scope="module")
def sweep(tmp_path_factory: pytest.TempPathFactory) -> Sweep:
    return Sweep(tmp_path_factory.mktemp("sweep"), ("DQN", "DDPG"), "pendulum")


SMOKE = ("--recipe", "smoke", "--allow-partial")


@pytest.mark.parametrize("fmt", ["latex", "markdown", "csv"])
def test_table_from_the_export_prints_what_table_prints_on_the_imported_database(
    sweep: Sweep, fmt: str
) -> None:
    imported, exported = sweep.both("table", *SMOKE, "--format", fmt)
    assert exported == imported
    assert "DDPG" in exported
    # the source database too: the import is faithful, and the queued seed 2 counts nowhere
    assert _cli("--db", sweep.source, "table", *SMOKE, "--format", fmt) == exported


def test_table_from_the_export_with_analysis_overrides(sweep: Sweep) -> None:
    args = ("table", *SMOKE, "--format", "csv", "--rise-at", "first", "--threshold", "pendulum=-1e9")
    imported, exported = sweep.both(*args)
    assert exported == imported
    assert exported != sweep.both("table", *SMOKE, "--format", "csv")[1]  # the overrides did something


@pytest.mark.parametrize("fmt", ["markdown", "latex"])
def test_compare_from_the_export_prints_what_compare_prints_on_the_imported_database(
    sweep: Sweep, fmt: str
) -> None:
    imported, exported = sweep.both("compare", *SMOKE, "--format", fmt)
    assert exported == imported
    assert "DDPG" in exported


def test_figures_from_the_export_are_the_files_of_the_imported_database(sweep: Sweep, tmp_path: Path) -> None:
    a, b = tmp_path / "db", tmp_path / "export"
    listed_a = _cli("--db", sweep.imported, "figures", "--recipe", "smoke", "--out", str(a))
    listed_b = _cli("figures", "--recipe", "smoke", "--out", str(b), "--from-export", str(sweep.export))
    assert listed_a.replace(str(a), "OUT") == listed_b.replace(str(b), "OUT") != ""
    pngs = sorted(p.name for p in a.glob("*.png"))
    assert pngs == sorted(p.name for p in b.glob("*.png")) == ["learning_curves.png"]
    for name in pngs:
        assert (a / name).read_bytes() == (b / name).read_bytes(), name


def test_sensitivity_from_the_export_prints_what_it_prints_on_the_imported_database(sweep: Sweep) -> None:
    imported, exported = sweep.both("sensitivity", "--recipe", "smoke", "--key", "ddpg.actor_learning_rate")
    assert exported == imported
    assert "DDPG" in exported


def test_the_runs_of_another_recipe_in_the_export_count_for_none_of_its_cells(sweep: Sweep) -> None:
    import csv
    import io

    def seeds_per_cell(recipe: str) -> dict[tuple[str, str], int]:
        out = _cli("table", "--recipe", recipe, "--allow-partial", "--format", "csv", "--from-export",
                   str(sweep.export))  # fmt: skip
        return {(r["variant"], r["env"]): int(r["n"]) for r in csv.DictReader(io.StringIO(out))}

    assert seeds_per_cell("smoke")[("DQN", "pendulum")] == 2
    assert set(seeds_per_cell("demo").values()) == {0}  # other run keys: no smoke run is the demo's


@pytest.mark.parametrize("command", ["table", "compare", "figures", "sensitivity"])
def test_from_export_of_a_missing_directory_is_a_one_line_error(command: str, tmp_path: Path) -> None:
    extra = ["--key", "ddpg.actor_learning_rate"] if command == "sensitivity" else []
    missing = tmp_path / "nowhere"
    result = CliRunner().invoke(app, [command, "--recipe", "smoke", *extra, "--from-export", str(missing)])
    assert result.exit_code == 2, result.output
    assert result.stderr == (
        f"Error: --from-export {missing}: not a directory (give one that lqrrepro export wrote)\n"
    )


def test_from_export_of_a_directory_that_is_not_an_export_is_a_one_line_error(tmp_path: Path) -> None:
    (tmp_path / "notes.txt").write_text("hello\n")
    result = CliRunner().invoke(app, ["table", "--recipe", "smoke", "--from-export", str(tmp_path)])
    assert result.exit_code == 2, result.output
    assert result.stderr == (
        f"Error: --from-export {tmp_path}: no runs.csv there, so not an lqrrepro export (write one with "
        "lqrrepro export DIR)\n"
    )
    (tmp_path / "runs.csv").write_text("a,b\n1,2\n")
    (tmp_path / "test_episodes.csv").write_text("a,b\n1,2\n")
    result = CliRunner().invoke(app, ["table", "--recipe", "smoke", "--from-export", str(tmp_path)])
    assert result.exit_code == 2, result.output
    assert result.stderr.startswith(f"Error: --from-export {tmp_path}: runs.csv lacks column(s) run_id, ")
    assert result.stderr.count("\n") == 1


class GridStudy:
    """A grid study beside the sweep, as the Makefile's are made: its own database, into which the sweep's
    export was imported, DDPG at one more actor learning rate, exported (so it holds the sweep's runs too);
    and both exports imported in that order into a fresh database."""

    KEY = "ddpg.actor_learning_rate"

    def __init__(self, root: Path, sweep: Sweep) -> None:
        self.sweep = sweep
        db = f"sqlite:///{root / 'study.db'}"
        self.export = root / "study-export"
        self.imported = f"sqlite:///{root / 'both.db'}"
        _cli("--db", db, "import", str(sweep.export))
        _cli("--db", db, "queue", "--recipe", "smoke", "--variant", "DDPG", "--env", "pendulum",
             "--grid", f"{self.KEY}=0.001")  # fmt: skip
        _cli("--db", db, "work", "-j", "1", "--checkpoint-dir", str(root / "ckpt"))
        _cli("--db", db, "export", str(self.export))
        _cli("--db", self.imported, "import", str(sweep.export))
        _cli("--db", self.imported, "import", str(self.export))

    def both(self, *args: str) -> tuple[str, str]:
        """``args`` on the database both were imported into, and from the two exports read as one."""
        return _cli("--db", self.imported, *args), _cli(
            *args, "--from-export", str(self.sweep.export), "--from-export", str(self.export)
        )


@pytest.fixture(scope="module")
def grid_study(sweep: Sweep, tmp_path_factory: pytest.TempPathFactory) -> GridStudy:
    return GridStudy(tmp_path_factory.mktemp("study"), sweep)


def test_two_exports_read_as_one_print_what_the_database_they_were_imported_into_prints(
    grid_study: GridStudy,
) -> None:
    imported, exported = grid_study.both("sensitivity", "--recipe", "smoke", "--key", GridStudy.KEY)
    assert exported == imported
    assert "0.001" in exported  # the study's grid point is read, beside the recipe's own runs
    imported, exported = grid_study.both("table", *SMOKE, "--format", "csv")
    assert exported == imported
    # the sweep's runs, in both exports, count once: the table is the sweep's own
    assert exported == _cli("table", *SMOKE, "--format", "csv", "--from-export", str(grid_study.sweep.export))


def test_two_exports_with_the_same_run_done_with_other_returns_are_refused_in_one_line(
    grid_study: GridStudy, tmp_path: Path
) -> None:
    import shutil

    altered = tmp_path / "altered"
    shutil.copytree(grid_study.export, altered)
    lines = (altered / "test_episodes.csv").read_text().splitlines(keepends=True)
    head = lines[0].rstrip("\n").split(",")
    first = lines[1].rstrip("\n").split(",")  # a run of the sweep's (imported first), done in both
    first[head.index("return")] = repr(float(first[head.index("return")]) + 1.0)
    (altered / "test_episodes.csv").write_text("".join([lines[0], ",".join(first) + "\n", *lines[2:]]))
    result = CliRunner().invoke(app, ["table", *SMOKE, "--from-export", str(grid_study.sweep.export),
                                      "--from-export", str(altered)])  # fmt: skip
    assert result.exit_code == 2, result.output
    assert result.stderr.startswith(f"Error: --from-export {grid_study.sweep.export} and {altered}: run ")
    assert "done in both with different test returns" in result.stderr
    assert result.stderr.count("\n") == 1


@pytest.mark.slow
def test_flyer_state_and_path_figures_from_the_export_equal_the_imported_databases(tmp_path: Path) -> None:
    """The figures that read traces (traces.jsonl in the export): Figures 1 and the flight paths."""
    (tmp_path / "flyer").mkdir()
    sweep = Sweep(tmp_path / "flyer", ("DQN", "DQN-LQR-IA"), "flyer")
    a, b = tmp_path / "db", tmp_path / "export"
    _cli("--db", sweep.imported, "figures", "--recipe", "smoke", "--out", str(a), "--seed", "1")
    _cli("figures", "--recipe", "smoke", "--out", str(b), "--seed", "1", "--from-export", str(sweep.export))
    pngs = sorted(p.name for p in a.glob("*.png"))
    assert pngs == ["flyer_path.png", "flyer_state_dqn.png", "learning_curves.png"]
    assert pngs == sorted(p.name for p in b.glob("*.png"))
    for name in pngs:
        assert (a / name).read_bytes() == (b / name).read_bytes(), name


def _page(*args: str) -> subprocess.CompletedProcess[str]:
    script = Path(__file__).resolve().parents[1] / "bench" / "reproduction_page.py"
    return subprocess.run([sys.executable, str(script), *args], capture_output=True, text=True)


def test_the_reproduction_page_from_the_export_alone(sweep: Sweep, tmp_path: Path) -> None:
    (sweep.export / "recipe.json").write_text(json.dumps(load_recipe("smoke").to_dict()))
    figures = tmp_path / "figs"
    out = _page(str(sweep.export), "--figures", str(figures), "--link", "figs", "--resamples", "20")
    assert out.returncode == 0, out.stderr
    assert "**4 of the 180 runs are in**" in out.stdout  # 2 variants x 2 seeds (seed 2 is only queued)
    assert "| pendulum swing-up | 4 of 60 | 0 | 2 | 10 |" in out.stdout
    assert sorted(p.name for p in figures.iterdir()) == [
        "learning_curves_pendulum.png",
        "rise_threshold_pendulum.png",
    ]
    assert "![pendulum swing-up: learning curves](figs/learning_curves_pendulum.png)" in out.stdout
    assert "## The campaign's grids\n\nNo grid run is in yet" in out.stdout  # the sweep queued no grid
    assert "## The capture box in the last test\n\nNo capture run" in out.stdout  # DQN and DDPG only
    # the table beside the paper is `table`'s: the DQN end cell as `table --format csv` gives it
    csv_out = _cli("table", *SMOKE, "--format", "csv", "--from-export", str(sweep.export))
    dqn = next(line for line in csv_out.splitlines() if line.startswith("DQN,pendulum,"))
    mean, ci = format_mean_ci(*(float(x) for x in dqn.split(",")[4:6]))
    row = next(line for line in out.stdout.splitlines() if line.startswith("| DQN | 2 |"))
    assert row.split(" | ")[5].replace("**", "") == f"{mean} ± {ci}"


def test_the_reproduction_page_shows_each_grid_as_sensitivity_prints_it_at_the_grids_seeds(
    tmp_path: Path,
) -> None:
    """A campaign-like export: DDPG's own runs at seeds 0-2 and a grid point at seeds 0-1 (a grid with
    fewer seeds than the table's cell): the page's table for the key is ``sensitivity --from-export
    --key K --seeds 0,1``, the recipe's row read at the grid's seeds only."""
    db, export = f"sqlite:///{tmp_path / 'grid.db'}", tmp_path / "export"
    key = "pendulum.protocol.ddpg_target_interval"
    base = ["--db", db, "queue", "--recipe", "smoke", "--variant", "DDPG", "--env", "pendulum"]
    _cli(*base, "--seeds", "0-2")
    _cli(*base, "--seeds", "0-1", "--grid", f"{key}=10")
    _cli("--db", db, "work", "-j", "1", "--checkpoint-dir", str(tmp_path / "ckpt"))
    _cli("--db", db, "export", str(export))
    (export / "recipe.json").write_text(json.dumps(load_recipe("smoke").to_dict()))
    out = _page(str(export), "--resamples", "20")
    assert out.returncode == 0, out.stderr
    section = out.stdout.split("## The campaign's grids\n")[1].split("\n## ")[0]
    printed = _cli("sensitivity", "--recipe", "smoke", "--from-export", str(export), "--key", key,
                   "--seeds", "0,1")  # fmt: skip
    assert f"#### `{key}`, seeds 0,1\n\n{printed}" in section
    rows = [line for line in printed.splitlines() if line.startswith("| DDPG |")]
    assert [row.split(" | ")[2:4] for row in rows] == [["10", "2"], ["50 (recipe)", "2"]]
    every_seed = _cli("sensitivity", "--recipe", "smoke", "--from-export", str(export), "--key", key)
    assert "| 50 (recipe) | 3 |" in every_seed and every_seed not in section


def test_the_reproduction_page_of_a_directory_that_is_not_an_export_is_a_one_line_error(
    tmp_path: Path,
) -> None:
    out = _page(str(tmp_path / "nowhere"))  # the page reads the export as --from-export does
    assert out.returncode == 2
    missing = tmp_path / "nowhere"
    assert (
        out.stderr
        == f"Error: --from-export {missing}: not a directory (give one that lqrrepro export wrote)\n"
    )

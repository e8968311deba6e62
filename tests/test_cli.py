"""The CLI wires downward: importing it, --help and --version load none of the heavy libraries."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

HEAVY = ("torch", "matplotlib", "pandas", "scipy")

PROBE = """
import json, sys
from lqrrepro.cli import main
heavy = json.loads(sys.argv[2])
sys.argv = ["lqrrepro", *json.loads(sys.argv[1])]
try:
    main()
except SystemExit as e:
    code = e.code
else:
    code = 0
print(json.dumps({"code": code, "loaded": [m for m in heavy if m in sys.modules]}))
"""


@pytest.mark.parametrize(
    ("argv", "expect"),
    [([], "Usage: lqrrepro"), (["--help"], "Usage: lqrrepro"), (["--version"], "lqrrepro 0.")],
)
def test_help_and_version_import_none_of_torch_matplotlib_pandas_scipy(argv, expect):
    out = subprocess.run(
        [sys.executable, "-c", PROBE, json.dumps(argv), json.dumps(HEAVY)],
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    ).stdout
    printed, report = out.rsplit("\n", 2)[0], json.loads(out.strip().splitlines()[-1])
    assert expect in printed
    assert report["loaded"] == []
    assert report["code"] in (0, 2)  # no arguments: the help and exit code 2 (no_args_is_help)


def test_importing_the_cli_loads_no_heavy_library():
    code = "import sys, lqrrepro.cli; print(','.join(m for m in sys.argv[1:] if m in sys.modules))"
    out = subprocess.run(
        [sys.executable, "-c", code, *HEAVY], capture_output=True, text=True, timeout=120, check=True
    )
    assert out.stdout.strip() == ""


def test_help_lists_the_commands_in_the_order_of_a_sweep():
    from typer.testing import CliRunner

    from lqrrepro.cli import _NAMES, COMMANDS, app

    result = CliRunner().invoke(app, ["--help"])
    assert result.exit_code == 0
    names = [_NAMES.get(c, c.__name__) for c in COMMANDS]  # import_runs is "import"
    listed = [
        line.split()[1] for line in result.output.splitlines() if line.startswith("│ ") and line[2] != " "
    ]
    listed = [name for name in listed if name in names]
    assert listed == names
    assert names[:3] == ["queue", "work", "status"]


def test_the_cohort_loop_and_the_embeddings_do_not_import_each_other():
    import ast
    from pathlib import Path

    import lqrrepro.learn

    learn = Path(lqrrepro.learn.__file__).parent

    def imported(name: str) -> set[str]:
        tree = ast.parse((learn / f"{name}.py").read_text())
        out = set()
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.module:
                out |= {node.module, *(f"{node.module}.{a.name}" for a in node.names)}
            elif isinstance(node, ast.Import):
                out |= {a.name for a in node.names}
        return out

    assert not {m for m in imported("cohort") if m.endswith("embed")}
    assert not {m for m in imported("embed") if m.endswith("cohort")}


@pytest.mark.parametrize(
    ("override", "message"),
    [
        (
            "pendulum.protocol.discrete_steps=[3,3]",
            "pendulum.protocol.discrete_steps must have 1 entry (one per action dimension), found [3, 3]",
        ),
        ("pendulum.protocol.learning_episodes=-3", "pendulum.protocol.learning_episodes must be >= 0"),
        (
            "pendulum.protocol.learning_steps=100",
            "pendulum.protocol sets both learning_episodes (910) and learning_steps (100); set one of them",
        ),
    ],
)
def test_a_recipe_error_the_types_cannot_catch_is_one_line_and_exit_2(override, message):
    from typer.testing import CliRunner

    from lqrrepro.cli import app

    result = CliRunner().invoke(app, ["run", "DQN", "pendulum", "--set", override])
    assert result.exit_code == 2
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("Error: ") and message in lines[0]


def _one_line_error(args: list[str], message: str) -> None:
    from typer.testing import CliRunner

    from lqrrepro.cli import app

    result = CliRunner().invoke(app, args)
    assert result.exit_code == 2, result.output
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("Error: ") and message in lines[0], result.output


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--episodes", "-3"], "--episodes -3: the run length must be a positive integer"),
        (["--episodes", "0"], "--episodes 0: the run length must be a positive integer"),
        (["--steps", "-1"], "--steps -1: the run length must be a positive integer"),
        (["--out", "/dev/null/x.jsonl"], "--out /dev/null/x.jsonl: /dev/null is a file, not a directory"),
        (["--out", "."], "--out .: is a directory; give a file for the records"),
        (["--checkpoint-dir", "/dev/null/c"], "--checkpoint-dir /dev/null/c: cannot make the directory"),
        (["--device", "tpu"], "--device 'tpu' is not a torch device; use cpu, cuda or cuda:N"),
    ],
)
def test_run_refuses_a_bad_length_or_path_before_it_starts(args, message):
    # one line and exit 2, no progress bar: nothing trained
    _one_line_error(["run", "DQN", "pendulum", "--seeds", "0", *args], message)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["export", "/dev/null/x"], "export /dev/null/x: cannot make the directory /dev/null/x (Not a"),
        (["export", "{db}"], "export {db}: {db} is a file, not a directory"),
        (["work", "--checkpoint-dir", "/dev/null/c"], "--checkpoint-dir /dev/null/c: cannot make the"),
        (["figures", "--recipe", "smoke", "--out", "/dev/null/f"], "--out /dev/null/f: cannot make the"),
        (["import", "/dev/null/x"], "/dev/null/x is not a directory"),
    ],
)  # fmt: skip
def test_a_path_that_cannot_be_a_directory_is_one_line_and_exit_2(tmp_path, args, message):
    from typer.testing import CliRunner

    from lqrrepro.cli import app
    from lqrrepro.store.frames import runs_frame

    db = tmp_path / "p.db"
    url = f"sqlite:///{db}"
    queued = CliRunner().invoke(app, ["--db", url, "queue", "--recipe", "smoke", "--variant", "DQN"])
    assert queued.exit_code == 0, queued.output
    args = [a.format(db=db) for a in args]
    _one_line_error(["--db", url, *args], message.format(db=db))
    runs = runs_frame(url)
    assert set(runs["state"]) == {"queued"} and set(runs["attempts"]) == {0}, "nothing claimed or lost"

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

    from lqrrepro.cli import COMMANDS, app

    result = CliRunner().invoke(app, ["--help"])
    assert result.exit_code == 0
    names = [c.__name__ for c in COMMANDS]
    positions = [result.output.index(f" {name} ") for name in names]
    assert positions == sorted(positions)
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

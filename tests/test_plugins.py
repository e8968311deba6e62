"""Bad task plug-ins: each is one line on stderr, exit 2, and the database is left as it was.

Each case is a real distribution on disk (a module and a ``*.dist-info`` with ``entry_points.txt``) on the
PYTHONPATH of a real ``lqrrepro`` process, so ``importlib.metadata`` finds it as it finds an installed one.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PAPER = (ROOT / "recipes" / "paper.toml").read_text()
PENDULUM_SECTION = PAPER[PAPER.index("[pendulum]") : PAPER.index("[cartpole]")]

MODULE = """
import numpy as np
from lqrrepro.envs.base import StepResult, Task
from lqrrepro.envs.pendulum import PendulumTask


class NotATask:
    name = "notatask"


class NoStep(Task):
    name = "nostep"


class BadStep(PendulumTask):
    name = "badstep"
    gym_id = "lqrrepro/BadStep-v0"

    def step(self, state, action):
        result = super().step(state, action)
        return StepResult(result.next_state, result.reward[:, None], result.terminated)  # (S, 1) rewards


class Twin(PendulumTask):
    gym_id = "lqrrepro/Twin-v0"
"""


def plugin(tmp_path: Path, entry: str, module: str = MODULE) -> dict[str, str]:
    """A distribution ``badplug`` with the entry-point line ``entry``; the environment that finds it."""
    site = tmp_path / "site"
    (site / "badplug-0.0.0.dist-info").mkdir(parents=True)
    (site / "badplug-0.0.0.dist-info" / "METADATA").write_text(
        "Metadata-Version: 2.1\nName: badplug\nVersion: 0.0.0\n"
    )
    (site / "badplug-0.0.0.dist-info" / "entry_points.txt").write_text(f"[lqrrepro.tasks]\n{entry}\n")
    (site / "badplug.py").write_text(module)
    return {**os.environ, "PYTHONPATH": str(site)}


def lqrrepro(env: dict[str, str], *args: str) -> subprocess.CompletedProcess[str]:
    code = "from lqrrepro.cli import main; main()"
    return subprocess.run(
        [sys.executable, "-c", code, *args], capture_output=True, text=True, env=env, cwd=ROOT
    )


@pytest.fixture(scope="module")
def stored(tmp_path_factory: pytest.TempPathFactory) -> tuple[str, Path, bytes]:
    """A database with one queued run, and its bytes."""
    path = tmp_path_factory.mktemp("db") / "runs.db"
    url = f"sqlite:///{path}"
    res = lqrrepro(dict(os.environ), "--db", url, "queue", "--recipe", "smoke", "--variant", "DQN", "--env",
                   "pendulum", "--seeds", "0")  # fmt: skip
    assert res.returncode == 0, res.stderr
    return url, path, path.read_bytes()


BROKEN = [
    (
        "gone = badplug_missing:Task",
        "'gone' (badplug_missing:Task from badplug): does not import: ModuleNotFound",
    ),
    ("notatask = badplug:NotATask", "is not a subclass of lqrrepro.envs.base.Task"),
    ("nostep = badplug:NoStep", "NoStep does not implement"),
    ("pendulum = badplug:Twin", "the name 'pendulum' is already registered by task plug-in 'pendulum'"),
    ("dqn = badplug:Twin", "'dqn' is a shared recipe section"),
    ("twin = badplug:Twin", "the class's name is 'pendulum'; the entry point's name must match"),
]


@pytest.mark.parametrize(("entry", "message"), BROKEN, ids=[e.split(" ")[0] for e, _ in BROKEN])
def test_a_broken_plugin_is_one_line_exit_2_and_nothing_stored(tmp_path, stored, entry, message):
    url, path, before = stored
    res = lqrrepro(plugin(tmp_path, entry), "--db", url, "queue", "--recipe", "smoke", "--all")
    assert res.returncode == 2, res.stdout + res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], res.stderr
    assert path.read_bytes() == before


def test_a_step_of_the_wrong_shape_is_caught_before_the_store(tmp_path, stored):
    url, path, before = stored
    recipe = tmp_path / "badstep.toml"
    recipe.write_text(
        'extends = "paper"\nname = "badstep"\n[sweep]\nenvs = ["badstep"]\n\n'
        + PENDULUM_SECTION.replace("[pendulum", "[badstep")
    )
    env = plugin(tmp_path, "badstep = badplug:BadStep")
    for args in (
        ["queue", "--recipe", str(recipe), "--all"],
        ["rollout", "badstep", "--recipe", str(recipe)],
    ):
        res = lqrrepro(env, "--db", url, *args)
        assert res.returncode == 2, res.stdout + res.stderr
        assert (
            res.stderr.strip() == "Error: task 'badstep': step(...).reward must have shape (2,), found (2, 1)"
        )
    assert path.read_bytes() == before


def test_a_recipe_key_the_task_config_lacks_names_the_key(tmp_path, stored):
    url, path, before = stored
    recipe = ROOT / "examples" / "acrobot" / "acrobot.toml"
    res = lqrrepro(dict(os.environ), "--db", url, "queue", "--recipe", str(recipe), "--all", "--set",
                   "acrobot.link_length=2")  # fmt: skip
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "unknown key 'acrobot.link_length'; valid keys here: action_max" in lines[0]
    assert path.read_bytes() == before

"""The worked plug-in example, examples/acrobot: registered, its dynamics, its LQR, its CLI, its sweep.

``make setup`` installs it (editable) beside lqrrepro; these tests fail, not skip, where it is missing.
"""

from __future__ import annotations

import json
import subprocess
import sys
from importlib.metadata import entry_points
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg

from lqrrepro.control.lqr import known_model_lqr, lqr_action
from lqrrepro.envs import make_task
from lqrrepro.envs.registry import ENTRY_POINT_GROUP
from lqrrepro.learn.variants import VARIANTS
from lqrrepro.recipe import load_recipe

ROOT = Path(__file__).resolve().parent.parent
RECIPE = ROOT / "examples" / "acrobot" / "acrobot.toml"
SMOKE = ["--set", "acrobot.steps_per_episode=10"]
"a smoke length: 10 steps per episode"


def cli(*args: str, db: str | None = None) -> subprocess.CompletedProcess[str]:
    pre = ["--db", db] if db else []
    code = "from lqrrepro.cli import main; main()"
    return subprocess.run(
        [sys.executable, "-c", code, *pre, *args], capture_output=True, text=True, cwd=ROOT, timeout=300
    )


@pytest.fixture(scope="module")
def task():
    return make_task(load_recipe(RECIPE), "acrobot")


def test_the_entry_point_group_lists_the_paper_tasks_and_the_acrobot():
    eps = {ep.name: ep.value for ep in entry_points(group=ENTRY_POINT_GROUP)}
    assert eps == {
        "pendulum": "lqrrepro.envs.pendulum:PendulumTask",
        "cartpole": "lqrrepro.envs.cartpole:CartPoleTask",
        "flyer": "lqrrepro.envs.flyer:FlyerTask",
        "acrobot": "lqrrepro_acrobot:AcrobotTask",
    }, "examples/acrobot is not installed: make setup installs it (pip install -e examples/acrobot)"


def test_dynamics_are_gymnasiums_book_acrobot(task):
    from gymnasium.envs.classic_control.acrobot import AcrobotEnv

    gym = AcrobotEnv()
    assert gym.book_or_nips == "book"
    rng = np.random.default_rng(7)
    states = rng.uniform([-np.pi, -np.pi, -4, -9], [np.pi, np.pi, 4, 9], (20, 4))
    torques = rng.uniform(-1, 1, 20)
    ours = task.state_derivative(states, torques[:, None])
    theirs = np.array([gym._dsdt(np.append(s, a))[:4] for s, a in zip(states, torques, strict=True)])
    np.testing.assert_allclose(ours, theirs, rtol=1e-12, atol=1e-12)


def test_known_model_gain_matches_one_derived_by_hand(task):
    """lqrrepro's LQR (central differences of its RK4 step, then DARE) against the Lagrangian's
    linearisation at the top, discretised exactly (zero-order hold), and scipy's DARE."""
    from lqrrepro_acrobot import SUTTON_BARTO as c

    # M(q) q'' + dV/dq = [0, tau]; at the top (th1 = pi, th2 = 0) with cos th2 = 1:
    M = np.array(
        [
            [c.m1 * c.lc1**2 + c.m2 * (c.l1**2 + c.lc2**2 + 2 * c.l1 * c.lc2) + c.I1 + c.I2,
             c.m2 * (c.lc2**2 + c.l1 * c.lc2) + c.I2],
            [c.m2 * (c.lc2**2 + c.l1 * c.lc2) + c.I2, c.m2 * c.lc2**2 + c.I2],
        ]
    )  # fmt: skip
    # V = -g ((m1 lc1 + m2 l1) cos th1 + m2 lc2 cos(th1 + th2)); its Hessian at the top:
    H = -c.g * np.array(
        [[c.m1 * c.lc1 + c.m2 * c.l1 + c.m2 * c.lc2, c.m2 * c.lc2], [c.m2 * c.lc2, c.m2 * c.lc2]]
    )
    Minv = np.linalg.inv(M)
    Ac = np.block([[np.zeros((2, 2)), np.eye(2)], [-Minv @ H, np.zeros((2, 2))]])
    Bc = np.concatenate([np.zeros(2), Minv @ [0.0, 1.0]])[:, None]
    dt = task.control_step
    zoh = scipy.linalg.expm(np.block([[Ac, Bc], [np.zeros((1, 5))]]) * dt)
    Ad, Bd = zoh[:4, :4], zoh[:4, 4:]
    Q, R = np.diag(task.config.lqr.Q), np.diag(task.config.lqr.R)
    X = scipy.linalg.solve_discrete_are(Ad, Bd, Q, R)
    gain = np.linalg.solve(Bd.T @ X @ Bd + R, Bd.T @ X @ Ad)  # u = gain (goal - obs)

    lqr = known_model_lqr(task)
    np.testing.assert_allclose(lqr.A, Ad, atol=1e-6)
    np.testing.assert_allclose(lqr.B, Bd, atol=1e-6)
    np.testing.assert_allclose(lqr.K, gain, rtol=1e-4)
    np.testing.assert_allclose(lqr.u_ff, 0.0, atol=1e-9)  # the top is an equilibrium at zero torque


def test_the_lqr_holds_most_starts_in_the_capture_box(task):
    lqr = known_model_lqr(task)
    rng = np.random.default_rng(0)
    obs = task.goal_obs + rng.uniform(-1, 1, (200, 4)) * task.capture_half_width
    assert task.in_capture(obs).all()
    state = task.state_from_obs(obs)
    for _ in range(task.steps_per_episode):
        u = lqr_action(lqr.K, lqr.u_ff, task.goal_obs, task.observe(state), task.action_low, task.action_high)
        state = task.step(state, u).next_state
    held = np.abs(task.observe(state) - task.goal_obs).max(axis=1) < 1e-2
    assert held.mean() >= 0.9


def test_learning_starts_come_from_each_seeds_generator(task):
    a = task.learning_start([np.random.default_rng(1), np.random.default_rng(2)])
    b = task.learning_start([np.random.default_rng(1), np.random.default_rng(3)])
    np.testing.assert_array_equal(a[0], b[0])
    assert not np.array_equal(a[1], b[1])
    assert np.abs(a).max() <= task.config.start_noise
    np.testing.assert_array_equal(task.test_start(3), 0.0)


def test_rollout_prints_the_known_model_lqr(task):
    res = cli("rollout", "acrobot", "--recipe", str(RECIPE), "--controller", "lqr", "--json")
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout)
    assert out["env"] == "acrobot" and out["steps"] == task.steps_per_episode
    np.testing.assert_allclose(out["gain"], known_model_lqr(task).K)


def test_run_dqn_lqr_ia_on_two_seeds(tmp_path):
    out = tmp_path / "runs.jsonl"
    res = cli(
        "run", "DQN-LQR-IA", "acrobot", "--recipe", str(RECIPE), "--seeds", "0-1", "--episodes", "2", *SMOKE,
        "--out", str(out), "--quiet",
    )  # fmt: skip
    assert res.returncode == 0, res.stderr
    records = [json.loads(line) for line in out.read_text().splitlines()]
    assert {r["seed"] for r in records} == {0, 1} and {r["env"] for r in records} == {"acrobot"}


def _sweep(tmp_path: Path, variants: list[str]) -> tuple[str, subprocess.CompletedProcess[str], Path]:
    """queue, work, status, table, figures of ``variants`` on the acrobot, one seed, two 10-step episodes."""
    db = f"sqlite:///{tmp_path / 'acrobot.db'}"
    recipe = tmp_path / "smoke.toml"
    recipe.write_text(
        f'extends = "{RECIPE}"\nname = "acrobot-smoke"\n'
        f"[sweep]\nseeds = 1\nvariants = {json.dumps(variants)}\n"
        "[acrobot]\nsteps_per_episode = 10\n[acrobot.protocol]\nlearning_episodes = 2\n"
        "[protocol]\ntest_interval = 1\n"
    )
    queued = cli("queue", "--all", "--recipe", str(recipe), db=db)
    assert queued.returncode == 0, queued.stderr
    worked = cli("work", "-j", "1", db=db)
    assert worked.returncode == 0, worked.stderr
    status = cli("status", "--runs", "--env", "acrobot", db=db)
    assert status.returncode == 0 and "acrobot" in status.stdout, status.stderr
    table = cli("table", "--recipe", str(recipe), "--format", "markdown", db=db)
    assert table.returncode == 0, table.stderr
    figures = cli("figures", "--recipe", str(recipe), "--out", str(tmp_path / "figures"), db=db)
    assert figures.returncode == 0, figures.stderr
    return db, table, tmp_path / "figures"


def _check_sweep(table: subprocess.CompletedProcess[str], figures: Path, variants: list[str]) -> None:
    assert "acrobot swing-up" in table.stdout  # the column, by the task's title
    assert "-4000" in table.stdout or "−4000" in table.stdout  # its threshold, in the caption
    for v in variants:
        assert f"| {v} |" in table.stdout
    assert (figures / "learning_curves.pdf").stat().st_size > 0


def test_queue_work_table_figures_for_two_variants(tmp_path):
    variants = ["DQN-LQR-IA", "DDPG-LQR-LD"]
    _, table, figures = _sweep(tmp_path, variants)
    _check_sweep(table, figures, variants)


@pytest.mark.slow
def test_queue_work_table_figures_for_all_twelve_variants(tmp_path):
    variants = list(VARIANTS)
    assert len(variants) == 12
    _, table, figures = _sweep(tmp_path, variants)
    _check_sweep(table, figures, variants)


@pytest.mark.parametrize(
    ("command", "message"),
    [("run", "cannot use the abstract LQR action"), ("queue", "no variant 'DDPG-LQR-A'")],
)
def test_ddpg_lqr_a_is_refused_as_on_the_paper_tasks(tmp_path, command, message):
    args = ["--seeds", "0", "--episodes", "1"] if command == "run" else ["--env", "acrobot", "--seeds", "0"]
    if command == "queue":
        args = ["--variant", "DDPG-LQR-A", *args]
    head = ["run", "DDPG-LQR-A", "acrobot"] if command == "run" else ["queue"]
    db = tmp_path / "none.db"
    res = cli(*head, "--recipe", str(RECIPE), *args, db=f"sqlite:///{db}")
    assert res.returncode == 2 and len(res.stderr.strip().splitlines()) == 1, res.stderr
    assert message in res.stderr and not db.exists()


def test_the_study_recipe_runs_four_of_the_example_recipes_own_runs() -> None:
    from lqrrepro.recipe import load_recipe

    study = load_recipe(str(RECIPE.with_name("acrobot-study.toml")))
    example = load_recipe(str(RECIPE))
    assert study.sweep.variants == ("DQN", "DQN-LQR-IA", "DDPG", "DDPG-LQR-IA")
    assert study.sweep.envs == ("acrobot",)
    for v in study.sweep.variants:  # the sweep section is not in a run's key: the same runs
        assert study.run_key(v, "acrobot", 2) == example.run_key(v, "acrobot", 2)

"""``work --variant/--env/--seeds/--recipe [--then-rest]``: which queued runs a worker pool claims, in which
order. On a real SQLite file and a real PostgreSQL server (the claims), and real ``lqrrepro work`` worker
processes (the command).

* restricted: only the selected runs are claimed, counted and priced, and the pool exits when they are done;
* with ``--then-rest``: the selected runs first, then the rest of the queue in queue order;
* either way a partly done run goes before a fresh one, with ``--then-rest`` also one outside the selection;
* the one-line errors, with nothing written.
"""

from __future__ import annotations

import re
from pathlib import Path

from typer.testing import CliRunner

from lqrrepro.cli import app
from lqrrepro.store import ClaimScope, RunFilter, RunSpec, Store
from lqrrepro.store.frames import runs_frame
from tests.test_store_claims import PROV, Rec


def two_cells() -> list[RunSpec]:
    """DQN seeds 0-2 (runs 1-3, queued first), then DDPG seeds 0-2 (runs 4-6)."""
    return [
        RunSpec(
            run_key=f"{variant}-{seed}",
            cohort_key=variant,
            recipe_name="test",
            recipe_content="{}",
            variant=variant,
            env="pendulum",
            seed=seed,
            max_attempts=3,
        )
        for variant in ("DQN", "DDPG")
        for seed in range(3)
    ]


def take(store: Store, scope: ClaimScope | None, size: int = 3) -> list[str]:
    c = store.claim(worker="w", host="h", cohort_size=size, lease_s=300.0, provenance=PROV, scope=scope)
    return [] if c is None else [f"{c.variant}-{r.seed}" for r in c.runs]


def listed(store: Store, scope: ClaimScope, size: int = 3) -> list[list[str]]:
    return [[f"{c.variant}-{r.seed}" for r in c.runs] for c in store.claimable_cohorts(size, scope=scope)]


def test_a_restricted_scope_claims_counts_and_prices_only_the_selection(any_db_url: str) -> None:
    ddpg = ClaimScope(RunFilter(variants=("DDPG",)))
    seed_2 = ClaimScope(RunFilter(seeds=(2,)))
    with Store.open(any_db_url) as store:
        store.queue(two_cells())
        assert listed(store, ddpg) == [["DDPG-0", "DDPG-1", "DDPG-2"]]
        assert listed(store, seed_2) == [["DQN-2"], ["DDPG-2"]]
        assert store.work_left(ddpg) == (3, 0) and store.work_left() == (6, 0)
        assert take(store, ddpg, size=2) == ["DDPG-0", "DDPG-1"]
        assert store.work_left(ddpg) == (1, 2), "the claimed two run under a live lease"
        assert take(store, seed_2) == ["DQN-2"], "not DQN-0 or DQN-1, though first in the queue"
        assert take(store, seed_2) == ["DDPG-2"]
        assert take(store, seed_2) == [] and take(store, ddpg) == []
        assert store.work_left(ddpg) == (0, 3)
        assert take(store, None) == ["DQN-0", "DQN-1"], "the rest is still there for an unscoped worker"


def test_then_rest_takes_the_selection_first_and_a_partly_done_run_before_both(any_db_url: str) -> None:
    first_ddpg = ClaimScope(RunFilter(variants=("DDPG",)), then_rest=True)
    with Store.open(any_db_url) as store:
        store.queue(two_cells())
        assert listed(store, first_ddpg) == [["DDPG-0", "DDPG-1", "DDPG-2"], ["DQN-0", "DQN-1", "DQN-2"]]
        assert listed(store, ClaimScope()) == [["DQN-0", "DQN-1", "DQN-2"], ["DDPG-0", "DDPG-1", "DDPG-2"]]
        # DQN seed 1 trains a while and is released: it holds sunk work in its checkpoint
        c = store.claim(worker="w", host="h", cohort_size=3, lease_s=300.0, provenance=PROV)
        assert c is not None and c.variant == "DQN"
        dqn_1 = next(r.run_id for r in c.runs if r.seed == 1)
        assert store.write_records(c.token, {dqn_1: [Rec(1, 0, learning_steps=700)]}).accepted == {dqn_1}
        store.release(c.token, [r.run_id for r in c.runs])
        assert listed(store, first_ddpg)[0] == ["DQN-1", "DQN-0", "DQN-2"], "the partly done run first"
        assert listed(store, ClaimScope(RunFilter(variants=("DDPG",)))) == [["DDPG-0", "DDPG-1", "DDPG-2"]]
        assert take(store, first_ddpg, size=1) == ["DQN-1"]
        assert take(store, first_ddpg) == ["DDPG-0", "DDPG-1", "DDPG-2"]
        assert take(store, first_ddpg) == ["DQN-0", "DQN-2"]
        assert take(store, first_ddpg) == []


def test_then_rest_fills_a_cohort_with_room_from_the_same_cell(any_db_url: str) -> None:
    """The campaign's ``--seeds 0-2 --then-rest`` at ``--cohort 3``: a cell whose seed 0 is taken claims seeds
    1-2 with its seed 3 (same cohort key), and the dry run's listing says so before the claim does."""
    seeds_0_2 = ClaimScope(RunFilter(seeds=(0, 1, 2)), then_rest=True)
    specs = [
        RunSpec(run_key=f"DQN-{seed}", cohort_key="DQN", recipe_name="test", recipe_content="{}",
                variant="DQN", env="pendulum", seed=seed, max_attempts=3)
        for seed in range(5)
    ]  # fmt: skip
    with Store.open(any_db_url) as store:
        store.queue(specs)
        assert take(store, None, size=1) == ["DQN-0"]
        assert listed(store, seeds_0_2) == [["DQN-1", "DQN-2", "DQN-3"]], "seed 3 fills the room"
        assert listed(store, ClaimScope(RunFilter(seeds=(0, 1, 2)))) == [["DQN-1", "DQN-2"]]
        assert take(store, seeds_0_2) == ["DQN-1", "DQN-2", "DQN-3"]
        assert take(store, seeds_0_2) == ["DQN-4"]


def _invoke(url: str, *args: str) -> str:
    res = CliRunner().invoke(app, ["--db", url, *args])
    assert res.exit_code == 0, res.output
    return res.output


def test_work_restricted_to_a_variant_trains_it_only_and_then_rest_orders_the_rest(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'scope.db'}"
    ckpt = str(tmp_path / "ckpt")
    _invoke(url, "queue", "--recipe", "smoke", "--variant", "DQN", "--variant", "DDPG", "--env", "pendulum",
            "--seeds", "0-1")  # fmt: skip
    out = _invoke(url, "work", "-j", "2", "--cohort", "2", "--checkpoint-dir", ckpt, "--variant", "DDPG")
    runs = runs_frame(url).set_index(["variant", "seed"])["state"]
    assert runs.to_dict() == {("DQN", 0): "queued", ("DQN", 1): "queued", ("DDPG", 0): "done",
                              ("DDPG", 1): "done"}, out  # fmt: skip
    assert "2 done, 0 failed, 0 queued, 0 running, 0 cancelled (of the selected runs)" in out, out
    # the DQN seeds one at a time, seed 1 first though queued after seed 0
    plan = _invoke(url, "work", "--cohort", "1", "--dry-run", "--calibrate-s", "0", "--checkpoint-dir", ckpt,
                   "--seeds", "1", "--then-rest")  # fmt: skip
    assert "then the selected runs, then the rest" in plan, plan
    assert re.search(r"1  DQN +pendulum +seeds 1 .*\n +2  DQN +pendulum +seeds 0 ", plan), plan
    out = _invoke(url, "work", "--cohort", "1", "--checkpoint-dir", ckpt, "--seeds", "1", "--then-rest")
    assert "(of the selected runs)" not in out
    runs = runs_frame(url)
    assert set(runs["state"]) == {"done"}, out
    dqn = runs[runs["variant"] == "DQN"].set_index("seed")["started_at"]
    assert dqn[1] < dqn[0], "seed 1 was claimed first"


def test_bad_scopes_are_one_line_errors_and_write_nothing(tmp_path: Path) -> None:
    db = tmp_path / "bad.db"
    url = f"sqlite:///{db}"
    _invoke(url, "queue", "--recipe", "smoke", "--variant", "DQN", "--env", "pendulum", "--seeds", "0")
    before = db.read_bytes()
    for args, message in [
        (["--then-rest"], "--then-rest: nothing selected to go first; add --recipe, --variant, --env or"),
        (["--variant", "DQX"], "there is no variant 'DQX'; known: DQN, DQN-LQR,"),
        (["--env", "moon", "--then-rest"], "'moon'"),
        (["--seeds", "3-1"], "3-1"),
        (["--dry-run", "--then-rest"], "--then-rest: nothing selected"),
    ]:
        res = CliRunner().invoke(app, ["--db", url, "work", *args])
        assert res.exit_code == 2, (args, res.output)
        assert res.output.startswith("Error: ") and res.output.count("\n") == 1, (args, res.output)
        assert message in res.output and "Traceback" not in res.output, (args, res.output)
    assert db.read_bytes() == before, "nothing claimed or written"


def test_the_dry_run_names_the_grid_point_of_a_grid_claim(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'grid.db'}"
    select = ("queue", "--recipe", "smoke", "--variant", "DQN", "--env", "pendulum", "--seeds", "0")
    _invoke(url, *select)
    _invoke(url, *select, "--grid", "dqn.target_interval=5,7")
    plan = _invoke(url, "work", "--dry-run", "--calibrate-s", "0", "--checkpoint-dir", str(tmp_path))
    lines = [line for line in plan.splitlines() if "DQN" in line and "pendulum" in line]
    assert len(lines) == 3, plan
    assert "(" not in lines[0], "the recipe's own run names no grid point"
    assert "seeds 0        (dqn.target_interval=5) 300 of 300 steps left" in lines[1], plan
    assert "(dqn.target_interval=7)" in lines[2], plan

"""``lqrrepro verify`` on real exports: a tiny sweep queued, worked by a real worker and exported here.

The worker trains the runs to their end in cohorts of 2; verify re-runs each from scratch alone (or with
the other sampled seed of its cell) and stops after its K-th test. The first K test returns must come
out bit for bit as the full runs wrote them, the final test of the run included; a return changed in
the export's test_episodes.csv must be reported, with the digits that still agree.
"""

from __future__ import annotations

import csv
import json
import math
import shutil
from pathlib import Path

import pytest
from typer.testing import CliRunner

from lqrrepro.cli import app
from lqrrepro.store import Provenance, Store
from lqrrepro.verify import (
    ExportRun,
    Machine,
    compare_returns,
    export_runs,
    matching_digits,
    sample_runs,
)

EPISODES = 3
"learning episodes per run: a test after each (test_interval 1), so 3 tests, the last one the run's end"
SWEEP = ["--recipe", "smoke", "--variant", "DQN", "--variant", "DDPG", "--env", "pendulum", "--set",
         f"pendulum.protocol.learning_episodes={EPISODES}", "--set", "network.hidden=[16,16]"]  # fmt: skip


def cli(*args: str):
    return CliRunner().invoke(app, list(args))


def ok(*args: str) -> str:
    result = cli(*args)
    assert result.exit_code == 0, result.output
    return result.output


@pytest.fixture(scope="module")
def export(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """DQN and DDPG on the pendulum, seeds 0-1, trained to the end by a real worker (cohorts of 2)."""
    root = tmp_path_factory.mktemp("verify")
    url = f"sqlite:///{root / 'sweep.db'}"
    ok("--db", url, "queue", *SWEEP)
    ok("--db", url, "work", "-j", "1", "--checkpoint-dir", str(root / "ckpt"))
    ok("--db", url, "export", str(root / "export"))
    return root / "export"


def test_every_run_of_a_fresh_export_is_bit_identical_in_every_test_including_the_last(export: Path) -> None:
    runs = export_runs(export)
    assert len(runs) == 4 and all(len(r.returns) == EPISODES for r in runs)
    result = cli("verify", str(export), "--runs", "4", "--tests", str(EPISODES), "--format", "json")
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout)
    by_key = {r.run_key: r for r in runs}
    assert {r["run_key"] for r in report["runs"]} == set(by_key)  # --runs 4 of 4: every run
    for r in report["runs"]:
        assert r["identical"] and r["key_matches"], r
        assert [t["verified"] for t in r["tests"]] == list(by_key[r["run_key"]].returns)
        assert all(t["digits"] == t["of_digits"] > 0 for t in r["tests"])
        assert [m["cpu_isa"] for m in r["exported_on"]] == [report["verified_on"]["cpu_isa"]]  # same machine
    assert report["identical"] == 4
    assert report["summary"].startswith("4 of 4 runs bit-identical")


def test_the_default_sample_stops_after_the_second_test_and_matches_the_full_runs(export: Path) -> None:
    out = ok("verify", str(export))  # --runs 3 --tests 2: stopped after test 1 of 0, 1, 2
    lines = out.splitlines()
    assert sum("bit-identical, 2 of 2 test returns" in line for line in lines) == 3
    assert "NOT" not in out
    assert lines[-1].startswith("3 of 3 runs bit-identical in their first 2 test returns (exported on ")
    assert any(line.startswith("verified on ") for line in lines)
    sample = sample_runs(export_runs(export), 3, 0)
    assert {r.variant for r in sample} == {"DQN", "DDPG"}  # spread over the algorithms
    for r in sample:
        assert any(line.startswith(f"{r.variant} pendulum seed {r.seed} ") for line in lines)


def _tamper(path: Path, run_key: str, test_index: int) -> tuple[str, str]:
    """Change the last digit of one test return in test_episodes.csv; -> (old text, new text)."""
    with path.open(newline="") as f:
        rows = list(csv.reader(f))
    header = rows[0]
    key, index, ret = header.index("run_key"), header.index("test_index"), header.index("return")
    for row in rows[1:]:
        if row[key] == run_key and int(row[index]) == test_index:
            old = row[ret]
            mantissa, e, exponent = old.partition("e")
            last = int(mantissa[-1])
            row[ret] = mantissa[:-1] + str(last - 1 if last > 0 else last + 1) + e + exponent
            new = row[ret]
            break
    else:
        raise AssertionError(f"no test {test_index} of run {run_key}")
    with path.open("w", newline="") as f:
        csv.writer(f).writerows(rows)
    return old, new


def test_a_return_changed_in_its_last_digit_is_reported_with_the_digits_that_agree(
    export: Path, tmp_path: Path
) -> None:
    tampered = tmp_path / "tampered"
    shutil.copytree(export, tampered)
    run = sample_runs(export_runs(tampered), 1, 0)[0]  # what --runs 1 re-runs
    old, new = _tamper(tampered / "test_episodes.csv", run.run_key, 1)
    assert float(old) != float(new)
    sig = len(old.lstrip("-").partition("e")[0].replace(".", "").lstrip("0"))
    result = cli("verify", str(tampered), "--runs", "1", "--format", "json")
    assert result.exit_code == 0, result.output  # it ran: exit 0 whatever matched
    [r] = json.loads(result.stdout)["runs"]
    assert r["run_key"] == run.run_key and not r["identical"]
    t0, t1 = r["tests"]
    assert t0["identical"] and not t1["identical"]
    assert t1["exported"] == float(new) and t1["verified"] == float(old)  # the re-run gives the original
    assert t1["digits"] == sig - 1 == r["min_digits"]
    assert t1["abs_diff"] == abs(float(new) - float(old)) > 0
    assert 0 < t1["rel_diff"] < 1e-12

    text = ok("verify", str(tampered), "--runs", "1", "--quiet")
    assert f"{run.variant} pendulum seed {run.seed} " in text and "NOT bit-identical, 1 of 2" in text
    assert (
        f"test 1: exported {float(new)!r}, verified {float(old)!r} ({sig - 1} of {sig} digits agree)" in text
    )
    assert text.splitlines()[-1].startswith("0 of 1 runs bit-identical")


# ------------------------------------------------------------------------------------------------
# Bad input: a real export of runs whose records were written through the store, no training.


PROV = Provenance(lqrrepro_version="0.test", python_version="3.x", device="cpu", git_commit=None,
                  git_dirty=None, torch_version="2.13.0", numpy_version="2.0")  # fmt: skip
"an attempt of an export older than schema 3: no CPU recorded"


class _Rec:
    def __init__(self, seed: int, i: int) -> None:
        self.seed, self.test_index = seed, i
        self.learning_episodes, self.learning_steps, self.learning_time = i + 1, 100 * (i + 1), 3.0 * (i + 1)
        self.return_, self.steps, self.jerk, self.wall_time = -100.0 / (i + 1), 100, 0.1, 1.0


@pytest.fixture(scope="module")
def untrained_export(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """DQN pendulum seeds 0-1 done with 2 test episodes each; DDPG pendulum queued."""
    root = tmp_path_factory.mktemp("untrained")
    url = f"sqlite:///{root / 'db.sqlite'}"
    ok("--db", url, "queue", *SWEEP)
    with Store.open(url) as store:
        c = store.claim(worker="w:1", host="w", cohort_size=2, lease_s=600, provenance=PROV)
        assert c is not None and c.variant == "DQN"
        store.write_records(c.token, {r.run_id: [_Rec(r.seed, i) for i in range(2)] for r in c.runs})
        store.complete(c.token, [r.run_id for r in c.runs])
    ok("--db", url, "export", str(root / "export"))
    return root / "export"


@pytest.mark.parametrize(
    ("args", "says"),
    [
        (["--runs", "0"], "--runs 0: verify at least one run"),
        (["--tests", "0"], "--tests 0: compare at least one test episode"),
        (["--tests", "3"], "has 2 test episodes in the export; valid for this sample: 1 to 2"),
        (["--variant", "DDPG"], "--variant DDPG: the export has no done run of it; valid: DQN"),
        (["--variant", "DQN-LQRR"], "--variant DQN-LQRR: the export has no done run of it; valid: DQN"),
        (["--env", "flyer"], "--env flyer: the export has no done run of it; valid: pendulum"),
        (["--format", "yaml"], "unknown format 'yaml'; valid: text, json"),
    ],
)
def test_bad_options_are_one_line_errors_naming_the_value_and_what_is_valid(
    untrained_export: Path, args: list[str], says: str
) -> None:
    result = cli("verify", str(untrained_export), *args)
    assert result.exit_code == 2, result.output
    assert says in result.output
    assert "Traceback" not in result.output and len(result.output.strip().splitlines()) == 1


def test_a_missing_directory_or_one_that_is_not_an_export_is_refused(tmp_path: Path) -> None:
    for directory, says in ((tmp_path / "nowhere", "is not a directory"), (tmp_path, "has no manifest.json")):
        result = cli("verify", str(directory))
        assert result.exit_code == 2, result.output
        assert f"{directory}" in result.output and says in result.output
        assert len(result.output.strip().splitlines()) == 1


def test_an_export_without_cpu_columns_says_not_recorded(untrained_export: Path) -> None:
    runs = export_runs(untrained_export)
    assert {r.variant for r in runs} == {"DQN"}  # the queued DDPG runs are not candidates
    assert all(ms == (Machine(None, None, None, "2.13.0"),) for r in runs for ms in r.machines)
    assert runs[0].machines[0][0].short() == "a CPU not recorded"


# ------------------------------------------------------------------------------------------------
# The pure parts: the sample and the comparison.


def _run(variant: str, env: str, seed: int) -> ExportRun:
    return ExportRun(f"{variant}-{env}-{seed}", "r", "{}", variant, env, seed, (0.0,), (1,), ((Machine(),),))


GRID = [_run(v, e, s) for v in ("DQN", "DQN-LQR", "DDPG", "DDPG-LQR")
        for e in ("pendulum", "cartpole", "flyer") for s in range(3)]  # fmt: skip


def test_the_sample_is_spread_over_algorithms_tasks_and_cells_and_fixed_by_its_seed() -> None:
    for seed in range(5):
        sample = sample_runs(GRID, 3, seed)
        assert {r.env for r in sample} == {"pendulum", "cartpole", "flyer"}
        assert {r.algorithm for r in sample} == {"dqn", "ddpg"}
        twelve = sample_runs(GRID, 12, seed)
        assert len({(r.variant, r.env) for r in twelve}) == 12  # every cell before any repeats
        assert sample_runs(list(reversed(GRID)), 3, seed) == sample  # the order of runs.csv does not matter
    assert len({tuple(r.run_key for r in sample_runs(GRID, 3, s)) for s in range(5)}) > 1
    assert len(sample_runs(GRID[:2], 5)) == 2  # fewer runs than asked: all of them


def test_matching_digits_counts_the_leading_digits_of_the_reprs_that_agree() -> None:
    assert matching_digits(-795.5354194412329, -795.5354278957353) == 7
    assert matching_digits(0.3, 0.30000000000000004) == 16  # 0.3 padded: 30000000000000000
    assert matching_digits(1.0, -1.0) == 0 and matching_digits(0.2, 0.19999999999999998) == 0
    assert matching_digits(1e-5, 2e-5) == 0 and matching_digits(math.nan, math.nan) == 0
    same = compare_returns(0, -795.5354194412329, -795.5354194412329)
    assert same.identical and same.digits == same.of_digits == 16 and same.abs_diff == 0.0
    assert compare_returns(0, math.nan, math.nan).identical  # an export stores a NaN return as empty
    assert not compare_returns(0, 0.0, -0.0).identical  # bits, not ==
    differ = compare_returns(1, 2.5, 2.5000000000000004)
    assert (
        not differ.identical and differ.digits == 16 and differ.abs_diff == pytest.approx(4.44e-16, rel=0.01)
    )

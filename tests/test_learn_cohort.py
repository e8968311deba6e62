"""The lockstep cohort: protocol, test episodes, cohort invariance, checkpoints and resume (CLI included)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from learner_helpers import learner_snapshot
from typer.testing import CliRunner

from lqrrepro.cli import app
from lqrrepro.envs import make_task
from lqrrepro.learn.algorithm import new_cohort_state
from lqrrepro.learn.build import make_algorithm
from lqrrepro.learn.cohort import train_cohort
from lqrrepro.learn.evaluate import run_test_episodes
from lqrrepro.learn.sink import ListSink
from lqrrepro.learn.variants import UnknownVariant, parse_variant
from lqrrepro.recipe import load_recipe
from lqrrepro.records import LearnerWarning

torch.set_num_threads(1)

# short episodes and frequent tests, the paper's networks and hyper-parameters otherwise
TINY = [
    "pendulum.steps_per_episode=20",
    "protocol.test_interval=2",
    "protocol.trace_every=2",
    "pendulum.protocol.learning_episodes=5",
    "ddpg.warmup_transitions=30",
]


def tiny(*extra: str):
    return load_recipe("paper", [*TINY, *extra])


def returns(sink: ListSink, seed: int) -> list[float]:
    return [r.return_ for r in sink.records if r.seed == seed]


def test_unknown_variant_lists_the_valid_names():
    with pytest.raises(UnknownVariant, match="valid: DQN, .*DDPG"):
        parse_variant("DQN-LQR-CAPT")
    assert parse_variant("ddpg").name == "DDPG"


@pytest.mark.parametrize("variant", ["DQN", "DDPG"])
def test_protocol_records_learning_time_and_final_test(variant):
    recipe = tiny()
    sink = ListSink()
    result = train_cohort(recipe, variant, "pendulum", [0, 1], sink)
    assert result.finished == {0: True, 1: True}
    recs = [r for r in sink.records if r.seed == 0]
    # tests after learning episodes 2 and 4, and a final one after episode 5
    assert [r.learning_episodes for r in recs] == [2, 4, 5]
    assert [r.test_index for r in recs] == [0, 1, 2]
    for r in recs:
        assert r.learning_steps == 20 * r.learning_episodes
        assert r.learning_time == r.learning_steps * 0.03
        assert r.steps == 20 and np.isfinite(r.return_) and r.jerk >= 0
    assert sorted(sink.traces) == [(0, 1), (0, 2), (1, 1), (1, 2)]  # every 2nd test and the last
    trace = sink.traces[(0, 2)]
    assert len(trace["action"]) == 20 and len(trace["obs"]) == 21
    assert sum(trace["reward"]) == pytest.approx(recs[-1].return_)
    assert returns(sink, 0) != returns(sink, 1)  # seeds differ


def test_test_episode_leaves_every_learner_tensor_and_stream_unchanged():
    recipe = tiny()
    task = make_task(recipe, "pendulum")
    for variant in ("DQN", "DDPG"):
        algo = make_algorithm(recipe, parse_variant(variant), task, "cpu")
        state = new_cohort_state(algo, task, recipe, variant, "pendulum", [0, 1], "cpu")
        before = learner_snapshot(state.learner)
        streams = {k: [g.bit_generator.state for g in v] for k, v in state.rngs.items()}
        nets = algo.test_nets(state.learner, torch.tensor([1]))
        out = run_test_episodes(algo, task, nets, "cpu")
        assert len(out) == 1 and out[0]["steps"] == 20
        after = learner_snapshot(state.learner)
        for k in before:
            assert torch.equal(before[k], after[k]), (variant, k)
        assert streams == {k: [g.bit_generator.state for g in v] for k, v in state.rngs.items()}
        # deterministic: the same networks give the same test episode
        assert run_test_episodes(algo, task, nets, "cpu")[0]["return"] == out[0]["return"]


# bf16 (opt-in, off by default) is slow on CPUs without AMX (about 16 s each on an AMD EPYC): -m slow
BF16 = [pytest.param(v, marks=pytest.mark.slow) for v in ("DQN-bf16", "DDPG-bf16")]


@pytest.mark.parametrize("variant", ["DQN", "DDPG", "DDPG-copy-target", *BF16])
def test_cohort_invariance_seed_7_alone_and_in_a_cohort_of_4(variant, tmp_path):
    recipe = tiny("pendulum.protocol.learning_episodes=4")
    if variant == "DDPG-copy-target":  # the default target start is GRL's blend; the copy must hold too
        variant, recipe = "DDPG", recipe.replace({"ddpg.target_init": "copy"})
    if variant.endswith("-bf16"):  # the opt-in bf16 matrix products keep it too
        variant, recipe = variant[: -len("-bf16")], recipe.replace({"network.matmul_precision": "bf16"})
    alone, together = ListSink(), ListSink()
    train_cohort(recipe, variant, "pendulum", [7], alone, checkpoint_dir=tmp_path / "a")
    train_cohort(recipe, variant, "pendulum", [5, 6, 7, 8], together, checkpoint_dir=tmp_path / "b")
    assert returns(alone, 7) == returns(together, 7)  # bit-identical
    assert [r.jerk for r in alone.records] == [r.jerk for r in together.records if r.seed == 7]
    assert alone.diagnostics[7] == together.diagnostics[7]  # the learning returns included
    assert len(alone.diagnostics[7]["learning_returns"]) == 4
    name = f"{recipe.run_key(variant, 'pendulum', 7)}.pt"
    a = torch.load(tmp_path / "a" / name, weights_only=True)
    b = torch.load(tmp_path / "b" / name, weights_only=True)
    for k in a["learner"]:
        assert torch.equal(a["learner"][k], b["learner"][k]), k
    assert a["rng"] == b["rng"]


@pytest.mark.parametrize("variant", ["DQN", "DDPG", *BF16])  # DDPG: GRL's target start
def test_stop_mid_episode_and_resume_in_another_cohort_is_bit_identical(variant, tmp_path):
    recipe = tiny()
    if variant.endswith("-bf16"):
        variant, recipe = variant[: -len("-bf16")], recipe.replace({"network.matmul_precision": "bf16"})
    reference = ListSink()
    train_cohort(recipe, variant, "pendulum", [0, 1, 2], reference)
    calls = {"n": 0}

    def stop_after_33_steps() -> bool:
        calls["n"] += 1
        return calls["n"] > 33  # mid-episode (20 steps per episode)

    first = ListSink()
    r1 = train_cohort(
        recipe,
        variant,
        "pendulum",
        [0, 1, 2],
        first,
        checkpoint_dir=tmp_path,
        should_stop=stop_after_33_steps,
    )
    assert r1.finished == {0: False, 1: False, 2: False}
    # resume seed 1 alone and seeds 0, 2 together with a fresh seed 3
    second, third = ListSink(), ListSink()
    r2 = train_cohort(recipe, variant, "pendulum", [1], second, checkpoint_dir=tmp_path)
    r3 = train_cohort(recipe, variant, "pendulum", [3, 0, 2], third, checkpoint_dir=tmp_path)
    assert r2.resumed == {1: True} and r3.resumed == {3: False, 0: True, 2: True}
    for seed in (0, 1, 2):
        got = returns(first, seed) + returns(second, seed) + returns(third, seed)
        assert got == returns(reference, seed)
        # the learning episode cut mid-way keeps its sum across the checkpoint
        resumed = (second if seed == 1 else third).diagnostics[seed]
        assert resumed["learning_returns"] == reference.diagnostics[seed]["learning_returns"]
    # a finished run is not trained again
    again = ListSink()
    r4 = train_cohort(recipe, variant, "pendulum", [1], again, checkpoint_dir=tmp_path)
    assert r4.finished == {1: True} and again.records == []


def test_a_learning_episodes_return_is_its_rewards_summed_as_a_test_episodes_is() -> None:
    """With no exploration and no update, a pendulum learning episode (it starts where a test does) is the
    greedy rollout a test episode is: its logged return is that test's, to the 6 digits it keeps."""
    recipe = tiny("dqn.epsilon=0.0", "dqn.warmup_transitions=100000", "protocol.test_interval=1")
    sink = ListSink()
    train_cohort(recipe, "DQN", "pendulum", [3], sink)
    learned = sink.diagnostics[3]["learning_returns"]
    tests = returns(sink, 3)
    assert len(learned) == 5 and len(tests) == 5 and len(set(tests)) == 1  # nothing learnt: all the same
    assert learned == pytest.approx([tests[0]] * 5, rel=1e-6, abs=0)
    assert sink.diagnostics[3]["learning_episode_steps"] == [20] * 5
    # acting at random, the learning episodes differ from each other (the greedy tests do not)
    explored = ListSink()
    train_cohort(tiny("dqn.epsilon=1.0", "dqn.warmup_transitions=100000"), "DQN", "pendulum", [3], explored)
    assert len(set(explored.diagnostics[3]["learning_returns"])) == 5


def test_a_checkpoint_without_the_running_learning_return_resumes_with_that_episode_unknown(tmp_path):
    """Checkpoints written before the learning returns were kept lack the running sum: the run resumes
    bit for bit, and only the episode it was in (and those before) are logged as unknown."""
    recipe = tiny()
    reference = ListSink()
    train_cohort(recipe, "DQN", "pendulum", [0], reference)
    calls = {"n": 0}

    def stop_after_33_steps() -> bool:
        calls["n"] += 1
        return calls["n"] > 33

    train_cohort(recipe, "DQN", "pendulum", [0], ListSink(), checkpoint_dir=tmp_path,
                 should_stop=stop_after_33_steps)  # fmt: skip
    path = tmp_path / f"{recipe.run_key('DQN', 'pendulum', 0)}.pt"
    old = torch.load(path, weights_only=True)
    del old["ep_return"]
    old["diagnostics"] = {}  # as an older lqrrepro wrote it
    torch.save(old, path)
    resumed = ListSink()
    assert train_cohort(recipe, "DQN", "pendulum", [0], resumed, checkpoint_dir=tmp_path).resumed == {0: True}
    after = returns(resumed, 0)
    assert after and after == returns(reference, 0)[-len(after) :]
    kept, full = resumed.diagnostics[0]["learning_returns"], reference.diagnostics[0]["learning_returns"]
    # stopped in the second of 5 episodes (20 steps each): its return is lost, its length is not
    assert kept[:2] == [None, None] and kept[2:] == full[2:]
    assert resumed.diagnostics[0]["learning_episode_steps"] == [None, 20, 20, 20, 20]


def test_corrupt_or_foreign_checkpoint_is_reported_and_the_run_restarts(tmp_path):
    recipe = tiny("pendulum.protocol.learning_episodes=2")
    fresh = ListSink()
    train_cohort(recipe, "DQN", "pendulum", [0, 1], fresh)
    key0, key1 = (recipe.run_key("DQN", "pendulum", s) for s in (0, 1))
    (tmp_path / f"{key0}.pt").write_bytes(b"not a checkpoint")
    other = ListSink()
    train_cohort(recipe, "DQN", "pendulum", [5], other, checkpoint_dir=tmp_path)
    (tmp_path / f"{recipe.run_key('DQN', 'pendulum', 5)}.pt").rename(tmp_path / f"{key1}.pt")  # seed 5's file
    warnings: list[str] = []
    sink = ListSink()
    result = train_cohort(
        recipe, "DQN", "pendulum", [0, 1], sink, checkpoint_dir=tmp_path,
        on_warning=lambda w: warnings.append(str(w)),  # a LearnerWarning; its text is what is shown
    )  # fmt: skip
    assert len(result.warnings) == 2 and warnings == result.warnings
    assert "seed 0" in warnings[0] and "seed 1" in warnings[1] and "another" in warnings[1]
    assert result.resumed == {0: False, 1: False} and result.finished == {0: True, 1: True}
    assert returns(sink, 0) == returns(fresh, 0) and returns(sink, 1) == returns(fresh, 1)


def test_a_learner_warning_names_its_seed_as_a_value(tmp_path):
    """The worker pool notes a warning on the attempt of its seed's run from ``LearnerWarning.seed``,
    without reading the seed out of the text."""
    recipe = tiny("pendulum.protocol.learning_episodes=1")
    (tmp_path / f"{recipe.run_key('DQN', 'pendulum', 3)}.pt").write_bytes(b"not a checkpoint")
    got: list[LearnerWarning] = []
    sink = ListSink()
    train_cohort(recipe, "DQN", "pendulum", [2, 3], sink, checkpoint_dir=tmp_path, on_warning=got.append)
    assert [w.seed for w in got] == [3]
    assert got[0].message.startswith("checkpoint ") and str(got[0]) == f"seed 3: {got[0].message}"


# ---- the CLI: SIGKILL after the first checkpoint, rerun, compare with an uninterrupted run ------------


def _cli_args(seeds: str, out: Path, ckpt: Path) -> list[str]:
    sets = [*TINY, "pendulum.protocol.learning_episodes=6", "protocol.checkpoint_interval_s=0"]
    args = [
        "run",
        "DQN",
        "pendulum",
        "--seeds",
        seeds,
        "--out",
        str(out),
        "--checkpoint-dir",
        str(ckpt),
        "--quiet",
    ]
    for s in sets:
        args += ["--set", s]
    return args


def _records(path: Path) -> dict[tuple[int, int], float]:
    out: dict[tuple[int, int], float] = {}
    for line in path.read_text().splitlines():
        obj = json.loads(line)
        key = (obj["seed"], obj["test_index"])
        assert out.setdefault(key, obj["return"]) == obj["return"]  # a rewritten record is identical
    return out


@pytest.mark.parametrize("seeds", ["4", "0-2"])
def test_cli_sigkill_after_first_checkpoint_then_resume_is_bit_identical(seeds, tmp_path):
    runner = CliRunner()
    ref = runner.invoke(
        app, _cli_args(seeds, tmp_path / "ref.jsonl", tmp_path / "ref_ckpt"), catch_exceptions=False
    )
    assert ref.exit_code == 0, ref.output
    ckpt, out = tmp_path / "ckpt", tmp_path / "out.jsonl"
    cmd = [sys.executable, "-c", "from lqrrepro.cli import main; main()", *_cli_args(seeds, out, ckpt)]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 120
    while not (ckpt.exists() and any(ckpt.glob("*.pt"))):
        assert proc.poll() is None, proc.stderr.read().decode()
        assert time.monotonic() < deadline
        time.sleep(0.005)
    os.kill(proc.pid, signal.SIGKILL)
    assert proc.wait() == -signal.SIGKILL
    resumed = runner.invoke(app, _cli_args(seeds, out, ckpt), catch_exceptions=False)
    assert resumed.exit_code == 0, resumed.output
    assert "resumed" in resumed.output
    expected = _records(tmp_path / "ref.jsonl")
    n_seeds = int(seeds[-1]) - int(seeds[0]) + 1
    assert len(expected) == 3 * n_seeds  # tests after learning episodes 2, 4 and 6
    assert _records(out) == expected


@pytest.mark.gpu
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_cuda_cohort_runs_and_is_close_to_cpu():
    recipe = tiny("pendulum.protocol.learning_episodes=2")
    cpu, gpu = ListSink(), ListSink()
    train_cohort(recipe, "DDPG", "pendulum", [0, 1], cpu)
    train_cohort(recipe, "DDPG", "pendulum", [0, 1], gpu, device="cuda")
    assert [r.steps for r in gpu.records] == [r.steps for r in cpu.records]
    assert np.allclose(returns(gpu, 0), returns(cpu, 0), rtol=0.05)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["run", "DQN-CAPT", "pendulum"], "unknown variant 'DQN-CAPT'; valid: DQN, "),
        (["run", "DQN", "pendulm"], "unknown environment 'pendulm'; valid: pendulum, cartpole, flyer"),
        (
            ["run", "DQN", "pendulum", "--episodes", "3", "--steps", "9"],
            "give --episodes or --steps, not both",
        ),
        (["run", "DQN", "pendulum", "--seeds", "3-1"], "bad --seeds '3-1'"),
    ],
)
def test_cli_run_user_errors(args, message):
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 2
    assert message in result.output


def test_cli_run_prints_a_per_seed_summary(tmp_path):
    out = tmp_path / "r.jsonl"
    args = ["run", "DDPG", "pendulum", "--seeds", "0,2", "--episodes", "2", "--out", str(out), "--quiet"]
    for s in TINY:
        args += ["--set", s]
    result = CliRunner().invoke(app, args, catch_exceptions=False)
    assert result.exit_code == 0, result.output
    lines = [line for line in result.output.splitlines() if line.startswith("seed ")]
    assert (
        len(lines) == 2
        and lines[0].startswith("seed 0: last test ")
        and "did not rise above -1000" in lines[0]
    )
    objs = [json.loads(line) for line in out.read_text().splitlines()]
    assert {(o["seed"], o["test_index"]) for o in objs} == {(0, 0), (2, 0)}
    needed = {"seed", "test_index", "learning_episodes", "learning_steps", "learning_time", "return", "steps"}
    assert needed | {"jerk", "wall_time", "variant", "env"} <= set(objs[0])


def test_cli_sigterm_writes_checkpoints_exits_130_and_resumes(tmp_path):
    runner = CliRunner()
    ref = runner.invoke(
        app, _cli_args("1-2", tmp_path / "ref.jsonl", tmp_path / "ref_ckpt"), catch_exceptions=False
    )
    assert ref.exit_code == 0, ref.output
    ckpt, out = tmp_path / "ckpt", tmp_path / "out.jsonl"
    cmd = [sys.executable, "-c", "from lqrrepro.cli import main; main()", *_cli_args("1-2", out, ckpt)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 120
    while not (ckpt.exists() and any(ckpt.glob("*.pt"))):
        assert proc.poll() is None and time.monotonic() < deadline
        time.sleep(0.005)
    proc.send_signal(signal.SIGTERM)
    stdout, _ = proc.communicate(timeout=60)
    assert proc.returncode == 130, stdout.decode()
    assert "stopped: checkpoints written" in stdout.decode()
    states = [torch.load(p, weights_only=True) for p in sorted(ckpt.glob("*.pt"))]
    assert len(states) == 2 and not any(s["finished"] for s in states)
    resumed = runner.invoke(app, _cli_args("1-2", out, ckpt), catch_exceptions=False)
    assert resumed.exit_code == 0 and "resumed" in resumed.output
    assert _records(out) == _records(tmp_path / "ref.jsonl")

"""The README's own command, timed as a user sees it, against the plain one-seed learner on the same cores.

    .venv/bin/python bench/bench_run.py [--algos DQN,DDPG] [--episodes 10] [--seeds 0-9] [--procs 2]
                                        [--base /path/to/other/checkout]

For each algorithm: ``--procs`` copies at once of

    lqrrepro run ALGO pendulum --seeds 0-9 --episodes E --out runs.jsonl --checkpoint-dir ckpt --quiet \
        --set ddpg.warmup_transitions=1

(the paper recipe: its test episodes every 10 learning episodes and at the end, its JSONL sink, a
checkpoint per run), each in a fresh process with one torch thread, timed by the wall clock from the
process's start to its exit (imports, setup, tests, sinks and checkpoints included), and the rate is
the seed-steps of all copies over the longest copy's time. The reference is ``bench_learn.py``'s plain
one-seed learner (``nn.Sequential``, ``Adam(fused=True)``), ``--procs`` copies at once, wall clock.
With ``--base``, the same command again with another checkout's package first on the path.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

BENCH_DIR = Path(__file__).resolve().parent
sys.path.insert(0, str(BENCH_DIR))

import bench_learn  # noqa: E402

from lqrrepro.store.sweep import parse_seeds  # noqa: E402

STEPS_PER_EPISODE = 100
"the pendulum's episode length (paper recipe)"


def cli_rate(algo: str, episodes: int, seeds: str, procs: int, base: str | None) -> float:
    """Seed-steps per second (wall) of ``procs`` concurrent ``lqrrepro run`` processes."""
    env = dict(os.environ, OMP_NUM_THREADS="1")
    if base is not None:
        env["PYTHONPATH"] = os.pathsep.join([base, env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    code = "import torch; torch.set_num_threads(1); from lqrrepro.cli import app; app()"
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        children = []
        for i in range(procs):
            args = [
                sys.executable, "-c", code, "run", algo, "pendulum", "--seeds", seeds,
                "--episodes", str(episodes), "--out", f"{tmp}/runs-{i}.jsonl",
                "--checkpoint-dir", f"{tmp}/ckpt-{i}", "--quiet", "--set", "ddpg.warmup_transitions=1",
            ]  # fmt: skip
            children.append(subprocess.Popen(args, env=env, stdout=subprocess.DEVNULL))
        for c in children:
            if c.wait() != 0:
                raise SystemExit(f"lqrrepro run exited with {c.returncode}")
        elapsed = time.perf_counter() - t0
    n_seeds = len(parse_seeds(seeds))
    return procs * n_seeds * episodes * STEPS_PER_EPISODE / elapsed


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--algos", default="DQN,DDPG")
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--seeds", default="0-9")
    parser.add_argument("--procs", type=int, default=2)
    parser.add_argument("--base", default=None, help="another checkout to time beside this one")
    args = parser.parse_args()
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs; {args.procs} processes at once")
    print("| algorithm | what | engine | seed-steps/s (wall, all processes) | vs reference |")
    print("|---|---|---|---|---|")
    for algo in args.algos.split(","):
        steps = args.episodes * STEPS_PER_EPISODE
        ref = bench_learn.measure("reference", algo, 1, min(steps, 1000), args.procs, None)["wall"]
        print(f"| {algo} | reference (1 seed, plain, fused Adam) | - | {ref:.0f} | 1.00x |", flush=True)
        for name, root in [("this", None)] + ([("base", args.base)] if args.base else []):
            rate = cli_rate(algo, args.episodes, args.seeds, args.procs, root)
            what = f"`lqrrepro run {algo} pendulum --seeds {args.seeds} --episodes {args.episodes}`"
            print(f"| {algo} | {what} | {name} | {rate:.0f} | {rate / ref:.2f}x |", flush=True)


if __name__ == "__main__":
    main()

"""Where the engine's time goes, and the rate it could reach if only its matrix products and Adam remained.

    .venv/bin/python bench/bench_floor.py [--algos DQN,DDPG] [--sizes 1,2,5,10,20] [--steps 300]

For each algorithm and cohort size S, in a fresh child process with one torch thread, on the pendulum
with updates from the first step (as ``bench_learn.py``'s ``bare`` row):

1. the reference (``bench_learn.reference``: one seed, ``nn.Sequential``, ``Adam(fused=True)``) and the
   bare training loop (``train_cohort``, no sink, tests or checkpoints), unprofiled, CPU-time rates;
2. the same bare loop again under ``torch.profiler``: the self CPU time of every aten operator, grouped
   into matrix products (``bmm``, ``baddbmm``, ``mm``, ``addmm``), the fused Adam kernel, and the rest
   (element-wise and indexing operators, copies), per seed-step;
3. the *kernel floor*: the rate if the loop spent nothing but its matrix products and its Adam kernel
   (the profiled self times of those two groups, per seed-step), as a ratio to the reference. No
   rearrangement of the Python around the same kernels can beat it; only fewer or faster kernels can.

The profiler's own cost inflates the "rest" (it adds a fixed cost per operator), not the kernels' self
times, so the floor is if anything optimistic.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

BENCH_DIR = Path(__file__).resolve().parent
MATMUL_OPS = ("aten::bmm", "aten::baddbmm", "aten::mm", "aten::addmm")
ADAM_OPS = ("aten::_fused_adam_",)


def _bare_loop(algo: str, S: int, steps: int):  # noqa: ANN202
    from lqrrepro.learn.cohort import train_cohort
    from lqrrepro.learn.sink import NullSink
    from lqrrepro.recipe import load_recipe

    recipe = load_recipe(
        "paper",
        [
            "pendulum.protocol.learning_episodes=0",
            f"pendulum.protocol.learning_steps={steps}",
            "protocol.test_interval=1000000",
            "ddpg.warmup_transitions=1",
        ],
    )
    return lambda: train_cohort(recipe, algo, "pendulum", list(range(S)), NullSink())


def _one(algo: str, S: int, steps: int) -> dict[str, float]:
    import torch
    from torch.profiler import ProfilerActivity, profile

    sys.path.insert(0, str(BENCH_DIR))
    import bench_learn

    torch.set_num_threads(1)
    torch.set_flush_denormal(True)
    reference = float(bench_learn.reference(algo, steps)[0])
    run = _bare_loop(algo, S, steps)
    run()  # warm: allocator, kernels' first calls
    t0 = time.process_time()
    run()
    bare_s = time.process_time() - t0
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        run()
    by_group = {"matmul": 0.0, "adam": 0.0, "rest": 0.0}
    for event in prof.key_averages():
        if not event.key.startswith("aten::"):
            continue
        group = "matmul" if event.key in MATMUL_OPS else "adam" if event.key in ADAM_OPS else "rest"
        by_group[group] += event.self_cpu_time_total / 1e6
    seed_steps = S * steps
    return {
        "reference": reference,
        "bare": seed_steps / bare_s,
        **{f"{k}_ms": 1e3 * v / seed_steps for k, v in by_group.items()},
        "bare_ms": 1e3 * bare_s / seed_steps,
    }


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--algos", default="DQN,DDPG")
    parser.add_argument("--sizes", default="10")
    parser.add_argument("--steps", type=int, default=300)
    args = parser.parse_args()
    print(
        f"{'algo':5} {'S':>3} {'ref/s':>7} {'bare/s':>7} {'bare x':>6} | ms per seed-step: "
        f"{'bare':>6} {'matmul':>6} {'adam':>6} {'rest':>6} | {'floor/s':>7} {'floor x':>7}"
    )
    for algo in args.algos.split(","):
        for S in (int(s) for s in args.sizes.split(",")):
            code = (
                f"import sys, json; sys.path.insert(0, {str(BENCH_DIR)!r}); import bench_floor as b; "
                f"print(json.dumps(b._one({algo!r}, {S}, {args.steps})))"
            )
            out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
            r = json.loads(out.stdout.strip().splitlines()[-1])
            floor = 1e3 / (r["matmul_ms"] + r["adam_ms"])
            print(
                f"{algo:5} {S:3d} {r['reference']:7.0f} {r['bare']:7.0f} "
                f"{r['bare'] / r['reference']:5.2f}x | "
                f"{'':18}{r['bare_ms']:6.3f} {r['matmul_ms']:6.3f} {r['adam_ms']:6.3f} {r['rest_ms']:6.3f} | "
                f"{floor:7.0f} {floor / r['reference']:6.2f}x",
                flush=True,
            )


if __name__ == "__main__":
    main()

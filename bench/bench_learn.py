"""Seed-steps per second of the engine against the plain one-seed learner a careful user would write.

    .venv/bin/python bench/bench_learn.py [--steps 300] [--sizes 10] [--algos DQN,DDPG] [--rounds 3]
                                          [--paths bare,real] [--base /path/to/other/checkout] [--procs 1]
                                          [--precisions fp32,bf16]

Every measurement runs in a fresh child process with one torch thread, on the pendulum, with updates
from the first step (``ddpg.warmup_transitions = 1``):

- ``reference``: one seed, ``nn.Sequential`` networks, ``torch.optim.Adam(fused=True)``, preallocated
  replay tensors, the same 4 minibatches of 16 per step, the paper's target schedules (DQN hard copy
  every ``dqn.target_interval`` updates, DDPG soft update every ``ddpg_target_interval``), 100-step
  episodes, no test episodes: what a careful CleanRL-style script costs;
- ``bare S``: :func:`lqrrepro.learn.cohort.train_cohort` with S seeds, no sink, no tests, no checkpoints:
  the training loop alone;
- ``real S``: what ``lqrrepro run`` / ``work`` do: the paper's recipe as it is (its test cadence and a
  final test episode, its sink, a checkpoint per run at the end), here into a JSONL file and a
  checkpoint directory, run length 3 episodes;
- ``--precisions fp32,bf16``: the bare and real rows once per ``network.matmul_precision`` (bf16: the
  opt-in bf16 matrix products; the reference stays fp32);
- ``--kernels avx2,native``: the bare and real rows once per CPU code path (``LQRREPRO_KERNELS``:
  lqrrepro's default pin to the AVX2 kernels, or each library's own pick; ``lqrrepro.kernels``). The pin
  is put into each child's environment before Python starts, as ``import lqrrepro`` does for a user's
  process; the reference child gets the environment as it is, unpinned, as a user's own script runs;
- ``--base DIR``: the bare and real rows again with the engine of another checkout (e.g. a
  ``git worktree`` of an older commit; its ``lqrrepro`` package is put first on the child's path), so
  before/after ratios come from one invocation.

Each row is measured ``--rounds`` times, the rows interleaved round by round, and the table shows the
median. Two clocks: the process's CPU time (``time.process_time``: robust when other work shares the
machine, what a dedicated core would do) and wall time. Each ratio is against the reference of the
same round and clock. The first 50 steps of a run (allocation, the first updates) are not counted.
With ``--procs P``, P copies of each child run at once and the rates are summed (whole machine; only
meaningful on an otherwise idle machine). The last column is the share of one core's fp32
matrix-multiply rate (a 1024 x 1024 ``torch.mm``) that the CPU-time rate achieves, counting the
multiply-adds of the networks' forward and backward passes.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from torch import nn

HIDDEN = (400, 300)
SKIP = 50
"steps of a run not counted (allocation, the first updates); the loop reports progress every 50 steps"
BENCH_DIR = Path(__file__).resolve().parent
USER_ENV = dict(os.environ)
"the environment before ``import lqrrepro`` (which pins the kernels in os.environ): the children's base"


def matmul_rate() -> float:
    """fp32 GFLOP/s of one thread on a 1024 x 1024 matrix product (CPU time)."""
    a, b = torch.rand(1024, 1024), torch.rand(1024, 1024)
    for _ in range(3):
        a @ b
    n, t = 10, time.process_time()
    for _ in range(n):
        a @ b
    return 2 * 1024**3 * n / (time.process_time() - t) / 1e9


def flops_per_seed_step(algo: str) -> float:
    """Multiply-adds x 2 of the networks per seed and control step (4 minibatches of 16, acting once)."""
    f, m, k, B, U = 3, 1, 3, 16, 4

    def mlp(rows: int, sizes: list[int]) -> float:
        return 2.0 * rows * sum(a * b for a, b in zip(sizes[:-1], sizes[1:], strict=True))

    if algo == "DQN":
        q = [f + m, *HIDDEN, 1]
        per_update = mlp(B * k, q) + 3 * mlp(B, q)  # target max over k; forward + backward (2x)
        return mlp(k, q) + U * per_update
    actor = [f, *HIDDEN, m]

    def critic(rows: int) -> float:
        return 2.0 * rows * (f * HIDDEN[0] + (HIDDEN[0] + m) * HIDDEN[1] + HIDDEN[1])

    per_update = (
        mlp(B, actor) + critic(B)  # target
        + 3 * critic(B)  # critic step
        + 3 * critic(B) + 3 * mlp(B, actor)  # actor step through the critic
    )  # fmt: skip
    return mlp(1, actor) + U * per_update


# ---- the plain reference -----------------------------------------------------------------------


def _net(sizes: list[int], out: nn.Module | None = None) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:], strict=True)):
        layers.append(nn.Linear(a, b))
        if i < len(sizes) - 2:
            layers.append(nn.ReLU())
    if out is not None:
        layers.append(out)
    return nn.Sequential(*layers)


class _Critic(nn.Module):
    """Q(s, a) with the action entering at the second layer (the paper's DDPG critic)."""

    def __init__(self) -> None:
        super().__init__()
        self.l1 = nn.Linear(3, HIDDEN[0])
        self.rest = _net([HIDDEN[0] + 1, HIDDEN[1], 1])

    def forward(self, s: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        return self.rest(torch.cat([torch.relu(self.l1(s)), a], -1)).squeeze(-1)


def reference(algo: str, steps: int) -> np.ndarray:
    """Seed-steps per second [CPU, wall] of a plain one-seed learner on the pendulum."""
    from lqrrepro.envs import make_task
    from lqrrepro.recipe import load_recipe

    recipe = load_recipe("paper")
    task = make_task(recipe, "pendulum")
    proto = task.config.protocol
    rng = np.random.default_rng(0)
    gamma, scale = proto.gamma, proto.reward_scale
    actions = torch.tensor(np.asarray(task.discrete_actions), dtype=torch.float32)  # (3, 1)
    high = float(task.action_high[0])
    cap = steps + SKIP
    obs_buf, next_buf = torch.zeros(cap, task.feature_dim), torch.zeros(cap, task.feature_dim)
    act_buf, rew_buf = torch.zeros(cap, 1), torch.zeros(cap)
    if algo == "DQN":
        q, q_t = _net([4, *HIDDEN, 1]), _net([4, *HIDDEN, 1])
        q_t.load_state_dict(q.state_dict())
        opt = torch.optim.Adam(q.parameters(), lr=recipe.dqn.learning_rate, fused=True)
        cand_in = ((actions + high) / (2 * high)).repeat(16, 1)  # (16 k, 1) unsigned normaliser
    else:
        actor, actor_t = _net([3, *HIDDEN, 1], nn.Tanh()), _net([3, *HIDDEN, 1], nn.Tanh())
        crit, crit_t = _Critic(), _Critic()
        actor_t.load_state_dict(actor.state_dict())
        crit_t.load_state_dict(crit.state_dict())
        opt_c = torch.optim.Adam(crit.parameters(), lr=recipe.ddpg.critic_learning_rate, fused=True)
        opt_a = torch.optim.Adam(actor.parameters(), lr=recipe.ddpg.actor_learning_rate, fused=True)
        pairs = list(zip(actor.parameters(), actor_t.parameters(), strict=True))
        pairs += zip(crit.parameters(), crit_t.parameters(), strict=True)
    tau = recipe.ddpg.tau
    updates = 0
    x = task.test_start(1)
    t0 = None
    for step in range(steps + SKIP):
        if step == SKIP:
            t0 = _clock()
        feat = torch.as_tensor(task.features(task.observe(x)), dtype=torch.float32)  # (1, 3)
        with torch.no_grad():
            if algo == "DQN":
                qs = q(torch.cat([feat.expand(3, 3), (actions + high) / (2 * high)], -1)).squeeze(-1)
                a = actions[int(qs.argmax())] if rng.random() > 0.05 else actions[rng.integers(3)]
                u = a.numpy()[None].astype(np.float64)
            else:
                u = (actor(feat).numpy() * high + rng.normal(0, 1, (1, 1))).clip(-high, high)
        res = task.step(x, u)
        obs_buf[step], act_buf[step], rew_buf[step] = feat[0], torch.as_tensor(u[0]), float(res.reward[0])
        next_buf[step] = torch.as_tensor(task.features(task.observe(res.next_state))[0])
        x = res.next_state if (step + 1) % task.steps_per_episode else task.test_start(1)
        idx = torch.from_numpy(rng.integers(0, step + 1, (4, 16)))
        for i in idx:
            s, a, r, s2 = obs_buf[i], act_buf[i], rew_buf[i], next_buf[i]
            if algo == "DQN":
                with torch.no_grad():
                    cand = torch.cat([s2.repeat_interleave(3, 0), cand_in], -1)
                    y = scale * r + gamma * q_t(cand).view(16, 3).max(1).values
                loss = ((q(torch.cat([s, (a + high) / (2 * high)], -1)).squeeze(-1) - y) ** 2).mean()
                opt.zero_grad()
                loss.backward()
                opt.step()
                updates += 1
                if updates % recipe.dqn.target_interval == 0:
                    q_t.load_state_dict(q.state_dict())
            else:
                with torch.no_grad():
                    y = scale * r + gamma * crit_t(s2, actor_t(s2))
                loss = ((crit(s, a / high) - y) ** 2).mean()
                opt_c.zero_grad()
                loss.backward()
                opt_c.step()
                loss_a = -crit(s, actor(s)).sum()
                opt_a.zero_grad()
                loss_a.backward()
                opt_a.step()
                updates += 1
                if updates % proto.ddpg_target_interval == 0:
                    with torch.no_grad():
                        for p, pt in pairs:
                            pt.mul_(1 - tau).add_(tau * p)
    return steps / (_clock() - t0)


def cohort(algo: str, S: int, steps: int, real: bool, precision: str = "fp32") -> np.ndarray:
    """Seed-steps per second [CPU, wall] of train_cohort with S seeds, after its first SKIP steps."""
    from lqrrepro.learn.cohort import train_cohort
    from lqrrepro.learn.sink import JsonlSink, NullSink
    from lqrrepro.recipe import load_recipe

    length = (
        ["pendulum.protocol.learning_episodes=3"]  # the recipe's tests: a final one; a checkpoint per run
        if real
        else [
            "pendulum.protocol.learning_episodes=0",
            f"pendulum.protocol.learning_steps={steps + SKIP}",
            "protocol.test_interval=1000000",
        ]
    )
    overrides = [*length, "ddpg.warmup_transitions=1"]
    if precision != "fp32":  # the field is newer than --base checkouts may be
        overrides.append(f"network.matmul_precision={precision}")
    recipe = load_recipe("paper", overrides)
    marks: dict[int, np.ndarray] = {}

    def on_progress(p) -> None:  # noqa: ANN001
        marks.setdefault(int(p.learning_steps.max()), _clock())

    with tempfile.TemporaryDirectory() as tmp:
        sink = JsonlSink(Path(tmp) / "runs.jsonl") if real else NullSink()
        ckpt = Path(tmp) / "ckpt" if real else None
        t0 = _clock()
        train_cohort(
            recipe, algo, "pendulum", list(range(S)), sink, checkpoint_dir=ckpt, on_progress=on_progress
        )
        end = _clock()
    del t0
    total = 300 if real else steps + SKIP
    if SKIP not in marks or total <= SKIP:
        raise SystemExit(f"a run of {total} steps has no progress mark at step {SKIP}; use --steps >= {SKIP}")
    return S * (total - SKIP) / (end - marks[SKIP])


def _clock() -> np.ndarray:
    """Both clocks at once: [CPU time of this process, wall time]."""
    return np.array([time.process_time(), time.perf_counter()])


def _one(kind: str, algo: str, S: int, steps: int, precision: str = "fp32") -> dict[str, float]:
    """One measurement in this process: seed-steps/s by CPU time and by wall time."""
    torch.set_num_threads(1)
    torch.set_flush_denormal(True)
    if kind == "reference":
        rates = reference(algo, steps)
    else:
        rates = cohort(algo, S, steps, kind == "real", precision)
    return {"cpu": float(rates[0]), "wall": float(rates[1])}


def child_env(kind: str, kernels: str) -> dict[str, str]:
    """The environment of one child: an engine row's with the ``kernels`` pin set before Python starts
    (the child imports torch before lqrrepro, too late for ``import lqrrepro`` to pin it); the
    reference's as it is. A variable set in this environment wins, as it does for lqrrepro."""
    env = dict(USER_ENV)
    if kind != "reference":
        from lqrrepro.kernels import KERNEL_PINS, KERNELS_ENV

        for key, value in KERNEL_PINS[kernels].items():
            env.setdefault(key, value)
        env[KERNELS_ENV] = kernels
    return env


def measure(
    kind: str,
    algo: str,
    S: int,
    steps: int,
    procs: int,
    base: str | None,
    precision: str = "fp32",
    kernels: str = "avx2",
) -> dict[str, float]:
    """Seed-steps/s (cpu and wall; summed over ``procs`` copies at once) of one child run each."""
    code = (
        f"import sys, json; sys.path.insert(0, {str(BENCH_DIR)!r}); import bench_learn as b; "
        f"print(json.dumps(b._one({kind!r}, {algo!r}, {S}, {steps}, {precision!r})))"
    )
    env = child_env(kind, kernels)
    if base is not None:
        env["PYTHONPATH"] = os.pathsep.join([base, env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    children = [
        subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, env=env) for _ in range(procs)
    ]
    results = [json.loads(c.communicate()[0].decode().strip().splitlines()[-1]) for c in children]
    return {k: sum(r[k] for r in results) for k in ("cpu", "wall")}


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "--steps", type=int, default=300, help="counted steps of a bare run and the reference"
    )
    parser.add_argument("--sizes", default="10", help="cohort sizes S")
    parser.add_argument("--algos", default="DQN,DDPG")
    parser.add_argument("--paths", default="bare,real", help="bare: the training loop; real: run/work")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--procs", type=int, default=1)
    parser.add_argument("--precisions", default="fp32", help="network.matmul_precision values: fp32,bf16")
    parser.add_argument(
        "--kernels", default="avx2", help="LQRREPRO_KERNELS values of the engine rows: avx2,native"
    )
    parser.add_argument(
        "--base", default=None, help="another checkout whose engine to measure beside this one"
    )
    args = parser.parse_args()
    from lqrrepro.kernels import KERNEL_PINS, cpu_isa, cpu_model

    kernel_paths = args.kernels.split(",")
    bad = [k for k in kernel_paths if k not in KERNEL_PINS]
    if bad:
        raise SystemExit(f"--kernels {bad[0]!r} is not a kernel path; valid: {', '.join(KERNEL_PINS)}")
    aten = torch.backends.cpu.get_cpu_capability()
    print(f"CPU: {cpu_model()} ({cpu_isa()}); torch {torch.__version__}, this process's ATen: {aten}")
    torch.set_num_threads(1)
    rate = matmul_rate()
    load = os.getloadavg()
    print(
        f"fp32 matmul, one thread (CPU time): {rate:.1f} GFLOP/s; "
        f"load average {load[0]:.1f} on {os.cpu_count()} CPUs"
    )
    engines = [("this", None)] + ([("base", args.base)] if args.base else [])
    sizes = [int(s) for s in args.sizes.split(",")]
    paths = args.paths.split(",")
    print(
        "| algorithm | learner | engine | seed-steps/CPU-s | vs reference | seed-steps/s (wall) "
        "| vs reference | share of matmul rate |"
    )
    print("|---|---|---|---|---|---|---|---|")
    precisions = args.precisions.split(",")
    for algo in args.algos.split(","):
        rows = [("reference (1 seed, plain, fused Adam)", "-", "reference", 1, None, "fp32", "avx2")]
        rows += [
            (
                f"{p} S={S}"
                + ("" if prec == "fp32" else f" {prec}")
                + ("" if kernels == "avx2" and len(kernel_paths) == 1 else f" {kernels}"),
                name,
                p,
                S,
                root,
                prec,
                kernels,
            )  # fmt: skip
            for S in sizes
            for p in paths
            for prec in precisions
            for kernels in kernel_paths
            for name, root in engines
            if prec == "fp32" or root is None  # an older checkout's recipe has no matmul_precision
        ]
        got: dict[int, list[dict[str, float]]] = {i: [] for i in range(len(rows))}
        for _ in range(args.rounds):
            for i, (_, _, kind, S, root, prec, kernels) in enumerate(rows):
                got[i].append(measure(kind, algo, S, args.steps, args.procs, root, prec, kernels))
        flops = flops_per_seed_step(algo)
        for i, (label, engine, *_) in enumerate(rows):
            cpu = statistics.median(r["cpu"] for r in got[i])
            wall = statistics.median(r["wall"] for r in got[i])
            ratio_cpu = statistics.median(
                r["cpu"] / ref["cpu"] for r, ref in zip(got[i], got[0], strict=True)
            )
            ratio_wall = statistics.median(
                r["wall"] / ref["wall"] for r, ref in zip(got[i], got[0], strict=True)
            )
            share = cpu * flops / (rate * 1e9 * args.procs)
            print(
                f"| {algo} | {label} | {engine} | {cpu:.0f} | {ratio_cpu:.2f}x | {wall:.0f} "
                f"| {ratio_wall:.2f}x | {share:.0%} |",
                flush=True,
            )


if __name__ == "__main__":
    main()

"""Seed-steps per second of the lockstep engine against a plain one-seed reference, in the same run.

    .venv/bin/python bench/bench_learn.py [--steps 200] [--sizes 1,5,10,20] [--algos DQN,DDPG] [--procs 1,2]

For each algorithm on the pendulum:

- ``reference``: one seed, unbatched ``nn.Sequential`` networks, ``torch.optim.Adam`` with its defaults
  (foreach), the same task, replay and 4 minibatches of 16 per step: what a plain CleanRL-style script costs;
- ``cohort S``: :func:`lqrrepro.learn.cohort.train_cohort` with S seeds in one process;
- with ``P`` processes, P copies run at once and the table gives the whole-machine throughput (sum).

Updates start at the first step (warm-up 1) and test episodes are switched off, so every step costs the
same. The last column is the achieved share of this CPU's fp32 matrix-multiply rate (one thread, a
1024 x 1024 ``torch.mm``), counting the multiply-adds of the networks' forward and backward passes.
Everything runs with one thread per process (``torch.set_num_threads(1)``).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time

import numpy as np
import torch
from torch import nn

HIDDEN = (400, 300)


def matmul_rate() -> float:
    """fp32 GFLOP/s of one thread on a 1024 x 1024 matrix product."""
    a, b = torch.rand(1024, 1024), torch.rand(1024, 1024)
    for _ in range(3):
        a @ b
    n, t = 10, time.perf_counter()
    for _ in range(n):
        a @ b
    return 2 * 1024**3 * n / (time.perf_counter() - t) / 1e9


def flops_per_seed_step(algo: str) -> float:
    """Multiply-adds x 2 of the networks per seed and control step (4 minibatches of 16, acting once)."""
    f, m, k, B, U = 3, 1, 3, 16, 4

    def mlp(rows: int, sizes: list[int]) -> float:
        return 2.0 * rows * sum(a * b for a, b in zip(sizes[:-1], sizes[1:], strict=True))

    if algo == "DQN":
        q = [f + m, *HIDDEN, 1]
        per_update = mlp(B * k, q) + 3 * mlp(B, q)  # target max over k; forward + backward (2x)
        return mlp(k, q) + U * per_update
    actor, crit = [f, *HIDDEN, m], [f, HIDDEN[0] + m, HIDDEN[1], 1]

    def critic(rows: int) -> float:
        return 2.0 * rows * (f * HIDDEN[0] + (HIDDEN[0] + m) * HIDDEN[1] + HIDDEN[1])

    del crit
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


def reference(algo: str, steps: int) -> float:
    """Seed-steps per second of a plain one-seed learner on the pendulum."""
    from lqrrepro.envs import make_task
    from lqrrepro.recipe import load_recipe

    task = make_task(load_recipe("paper"), "pendulum")
    rng = np.random.default_rng(0)
    gamma, scale = 0.99, 0.1
    actions = torch.tensor([[-3.0], [0.0], [3.0]])
    obs_buf, act_buf, rew_buf, next_buf = [], [], [], []
    if algo == "DQN":
        q, q_t = _net([4, *HIDDEN, 1]), _net([4, *HIDDEN, 1])
        q_t.load_state_dict(q.state_dict())
        opt = torch.optim.Adam(q.parameters(), lr=1e-3)
    else:
        actor, actor_t = _net([3, *HIDDEN, 1], nn.Tanh()), _net([3, *HIDDEN, 1], nn.Tanh())
        c1, c2 = nn.Linear(3, 400), _net([401, 300, 1])
        c1_t, c2_t = nn.Linear(3, 400), _net([401, 300, 1])
        opt_c = torch.optim.Adam([*c1.parameters(), *c2.parameters()], lr=1e-3)
        opt_a = torch.optim.Adam(actor.parameters(), lr=1e-4)

        def critic(l1: nn.Module, l2: nn.Module, s: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
            return l2(torch.cat([torch.relu(l1(s)), a], -1)).squeeze(-1)

    x = task.test_start(1)
    t0 = time.perf_counter()
    for step in range(steps):
        obs = task.observe(x)
        feat = torch.as_tensor(task.features(obs), dtype=torch.float32)
        with torch.no_grad():
            if algo == "DQN":
                qs = q(torch.cat([feat.expand(3, 3), (actions + 3) / 6], -1)).squeeze(-1)
                a = actions[int(qs.argmax())] if rng.random() > 0.05 else actions[rng.integers(3)]
                u = a.numpy()[None].astype(np.float64)
            else:
                u = (actor(feat).numpy() * 3 + rng.normal(0, 1, (1, 1))).clip(-3, 3)
        res = task.step(x, u)
        nobs = task.observe(res.next_state)
        obs_buf.append(feat[0])
        act_buf.append(torch.as_tensor(u[0], dtype=torch.float32))
        rew_buf.append(float(res.reward[0]))
        next_buf.append(torch.as_tensor(task.features(nobs)[0], dtype=torch.float32))
        x = res.next_state if (step + 1) % 100 else task.test_start(1)
        for _ in range(4):
            idx = rng.integers(0, len(obs_buf), 16)
            s = torch.stack([obs_buf[i] for i in idx])
            a = torch.stack([act_buf[i] for i in idx])
            r = torch.tensor([rew_buf[i] for i in idx])
            s2 = torch.stack([next_buf[i] for i in idx])
            if algo == "DQN":
                with torch.no_grad():
                    cand = torch.cat([s2.repeat_interleave(3, 0), ((actions + 3) / 6).repeat(16, 1)], -1)
                    y = scale * r + gamma * q_t(cand).view(16, 3).max(1).values
                loss = ((q(torch.cat([s, (a + 3) / 6], -1)).squeeze(-1) - y) ** 2).mean()
                opt.zero_grad()
                loss.backward()
                opt.step()
            else:
                with torch.no_grad():
                    y = scale * r + gamma * critic(c1_t, c2_t, s2, actor_t(s2))
                loss = ((critic(c1, c2, s, a / 3) - y) ** 2).mean()
                opt_c.zero_grad()
                loss.backward()
                opt_c.step()
                loss_a = -critic(c1, c2, s, actor(s)).sum()
                opt_a.zero_grad()
                loss_a.backward()
                opt_a.step()
    return steps / (time.perf_counter() - t0)


def cohort(algo: str, S: int, steps: int) -> float:
    """Seed-steps per second of train_cohort with S seeds (after its first 10 steps)."""
    from lqrrepro.learn.cohort import train_cohort
    from lqrrepro.learn.sink import NullSink
    from lqrrepro.recipe import load_recipe

    recipe = load_recipe(
        "paper",
        [
            "pendulum.protocol.learning_episodes=0",
            f"pendulum.protocol.learning_steps={steps + 10}",
            "protocol.test_interval=1000000",
            "ddpg.warmup_transitions=1",
        ],
    )
    marks: dict[int, float] = {}

    def on_progress(p) -> None:  # noqa: ANN001
        marks[int(p.learning_steps.max())] = time.perf_counter()

    t0 = time.perf_counter()
    train_cohort(recipe, algo, "pendulum", list(range(S)), NullSink(), on_progress=on_progress)
    end = time.perf_counter()
    start_step = min((k for k in marks if k >= 10), default=0)
    start = marks.get(start_step, t0)
    return S * (steps + 10 - start_step) / (end - start)


def _one(kind: str, algo: str, S: int, steps: int) -> float:
    torch.set_num_threads(1)
    torch.set_flush_denormal(True)
    return reference(algo, steps) if kind == "reference" else cohort(algo, S, steps)


def measure(kind: str, algo: str, S: int, steps: int, procs: int) -> float:
    """Whole-machine seed-steps/s with ``procs`` copies at once."""
    if procs == 1:
        return _one(kind, algo, S, steps)
    code = (
        "import sys, json; sys.path.insert(0, 'bench'); import bench_learn as b; "
        f"print(json.dumps(b._one({kind!r}, {algo!r}, {S}, {steps})))"
    )
    children = [subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE) for _ in range(procs)]
    return sum(json.loads(c.communicate()[0]) for c in children)


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--sizes", default="1,5,10,20")
    parser.add_argument("--algos", default="DQN,DDPG")
    parser.add_argument("--procs", default="1,2")
    args = parser.parse_args()
    torch.set_num_threads(1)
    torch.set_flush_denormal(True)
    rate = matmul_rate()
    print(f"fp32 matmul, one thread: {rate:.1f} GFLOP/s")
    print("| algorithm | processes | learner | seed-steps/s | vs reference | share of matmul rate |")
    print("|---|---|---|---|---|---|")
    for algo in args.algos.split(","):
        flops = flops_per_seed_step(algo)
        for procs in (int(p) for p in args.procs.split(",")):
            ref = measure("reference", algo, 1, args.steps, procs)
            rows = [("reference (1 seed, plain)", ref)]
            for S in (int(s) for s in args.sizes.split(",")):
                rows.append((f"cohort S={S}", measure("cohort", algo, S, args.steps, procs)))
            for name, value in rows:
                share = value * flops / (rate * 1e9 * procs)
                print(
                    f"| {algo} | {procs} | {name} | {value:.0f} | {value / ref:.2f}x | {share:.0%} |",
                    flush=True,
                )


if __name__ == "__main__":
    main()

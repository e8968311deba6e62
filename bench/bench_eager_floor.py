"""The fastest an eager-PyTorch cohort learner could be: only the operators an update cannot do without.

    .venv/bin/python bench/bench_eager_floor.py [--algos DQN,DDPG] [--seeds 10] [--steps 300] [--rounds 3]
                                                [--procs 1]

``bench_floor.py`` bounds the engine by its matrix products and Adam alone; this bounds it by a whole
step written with the fewest eager operators around the engine's own passes, so the element-wise work,
the memory traffic between operators and the per-operator dispatch that any eager implementation pays
are counted. Per control step, on the pendulum's shapes (S seeds, the paper's ``[400, 300]`` networks),
calling :mod:`lqrrepro.learn.nets`' forward and written-out backward passes and
:func:`lqrrepro.learn.optim.adam_step` on the engine's own buffers:

- the behaviour: the features of every seed's observation, its forward pass (DQN: Q at the 3 actions,
  epsilon-greedy with each seed's own generator; DDPG: mu plus Ornstein-Uhlenbeck noise, each seed's
  own draws), the pendulum's step of all seeds at once (the engine's task), one row per seed stored;
- 4 minibatch updates of 16, each: one ``index_select`` of a packed replay buffer (every field in one
  tensor), the target (DQN: Q_target at the 3 candidates of each s', max; DDPG: mu'(s') and Q'), the
  forward pass, the loss gradient, the backward passes into the gradient buffers, one Adam step per
  network with every seed updating; DDPG's soft target update every 50 minibatches, in place.

Left out, so the bound is optimistic: episode bookkeeping, test episodes, sinks, checkpoints, the DQN
target copy, masks, tie-breaking and every other Python-side decision; the replay buffer is a fixed
20 000 rows of random numbers (overwritten as the loop stores), so its values are not learnt from, and
the learning constants (gamma 0.99, epsilon 0.05, learning rates, tau 0.01) are written in here rather
than read from a recipe: they decide no operator's cost.

Each round measures, in a fresh process with one torch thread, CPU time: ``bench_learn``'s plain
one-seed reference, the engine's bare training loop (``train_cohort``, as ``bench_floor.py``), and this
floor loop; the table shows each row's median rate and its median ratio to the reference of the same
round. With ``--procs 2`` two copies of every measurement run at once and their rates are summed: the
whole 2-core machine, as issue 9's targets are stated.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import torch

BENCH_DIR = Path(__file__).resolve().parent
B, UPDATES, K, FEATURES, REPLAY = 16, 4, 3, 3, 20_000
DDPG_SYNC = 50


def _packed_replay(S: int, width: int, g: torch.Generator) -> torch.Tensor:
    return torch.rand(S * REPLAY, width, generator=g)


def _sample(replay: torch.Tensor, S: int, g: torch.Generator) -> torch.Tensor:
    index = torch.randint(0, REPLAY, (S, B), generator=g) + torch.arange(S).unsqueeze(1) * REPLAY
    return replay.index_select(0, index.view(-1)).view(S, B, -1)


class _World:
    """The environment side of a control step, as little of it as any cohort learner needs: the
    features of every seed's observation, the pendulum's step of all seeds at once (the engine's own
    task), and one row per seed written into the packed replay buffer."""

    def __init__(self, S: int, replay: torch.Tensor) -> None:
        from lqrrepro.envs import make_task
        from lqrrepro.recipe import load_recipe

        self.task = make_task(load_recipe("paper"), "pendulum")
        self.S, self.high = S, float(self.task.action_high[0])
        self.state = self.task.test_start(S)
        self.rngs = [np.random.default_rng(s) for s in range(S)]
        self.rows = replay.view(S, REPLAY, -1)
        self.not_absorbing = torch.ones(S, 1)

    def features(self) -> torch.Tensor:
        """(S, 1, f) the networks' input at every seed's state."""
        obs = self.task.observe(self.state)
        return torch.as_tensor(self.task.features(obs), dtype=torch.float32).unsqueeze(1)

    def step(self, t: int, feat: torch.Tensor, action: np.ndarray) -> None:
        """Apply ``action`` (S, 1), store the transitions, start over every 100 steps."""
        result = self.task.step(self.state, action)
        next_feat = torch.as_tensor(
            self.task.features(self.task.observe(result.next_state)), dtype=torch.float32
        )
        action_in = torch.as_tensor(action / self.high, dtype=torch.float32)
        reward = torch.as_tensor(result.reward, dtype=torch.float32).unsqueeze(1)
        self.rows[:, t % REPLAY] = torch.cat(
            [feat.squeeze(1), action_in, reward, next_feat, self.not_absorbing], -1
        )
        self.state = result.next_state if (t + 1) % 100 else self.task.test_start(self.S)


def dqn_floor(S: int, steps: int) -> float:
    """Seed-steps per CPU second of the minimal DQN cohort loop."""
    from lqrrepro.learn.nets import gradient_buffer, init_q_net, mlp_backward, mlp_forward, q_values
    from lqrrepro.learn.optim import adam_init, adam_step

    gens = [torch.Generator().manual_seed(s) for s in range(S)]
    q, q_t = init_q_net(FEATURES + 1, [400, 300], gens), init_q_net(FEATURES + 1, [400, 300], gens)
    grads, adam = gradient_buffer(q), adam_init(q)
    g = torch.Generator().manual_seed(0)
    replay = _packed_replay(S, 2 * FEATURES + 3, g)  # feat, action in, reward, next feat, not-absorbing
    cand = torch.rand(S, 1, K, 1, generator=g)  # the K candidates' network input
    every_seed = torch.ones(S, dtype=torch.bool)
    world = _World(S, replay)
    actions = np.asarray(world.task.discrete_actions, dtype=np.float64)  # (K, 1)

    def step(t: int) -> None:
        feat = world.features()
        choice = q_values(q, feat, cand).squeeze(1).argmax(1).numpy()  # behaviour: Q at the K actions
        for s, rng in enumerate(world.rngs):  # epsilon-greedy, each seed its own stream
            if rng.random() < 0.05:
                choice[s] = rng.integers(K)
        world.step(t, feat, actions[choice])
        for _ in range(UPDATES):
            batch = _sample(replay, S, g)
            nxt = batch[..., FEATURES + 2 : 2 * FEATURES + 2]
            q_next = q_values(q_t, nxt, cand.expand(S, B, K, 1)).amax(-1)
            y = torch.addcmul(batch[..., FEATURES + 1], q_next, batch[..., -1], value=0.99)
            out, inputs = mlp_forward(q, batch[..., : FEATURES + 1])
            mlp_backward(q, inputs, out, (out.squeeze(-1) - y).mul_(2.0 / B).unsqueeze(-1), grads)
            adam_step(q, grads, adam, every_seed, 1e-3)

    return _rate(step, S, steps)


def ddpg_floor(S: int, steps: int) -> float:
    """Seed-steps per CPU second of the minimal DDPG cohort loop."""
    from lqrrepro.learn.nets import (
        critic,
        critic_backward,
        critic_forward,
        gradient_buffer,
        init_actor,
        init_critic,
        mlp,
        mlp_backward,
        mlp_forward,
    )
    from lqrrepro.learn.optim import adam_init, adam_step

    gens = [torch.Generator().manual_seed(s) for s in range(S)]
    actor, actor_t = init_actor(FEATURES, 1, [400, 300], gens), init_actor(FEATURES, 1, [400, 300], gens)
    crit, crit_t = init_critic(FEATURES, 1, [400, 300], gens), init_critic(FEATURES, 1, [400, 300], gens)
    actor_grads, crit_grads = gradient_buffer(actor), gradient_buffer(crit)
    actor_adam, crit_adam = adam_init(actor), adam_init(crit)
    g = torch.Generator().manual_seed(0)
    replay = _packed_replay(S, 2 * FEATURES + 3, g)  # feat, action, reward, next feat, not-absorbing
    minus_one = torch.full((S, B), -1.0)
    every_seed = torch.ones(S, dtype=torch.bool)
    world = _World(S, replay)
    noise = np.zeros((S, 1))

    def step(t: int) -> None:
        nonlocal noise
        feat = world.features()
        mu = mlp(actor, feat, out="tanh").squeeze(1).numpy().astype(np.float64)  # behaviour: mu(s)
        draws = np.array([rng.standard_normal(1) for rng in world.rngs])  # OU noise, each seed its own stream
        noise = 0.85 * noise + draws
        world.step(t, feat, np.clip((mu + noise) * world.high, -world.high, world.high))
        for u in range(UPDATES):
            batch = _sample(replay, S, g)
            s, a = batch[..., :FEATURES], batch[..., FEATURES : FEATURES + 1]
            nxt = batch[..., FEATURES + 2 : 2 * FEATURES + 2]
            q_next = critic(crit_t, nxt, mlp(actor_t, nxt, out="tanh"))
            y = torch.addcmul(batch[..., FEATURES + 1], q_next, batch[..., -1], value=0.99)
            q, inputs = critic_forward(crit, s, a)
            critic_backward(crit, inputs, (q - y).mul_(2.0 / B), crit_grads)
            adam_step(crit, crit_grads, crit_adam, every_seed, 1e-3)
            mu, actor_inputs = mlp_forward(actor, s, out="tanh")
            _, inputs = critic_forward(crit, s, mu)
            grad_mu = critic_backward(crit, inputs, minus_one, None, action_grad=True)
            mlp_backward(actor, actor_inputs, mu, grad_mu, actor_grads, out="tanh")
            adam_step(actor, actor_grads, actor_adam, every_seed, 1e-4)
            if (t * UPDATES + u + 1) % DDPG_SYNC == 0:
                for n, nt in ((actor, actor_t), (crit, crit_t)):
                    nt.flat.mul_(0.99).add_(0.01 * n.flat)

    return _rate(step, S, steps)


def _rate(step, S: int, steps: int) -> float:  # noqa: ANN001
    with torch.no_grad():
        for i in range(20):  # warm: allocator, kernels' first calls
            step(i)
        t0 = time.process_time()
        for i in range(steps):
            step(20 + i)
        return S * steps / (time.process_time() - t0)


def _child(algo: str, row: str, S: int, steps: int) -> float:
    """One row's rate, measured in this (fresh) process."""
    torch.set_num_threads(1)
    torch.set_flush_denormal(True)
    sys.path.insert(0, str(BENCH_DIR))
    if row == "reference":
        import bench_learn

        return float(bench_learn.reference(algo, steps)[0])
    if row == "engine":
        import bench_floor

        engine = bench_floor._bare_loop(algo, S, steps)
        engine()  # warm
        t0 = time.process_time()
        engine()
        return S * steps / (time.process_time() - t0)
    return (dqn_floor if algo == "DQN" else ddpg_floor)(S, steps)


def _measure(algo: str, row: str, S: int, steps: int, procs: int) -> float:
    """The row's rate: ``procs`` fresh processes at once, their rates summed (the whole machine)."""
    code = (
        f"import sys; sys.path.insert(0, {str(BENCH_DIR)!r}); import bench_eager_floor as b; "
        f"print(b._child({algo!r}, {row!r}, {S}, {steps}))"
    )
    children = [
        subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
        for _ in range(procs)
    ]
    outputs = [child.communicate()[0] for child in children]
    if any(child.returncode for child in children):
        raise SystemExit(f"a {algo} {row} measurement failed")
    return sum(float(out.strip().splitlines()[-1]) for out in outputs)


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--algos", default="DQN,DDPG")
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument(
        "--procs", type=int, default=1, help="copies of each measurement at once (2: both cores)"
    )
    args = parser.parse_args()
    S = args.seeds
    print(
        f"S = {S}, {args.procs} fresh process(es) at once per measurement (rates summed), "
        "one torch thread each, CPU time, "
        f"median of {args.rounds} rounds"
    )
    print("| algorithm | loop | seed-steps/CPU-s | vs reference |")
    print("|---|---|---|---|")
    labels = {
        "reference": "reference (1 seed, plain, fused Adam)",
        "engine": f"engine, bare training loop, S = {S}",
        "floor": f"eager floor (this file), S = {S}",
    }
    for algo in args.algos.split(","):
        rates: dict[str, list[float]] = {name: [] for name in labels}
        for _ in range(args.rounds):
            for name in labels:
                rates[name].append(_measure(algo, name, S, args.steps, args.procs))
        for name, label in labels.items():
            ratios = [r / ref for r, ref in zip(rates[name], rates["reference"], strict=True)]
            rate, ratio = statistics.median(rates[name]), statistics.median(ratios)
            print(f"| {algo} | {label} | {rate:.0f} | {ratio:.2f}x |", flush=True)


if __name__ == "__main__":
    main()

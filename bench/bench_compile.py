"""``torch.compile`` of the DQN update's tensor work, measured against the same code run eagerly.

    .venv/bin/python bench/bench_compile.py [--seeds 10] [--calls 300]

The function compiled is the engine's own: :func:`lqrrepro.learn.dqn.td_target` and the written-out
training passes :func:`~lqrrepro.learn.nets.mlp_forward` / :func:`~lqrrepro.learn.nets.mlp_backward`
(everything of one minibatch update but the Adam kernel and the target copy, which are one fused kernel
and a rare copy), on the pendulum's shapes: S seeds, minibatch 16, 3 candidate actions, the paper's
``[400, 300]`` network, one torch thread. It prints the eager and compiled time per call, the compile
time (counted: a worker would pay it per process unless inductor's cache has it), and whether the
compiled function gives the same bits as the eager one (the engine's resume and cohort tests need
them to be the same run after run, and its reproductions need them to be the same as before).
"""

from __future__ import annotations

import argparse
import time

import torch

from lqrrepro.learn.dqn import td_target
from lqrrepro.learn.nets import init_q_net, mlp_backward, mlp_forward
from lqrrepro.learn.replay import Transitions

B, K, FEATURES = 16, 3, 3


def update_core(q_net, q_target, grads, batch, action_in, next_action_in):  # noqa: ANN001, ANN201
    """The DQN update of dqn.dqn_update up to the Adam step, on plain dicts of parameters."""
    y = td_target(q_target, batch, next_action_in, 0.99, 0.1)
    x = torch.cat([batch.feat, action_in], dim=-1)
    q, inputs = mlp_forward(q_net, x)
    diff = q.squeeze(-1) - y
    grad_q = torch.ones((), dtype=diff.dtype) / diff.shape[1] * (2.0 * diff)
    mlp_backward(q_net, inputs, q, grad_q.unsqueeze(-1), grads)
    return (diff**2).mean(dim=1)


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--calls", type=int, default=300)
    args = parser.parse_args()
    torch.set_num_threads(1)
    S = args.seeds
    gens = [torch.Generator().manual_seed(s) for s in range(S)]
    q_net = dict(init_q_net(FEATURES + 1, [400, 300], gens))  # plain tensors: dynamo traces dicts
    q_net = {k: v.detach() for k, v in q_net.items()}
    q_target = {k: v.clone() for k, v in q_net.items()}
    g = torch.Generator().manual_seed(123)
    batch = Transitions(
        obs=torch.randn(S, B, 2, dtype=torch.float64, generator=g),
        feat=torch.randn(S, B, FEATURES, generator=g),
        action=torch.randn(S, B, 1, dtype=torch.float64, generator=g),
        choice=torch.zeros(S, B, dtype=torch.int64),
        reward=torch.randn(S, B, generator=g),
        n_steps=torch.ones(S, B, dtype=torch.int64),
        next_obs=torch.randn(S, B, 2, dtype=torch.float64, generator=g),
        next_feat=torch.randn(S, B, FEATURES, generator=g),
        absorbing=torch.zeros(S, B, dtype=torch.bool),
    )
    action_in = torch.rand(S, B, 1, generator=g)
    next_action_in = torch.rand(S, B, K, 1, generator=g)

    def timed(fn, grads):  # noqa: ANN001, ANN202
        for _ in range(20):
            fn(q_net, q_target, grads, batch, action_in, next_action_in)
        t0 = time.perf_counter()
        for _ in range(args.calls):
            fn(q_net, q_target, grads, batch, action_in, next_action_in)
        return (time.perf_counter() - t0) / args.calls

    eager_grads = {k: torch.zeros_like(v) for k, v in q_net.items()}
    compiled_grads = {k: torch.zeros_like(v) for k, v in q_net.items()}
    eager_s = timed(update_core, eager_grads)
    compiled = torch.compile(update_core, fullgraph=True, dynamic=False)
    t0 = time.perf_counter()
    compiled(q_net, q_target, compiled_grads, batch, action_in, next_action_in)
    compile_s = time.perf_counter() - t0
    compiled_s = timed(compiled, compiled_grads)
    loss_e = update_core(q_net, q_target, eager_grads, batch, action_in, next_action_in)
    loss_c = compiled(q_net, q_target, compiled_grads, batch, action_in, next_action_in)
    same = torch.equal(loss_e, loss_c) and all(torch.equal(eager_grads[k], compiled_grads[k]) for k in q_net)
    worst = max(float((eager_grads[k] - compiled_grads[k]).abs().max()) for k in q_net)
    print(f"S = {S}, torch {torch.__version__}, one thread")
    print(f"eager     {1e6 * eager_s:8.0f} us per update")
    print(f"compiled  {1e6 * compiled_s:8.0f} us per update  ({eager_s / compiled_s:.2f}x eager)")
    print(f"compile   {compile_s:8.1f} s, first call")
    print(f"same bits as eager: {same} (largest gradient difference {worst:.3g})")


if __name__ == "__main__":
    main()

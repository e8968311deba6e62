"""Adam over batched parameters with a per-seed update mask (TF1 ``tf.train.AdamOptimizer`` semantics).

For each seed s with ``mask[s]`` true, at its own step count ``t = step[s] + 1``:

    m     <- beta1 m + (1 - beta1) g
    v     <- beta2 v + (1 - beta2) g^2
    lr_t  =  lr sqrt(1 - beta2^t) / (1 - beta1^t)
    theta <- theta - lr_t m / (sqrt(v) + eps)

This is TF1's formulation (``tf.train.AdamOptimizer``, which GRL c883b9e6 ``cfg/4layer_linear.py`` and
``cfg/4layer_tanh_ddpg.py`` use): ``eps`` is added to ``sqrt(v)`` *without* bias correction, where
PyTorch's ``torch.optim.Adam`` uses ``m_hat / (sqrt(v_hat) + eps)``. The two are the same update when
PyTorch's eps is ``eps_tf / sqrt(1 - beta2^t)``, so :func:`adam_step` runs PyTorch's fused CPU Adam
kernel (``torch._fused_adam_``, what ``torch.optim.Adam(fused=True)`` calls) with that eps.

Per-seed masks and step counts: the kernel takes a *list* of tensors, each with its own step. The
engine's networks are :class:`~lqrrepro.learn.nets.Net` s, one buffer (S, P) per network with each
seed's segment padded to whole vectors, and so are their gradients and moments. The updating seeds are
grouped by step count; each group's runs of adjacent seeds go to the kernel as one flat tensor each, and
masked seeds are left out, so their parameters, moments and step count stay bit-identical. When every
seed updates at the same step (the usual case) that is one kernel call on one tensor per buffer, and no
mask is looked at beyond ``mask.all()``. Every element goes through the kernel's vector path (segments
are whole vectors), where each lane computes alike, so a seed's result does not depend on the cohort it
is in. ``torch.optim.Adam(fused=True)`` itself cannot do this: it keeps one step count per parameter
tensor and would decay a masked seed's moments. Plain dicts of (S, ...) tensors (tests, and code that
builds its own) take the older path: each seed's slice of each tensor as its own kernel tensor.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

from lqrrepro.learn.nets import Net, Params, zeros_like_net


@dataclass
class AdamState:
    """Moments and step counts of one batched network."""

    m: Params
    "first moments, shaped like the parameters"
    v: Params
    "second moments"
    step: Tensor
    "(S,) int64 updates applied per seed"


def adam_init(params: Params) -> AdamState:
    """Zero moments and step counts for ``params``."""
    S = next(iter(params.values())).shape[0]
    device = next(iter(params.values())).device
    return AdamState(
        m=zeros_like_net(params),
        v=zeros_like_net(params),
        step=torch.zeros(S, dtype=torch.int64, device=device),
    )


def _seed_runs(seeds: list[int]) -> list[tuple[int, int]]:
    """Sorted seed indices as runs ``[start, stop)`` of adjacent seeds."""
    runs: list[tuple[int, int]] = []
    for s in seeds:
        if runs and runs[-1][1] == s:
            runs[-1] = (runs[-1][0], s + 1)
        else:
            runs.append((s, s + 1))
    return runs


def _step_groups(state: AdamState, mask: Tensor) -> tuple[Tensor, list[tuple[int, list[int]]]]:
    """The step counts after this update, and the updating seeds grouped by their new step count."""
    if bool(mask.all()):
        new_step = state.step + 1
        steps = new_step.tolist()
        if steps.count(steps[0]) == len(steps):
            return new_step, [(steps[0], list(range(len(steps))))]
    else:
        new_step = state.step + mask.to(torch.int64)
    groups: dict[int, list[int]] = {}  # step count -> the updating seeds at it, one pass
    for s, (t, chosen) in enumerate(zip(new_step.tolist(), mask.tolist(), strict=True)):
        if chosen:
            groups.setdefault(t, []).append(s)
    return new_step, sorted(groups.items())


@torch.no_grad()
def adam_step(
    params: Params,
    grads: dict[str, Tensor],
    state: AdamState,
    mask: Tensor,
    lr: float,
    beta1: float = 0.9,
    beta2: float = 0.999,
    eps: float = 1e-8,
) -> None:
    """One masked TF1-Adam step in place. ``mask`` (S,) bool: which seeds update."""
    if not hasattr(torch, "_fused_adam_"):
        return adam_step_reference(params, grads, state, mask, lr, beta1, beta2, eps)
    new_step, groups = _step_groups(state, mask)
    flat = isinstance(params, Net) and isinstance(state.m, Net) and isinstance(state.v, Net)
    if flat and not isinstance(grads, Net):  # gradients from elsewhere: into the buffer's layout
        buffer = zeros_like_net(params)
        with torch.no_grad():
            for k in params:
                buffer[k].copy_(grads[k])
        grads = buffer
    names = list(params)
    for t, group in groups:
        count = torch.tensor(float(t), device=state.step.device)
        if flat:
            runs = _seed_runs(group)
            tensors = [[b.flat[i:j].view(-1) for i, j in runs] for b in (params, grads, state.m, state.v)]
        else:
            tensors = [[b[k][s] for s in group for k in names] for b in (params, grads, state.m, state.v)]
        torch._fused_adam_(
            *tensors,
            [],
            [count] * len(tensors[0]),
            lr=lr,
            beta1=beta1,
            beta2=beta2,
            weight_decay=0.0,
            eps=eps / math.sqrt(1.0 - beta2**t),  # TF1's eps placement (module docstring)
            amsgrad=False,
            maximize=False,
        )
    if flat and params.precision != "fp32":
        # the kernel does not bump the parameters' version counter, which a bf16 network's cast copies
        # (nets.matmul_weights) are keyed on; an fp32 network reads nothing of it
        torch.autograd.graph.increment_version(params.flat)
    state.step.copy_(new_step)


@torch.no_grad()
def adam_step_reference(
    params: Params,
    grads: dict[str, Tensor],
    state: AdamState,
    mask: Tensor,
    lr: float,
    beta1: float = 0.9,
    beta2: float = 0.999,
    eps: float = 1e-8,
) -> None:
    """The TF1 equations written out over whole (S, ...) tensors (slower; the tests' reference).

    Only exactly rounded element-wise operations (mul, add, sub, div, sqrt; no fused multiply-add
    variants such as ``addcmul``) so a seed's result cannot depend on where its elements fall in a
    vectorised loop, i.e. on the cohort size.
    """
    step = state.step + mask.to(torch.int64)  # (S,)
    t = step.clamp(min=1).to(torch.float64)  # a masked seed at step 0 must not divide by 0
    lr_t = (lr * torch.sqrt(1.0 - beta2**t) / (1.0 - beta1**t)).to(torch.float32)  # (S,)
    frozen = torch.nonzero(~mask, as_tuple=True)[0]
    names = list(params)
    saved = []
    if frozen.numel():
        saved = [(params[k][frozen], state.m[k][frozen], state.v[k][frozen]) for k in names]  # copies
    for k in names:
        p, g, m, v = params[k], grads[k], state.m[k], state.v[k]
        m.mul_(beta1).add_(g * (1.0 - beta1))  # m <- beta1 m + (1 - beta1) g
        v.mul_(beta2).add_((g * g).mul_(1.0 - beta2))  # v <- beta2 v + (1 - beta2) g^2
        update = m / v.sqrt().add_(eps)  # m / (sqrt(v) + eps)
        p.sub_(update.mul_(lr_t.view((-1,) + (1,) * (p.dim() - 1))))  # theta <- theta - lr_t (...)
    if frozen.numel():
        for k, (p0, m0, v0) in zip(names, saved, strict=True):
            params[k][frozen] = p0
            state.m[k][frozen] = m0
            state.v[k][frozen] = v0
    state.step.copy_(step)

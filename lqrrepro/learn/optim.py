"""Adam over batched parameters with a per-seed update mask (TF1 ``tf.train.AdamOptimizer`` semantics).

For each seed s with ``mask[s]`` true, at its own step count ``t = step[s] + 1``:

    m     <- beta1 m + (1 - beta1) g
    v     <- beta2 v + (1 - beta2) g^2
    lr_t  =  lr sqrt(1 - beta2^t) / (1 - beta1^t)
    theta <- theta - lr_t m / (sqrt(v) + eps)

This is TF1's formulation (grl-facts 4): ``eps`` is added to ``sqrt(v)`` *without* bias correction, where
PyTorch's ``torch.optim.Adam`` uses ``m_hat / (sqrt(v_hat) + eps)``. The two are the same update when
PyTorch's eps is ``eps_tf / sqrt(1 - beta2^t)``, so :func:`adam_step` runs PyTorch's fused CPU Adam
kernel (``torch._fused_adam_``, what ``torch.optim.Adam(fused=True)`` calls) with that eps.

Per-seed masks and step counts: the kernel takes a *list* of tensors, each with its own step. We pass
each unmasked seed's slice ``p[s]`` (a view) as its own tensor, grouped by step count, and leave masked
seeds out of the list, so their parameters, moments and step count stay bit-identical. Because every
slice is processed as a separate tensor, a seed's result does not depend on the cohort it is in.
``torch.optim.Adam(fused=True)`` itself cannot do this: it keeps one step count per parameter tensor
and would decay a masked seed's moments. Measured on this 2-core machine (S = 10, [400, 300] Q net, one
thread): slices through the fused kernel 1.1 ms per update, ``torch.optim.Adam(fused=True)`` on the
whole tensors 0.85 ms (no masks), the default foreach Adam 4.8 ms, and :func:`adam_step_reference`
(plain tensor ops with ``torch.where`` masking) 6.1 ms.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

from lqrrepro.learn.nets import Params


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
        m={k: torch.zeros_like(p) for k, p in params.items()},
        v={k: torch.zeros_like(p) for k, p in params.items()},
        step=torch.zeros(S, dtype=torch.int64, device=device),
    )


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
    names = list(params)
    new_step = state.step + mask.to(torch.int64)
    groups: dict[int, list[int]] = {}  # step count -> the updating seeds at it, one pass
    for s, (t, chosen) in enumerate(zip(new_step.tolist(), mask.tolist(), strict=True)):
        if chosen:
            groups.setdefault(t, []).append(s)
    for t, group in sorted(groups.items()):
        count = torch.tensor(float(t), device=state.step.device)
        torch._fused_adam_(
            [params[k][s] for s in group for k in names],
            [grads[k][s] for s in group for k in names],
            [state.m[k][s] for s in group for k in names],
            [state.v[k][s] for s in group for k in names],
            [],
            [count] * (len(group) * len(names)),
            lr=lr,
            beta1=beta1,
            beta2=beta2,
            weight_decay=0.0,
            eps=eps / math.sqrt(1.0 - beta2**t),  # TF1's eps placement (module docstring)
            amsgrad=False,
            maximize=False,
        )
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

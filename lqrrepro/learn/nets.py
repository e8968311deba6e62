"""Batched multilayer perceptrons: one network per seed, all seeds in one tensor.

A network is a plain dict of tensors (``Params``): weights ``w{i}`` shaped ``(S, in, out)`` and biases
``b{i}`` shaped ``(S, 1, out)``. A layer is one ``torch.baddbmm`` over the seed axis (:func:`dense`), so
S seeds cost one batched matrix product per layer, and seed ``s`` only ever reads slice ``[s]``.

Initialisation is Keras' ``Dense`` default, which GRL's TensorFlow networks used (grl-facts 4): weights
Glorot-uniform, ``U(-l, l)`` with ``l = sqrt(6 / (fan_in + fan_out))``, biases zero. Every seed draws its
weights from its own ``torch.Generator``, layer by layer in order, so a seed's network does not depend on
which cohort it is in.

Networks (decisions.md "Learning protocol"):

- ``q_net``: Q(s, a), input ``[features(s), action input]``, ``400 relu -> 300 relu -> 1``.
- ``actor``: mu(s), ``400 relu -> 300 relu -> m tanh``.
- ``critic``: Q(s, a), ``features(s) -> 400 relu``; ``concat(h1, action input) -> 300 relu -> 1``
  (the action enters at the second layer).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import Tensor

Params = dict[str, Tensor]
"a batched network: ``w{i}`` (S, in, out) and ``b{i}`` (S, 1, out)"


def glorot_uniform(fan_in: int, fan_out: int, generators: Sequence[torch.Generator]) -> Tensor:
    """(S, fan_in, fan_out) Glorot-uniform weights, seed ``s`` drawn from ``generators[s]`` (float32, CPU)."""
    limit = math.sqrt(6.0 / (fan_in + fan_out))
    draws = [torch.rand((fan_in, fan_out), generator=g, dtype=torch.float32) for g in generators]
    return (torch.stack(draws) * 2.0 - 1.0) * limit


def init_layers(
    fans: Sequence[tuple[int, int]], generators: Sequence[torch.Generator], device: str | torch.device = "cpu"
) -> Params:
    """A batched stack of dense layers with Glorot weights and zero biases; ``fans[i] = (in_i, out_i)``."""
    S = len(generators)
    params: Params = {}
    for i, (fan_in, fan_out) in enumerate(fans):
        params[f"w{i}"] = glorot_uniform(fan_in, fan_out, generators).to(device)
        params[f"b{i}"] = torch.zeros((S, 1, fan_out), dtype=torch.float32, device=device)
    return params


def init_mlp(
    sizes: Sequence[int], generators: Sequence[torch.Generator], device: str | torch.device = "cpu"
) -> Params:
    """A batched MLP with layer widths ``sizes = [in, h1, ..., out]``."""
    return init_layers(list(zip(sizes[:-1], sizes[1:], strict=True)), generators, device)


def dense(b: Tensor, x: Tensor, w: Tensor) -> Tensor:
    """``b + x @ w`` per seed: b (S, 1, out), x (S, B, in), w (S, in, out) -> (S, B, out).

    For a batch of one seed and one output column, CPU ``baddbmm`` takes a different kernel (a
    matrix-vector product) than for two or more seeds, and the results differ in the last bits. Such a
    layer is therefore computed as a batch of two (the seed twice, the copy discarded), so a seed's
    numbers never depend on the size of its cohort; the copy gets a zero gradient, so the parameters'
    gradient is exactly the seed's own. Measured on this machine's CPU (MKL): every other layer shape
    of the paper's networks, forward and backward, is bit-identical between S = 1 and S >= 2;
    ``tests/test_learn_cohort.py`` checks the whole loop.
    """
    if x.shape[0] == 1 and w.shape[-1] == 1:
        return torch.baddbmm(torch.cat([b, b]), torch.cat([x, x]), torch.cat([w, w]))[:1]
    return torch.baddbmm(b, x, w)


def mlp(params: Params, x: Tensor, out: str = "linear") -> Tensor:
    """Forward pass: ReLU between layers, ``out`` = ``"linear"`` or ``"tanh"`` on the last.

    x: (S, B, in) -> (S, B, out).
    """
    n = len(params) // 2
    for i in range(n):
        x = dense(params[f"b{i}"], x, params[f"w{i}"])  # (S, B, out_i)
        if i < n - 1:
            x = torch.relu(x)
    return torch.tanh(x) if out == "tanh" else x


# ---- the paper's networks -------------------------------------------------------------------


def init_q_net(
    input_dim: int, hidden: Sequence[int], generators: Sequence[torch.Generator], device: str = "cpu"
) -> Params:
    """Q(s, a) with the action as an input and one output: ``[input_dim, *hidden, 1]``."""
    return init_mlp([input_dim, *hidden, 1], generators, device)


def init_actor(
    feature_dim: int,
    action_dim: int,
    hidden: Sequence[int],
    generators: Sequence[torch.Generator],
    device: str = "cpu",
) -> Params:
    """mu(s): ``[feature_dim, *hidden, action_dim]``, tanh output (use ``mlp(..., out="tanh")``)."""
    return init_mlp([feature_dim, *hidden, action_dim], generators, device)


def init_critic(
    feature_dim: int,
    action_dim: int,
    hidden: Sequence[int],
    generators: Sequence[torch.Generator],
    device: str = "cpu",
) -> Params:
    """DDPG critic: ``feature_dim -> h1``; ``h1 + action_dim -> h2 -> ... -> 1`` (action at layer 2)."""
    h = list(hidden)
    fans = [(feature_dim, h[0]), (h[0] + action_dim, h[1])]
    fans += list(zip(h[1:-1], h[2:], strict=True)) + [(h[-1], 1)]
    return init_layers(fans, generators, device)


def critic(params: Params, features: Tensor, action_in: Tensor) -> Tensor:
    """Q(s, a) of the DDPG critic. features (S, B, f), action_in (S, B, m) normalised -> (S, B)."""
    n = len(params) // 2
    h = torch.relu(dense(params["b0"], features, params["w0"]))  # (S, B, h1)
    h = torch.cat([h, action_in], dim=-1)  # (S, B, h1 + m)
    for i in range(1, n):
        h = dense(params[f"b{i}"], h, params[f"w{i}"])
        if i < n - 1:
            h = torch.relu(h)
    return h.squeeze(-1)  # (S, B)


def q_values(params: Params, features: Tensor, action_in: Tensor) -> Tensor:
    """Q(s, a_j) for k candidate actions per state, one forward pass each.

    features (S, B, f), action_in (S, B, k, a) -> (S, B, k).
    """
    S, B, k, _ = action_in.shape
    x = torch.cat([features.unsqueeze(2).expand(S, B, k, features.shape[-1]), action_in], dim=-1)
    return mlp(params, x.reshape(S, B * k, -1)).reshape(S, B, k)  # (S, B, k)


def select(params: Params, index: Tensor) -> Params:
    """The networks of a subset of seeds, as copies: ``index`` (S',) long."""
    return {k: v.index_select(0, index) for k, v in params.items()}


def clone(params: Params) -> Params:
    """A detached copy (a target network)."""
    return {k: v.detach().clone() for k, v in params.items()}

"""Batched multilayer perceptrons: one network per seed, all seeds in one tensor.

A network is a dict of tensors (``Params``): weights ``w{i}`` shaped ``(S, in, out)`` and biases
``b{i}`` shaped ``(S, 1, out)``. A layer is one ``torch.baddbmm`` over the seed axis (:func:`dense`), so
S seeds cost one batched matrix product per layer, and seed ``s`` only ever reads slice ``[s]``.

The networks the engine trains are :class:`Net` s: the same dict, whose tensors are views of one buffer
``flat`` (S, P) holding every parameter of every seed, seed-major, each seed's segment padded to a
multiple of :data:`ALIGN` floats. Gradients and Adam moments live in buffers of the same layout
(:func:`zeros_like_net`), so one Adam step is one fused kernel call over contiguous memory, and a seed's
segment always starts on a cache line and ends on a vector boundary whatever its place in the cohort:
the kernel's vector path handles every element of every seed the same way (its scalar tail, which
computes in double, never runs). :func:`mlp_forward` / :func:`mlp_backward` and :func:`critic_forward` /
:func:`critic_backward` are the training passes: autograd's formulas for these layers written out, the
parameter gradients written straight into the gradient buffer, no graph and no per-update allocation of
gradients.

Initialisation is Keras' ``Dense`` default, which GRL's TensorFlow networks used (GRL c883b9e6
``cfg/4layer_linear.py``, ``cfg/4layer_tanh_ddpg.py``): weights
Glorot-uniform, ``U(-l, l)`` with ``l = sqrt(6 / (fan_in + fan_out))``, biases zero. Every seed draws its
weights from its own ``torch.Generator``, layer by layer in order, so a seed's network does not depend on
which cohort it is in.

Matrix-product precision (``network.matmul_precision``): a :class:`Net` made with ``precision="bf16"``
keeps its fp32 buffer (the master weights; gradients and Adam moments stay fp32 too) and contiguous
bfloat16 copies of its large weight matrices (both sides at least :data:`BF16_MIN_DIM`: the 400 x 300
layers), which :func:`matmul_weights` casts again whenever the buffer changed (torch's version counter
of ``flat`` says so). The forward products ``x @ W`` and the backward's ``g @ W^T`` of those layers round
``x`` / ``g`` to bf16 and multiply with fp32 accumulation (oneDNN; AMX where the CPU has it), the
product rounded to bf16 and widened to fp32; biases, activations, the loss, the weight gradients
``x^T g`` and Adam are fp32. Measured on this project's CPU (Xeon with AMX, one thread, S = 10): bf16
products of the small input and output layers (4 x 400, 300 x 1) are slower than fp32 ones, so are
weight gradients computed in bf16 once they are cast back into the fp32 gradient buffer, and so is any
bf16 product whose weight is a strided view (torch copies it first), hence contiguous copies.
``"fp32"`` is the default and computes exactly as before the setting existed.

Networks (the layers of those two files; docs/fidelity.md, "Learning"):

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


MATMUL_PRECISIONS = ("fp32", "bf16")
"``network.matmul_precision``: what the matrix products compute in (module docstring)"

BF16_MIN_DIM = 64
"a weight matrix with both sides at least this long is multiplied in bf16 by a bf16 network"

ALIGN = 16
"floats: a 64-byte cache line, and a whole number of the fused Adam kernel's vectors (AVX-512: 16, AVX2: 8)"


class Net(dict[str, Tensor]):
    """A batched network whose tensors are views of one buffer ``flat`` (S, P), seed-major.

    ``layout`` maps each name to ``(offset, shape)`` inside a seed's segment of P floats (P a multiple of
    :data:`ALIGN`; the padding stays zero). It iterates, indexes and checkpoints like a plain ``Params``.
    """

    flat: Tensor
    layout: dict[str, tuple[int, tuple[int, ...]]]
    precision: str = "fp32"
    "what its matrix products compute in (:data:`MATMUL_PRECISIONS`)"

    @staticmethod
    def from_flat(
        flat: Tensor, layout: dict[str, tuple[int, tuple[int, ...]]], precision: str = "fp32"
    ) -> Net:
        if precision not in MATMUL_PRECISIONS:
            raise ValueError(f"unknown matmul precision {precision!r}; valid: {', '.join(MATMUL_PRECISIONS)}")
        net = Net()
        net.flat, net.layout, net.precision = flat, layout, precision
        S = flat.shape[0]
        for name, (offset, shape) in layout.items():
            size = math.prod(shape)
            net[name] = flat[:, offset : offset + size].view(S, *shape)
        return net


def net_layout(shapes: dict[str, tuple[int, ...]]) -> tuple[dict[str, tuple[int, tuple[int, ...]]], int]:
    """Offsets of per-seed tensor shapes packed in order, and the padded segment length P."""
    layout, offset = {}, 0
    for name, shape in shapes.items():
        layout[name] = (offset, tuple(shape))
        offset += math.prod(shape)
    return layout, -(-offset // ALIGN) * ALIGN


def matmul_weights(net: Params) -> Params:
    """The tensors ``net``'s matrix products read: ``net`` itself, or for a bf16 :class:`Net` a dict with
    contiguous bf16 copies of its large weights (module docstring) and its own tensors otherwise, cast
    again only when ``net.flat`` changed since (its version counter, which every in-place write through
    any view bumps: target copies, checkpoint restores, and :func:`~lqrrepro.learn.optim.adam_step`)."""
    if not isinstance(net, Net) or net.precision == "fp32":
        return net
    low: dict[str, Tensor] | None = getattr(net, "low", None)
    version = net.flat._version
    if low is None:
        low = net.low = dict(net)
        for name, t in net.items():
            if name.startswith("w") and min(t.shape[1:]) >= BF16_MIN_DIM:
                low[name] = torch.empty(t.shape, dtype=torch.bfloat16, device=t.device)
    elif net.low_version == version:
        return low
    for name, t in low.items():
        if t.dtype == torch.bfloat16:
            t.copy_(net[name])
    net.low_version = version
    return low


def zeros_like_net(net: Params) -> Params:
    """Zeros shaped like ``net``: a :class:`Net` of the same layout for a Net (gradients, moments)."""
    if isinstance(net, Net):
        return Net.from_flat(torch.zeros_like(net.flat), net.layout)
    return {k: torch.zeros_like(p) for k, p in net.items()}


def gradient_buffer(net: Params) -> Params:
    """Where the training passes write ``net``'s gradients: kept with a :class:`Net` (made on first use),
    a fresh zero dict for a plain one."""
    if not isinstance(net, Net):
        return zeros_like_net(net)
    grads = getattr(net, "grad", None)
    if grads is None:
        grads = net.grad = zeros_like_net(net)
    return grads


def init_layers(
    fans: Sequence[tuple[int, int]],
    generators: Sequence[torch.Generator],
    device: str | torch.device = "cpu",
    precision: str = "fp32",
) -> Net:
    """A batched stack of dense layers with Glorot weights and zero biases; ``fans[i] = (in_i, out_i)``.

    ``precision``: what its matrix products compute in (the weights are fp32 either way)."""
    S = len(generators)
    shapes: dict[str, tuple[int, ...]] = {}
    for i, (fan_in, fan_out) in enumerate(fans):
        shapes[f"w{i}"], shapes[f"b{i}"] = (fan_in, fan_out), (1, fan_out)
    layout, P = net_layout(shapes)
    net = Net.from_flat(torch.zeros((S, P), dtype=torch.float32, device=device), layout, precision)
    with torch.no_grad():
        for i, (fan_in, fan_out) in enumerate(fans):
            net[f"w{i}"].copy_(glorot_uniform(fan_in, fan_out, generators))  # biases stay zero
    return net


def init_mlp(
    sizes: Sequence[int],
    generators: Sequence[torch.Generator],
    device: str | torch.device = "cpu",
    precision: str = "fp32",
) -> Net:
    """A batched MLP with layer widths ``sizes = [in, h1, ..., out]``."""
    return init_layers(list(zip(sizes[:-1], sizes[1:], strict=True)), generators, device, precision)


def dense(b: Tensor, x: Tensor, w: Tensor) -> Tensor:
    """``b + x @ w`` per seed: b (S, 1, out), x (S, B, in), w (S, in, out) -> (S, B, out).

    For a batch of one seed and one output column, CPU ``baddbmm`` takes a different kernel (a
    matrix-vector product) than for two or more seeds, and the results differ in the last bits. Such a
    layer is therefore computed as a batch of two (the seed twice, the copy discarded, each operand's
    inner layout kept by :func:`_twice`), so a seed's numbers never depend on the size of its cohort;
    the copy gets a zero gradient, so the parameters' gradient is exactly the seed's own.
    ``tests/test_kernels.py`` sweeps every product the engine makes over S = 1..8 on the running CPU,
    and ``tests/test_learn_cohort.py`` checks the whole loop.

    A bf16 ``w`` (from :func:`matmul_weights` of a bf16 network) makes it ``b + bf16(x) @ w`` in fp32.
    """
    if w.dtype == torch.bfloat16:
        return _bmm(x, w) + b
    if x.shape[0] == 1 and w.shape[-1] == 1:
        return torch.baddbmm(_twice(b), _twice(x), _twice(w))[:1]
    return torch.baddbmm(b, x, w)


def _bmm(a: Tensor, b: Tensor, out: Tensor | None = None) -> Tensor:
    """``a @ b`` per seed, into ``out`` (a view of a :class:`Net` buffer) if given.

    Into a buffer view, torch multiplies seed by seed (one ``mm`` each; a strided result rules out the
    batched kernel), and a seed alone gives the same bits (measured for every layer shape of the paper's
    networks). Into a new tensor, the batched kernel runs, and a batch of one seed with a unit dimension
    is computed as a batch of two (the seed twice), as in :func:`dense`.

    With a bf16 ``b`` (a weight of a bf16 network): ``a`` rounded to bf16, the batched bf16 kernel, the
    product widened to fp32. The bf16 kernel gives a lone seed other bits than a batch for some shapes
    with no unit dimension too (``g @ w^T`` of the 300 x 400 layer, measured), so a lone seed is always
    computed as a batch of two there.
    """
    if b.dtype == torch.bfloat16:
        a, b = a.to(torch.bfloat16), b.to(torch.bfloat16)
        if a.shape[0] == 1:
            product = torch.bmm(_twice(a), _twice(b))[:1]
        else:
            product = torch.bmm(a, b)
        return product.float()
    if out is not None:
        return torch.bmm(a, b, out=out)
    if a.shape[0] == 1 and 1 in (a.shape[1], a.shape[2], b.shape[2]):
        return torch.bmm(_twice(a), _twice(b))[:1]
    return torch.bmm(a, b)


def _twice(t: Tensor) -> Tensor:
    """(1, m, n) -> (2, m, n), the seed twice, in the same inner layout (a transposed view stays one):
    the kernels' paths follow the operands' layout (bf16's blocking; on AVX2 CPUs MKL's fp32 path for a
    one-column transposed operand, DDPG's ``g @ W^T``), and the lone seed must match a cohort's."""
    if t.dim() == 3 and t.stride(-2) == 1 and t.stride(-1) != 1:
        return torch.cat([t.mT, t.mT]).mT
    return torch.cat([t, t])


def mlp(params: Params, x: Tensor, out: str = "linear") -> Tensor:
    """Forward pass: ReLU between layers, ``out`` = ``"linear"`` or ``"tanh"`` on the last.

    x: (S, B, in) -> (S, B, out). The layers are :func:`mlp_forward`'s (one place for them); the inputs it
    keeps for a backward are dropped here.
    """
    return mlp_forward(params, x, out)[0]


# ---- the paper's networks -------------------------------------------------------------------


def init_q_net(
    input_dim: int,
    hidden: Sequence[int],
    generators: Sequence[torch.Generator],
    device: str = "cpu",
    precision: str = "fp32",
) -> Net:
    """Q(s, a) with the action as an input and one output: ``[input_dim, *hidden, 1]``."""
    return init_mlp([input_dim, *hidden, 1], generators, device, precision)


def init_actor(
    feature_dim: int,
    action_dim: int,
    hidden: Sequence[int],
    generators: Sequence[torch.Generator],
    device: str = "cpu",
    precision: str = "fp32",
) -> Net:
    """mu(s): ``[feature_dim, *hidden, action_dim]``, tanh output (use ``mlp(..., out="tanh")``)."""
    return init_mlp([feature_dim, *hidden, action_dim], generators, device, precision)


def init_critic(
    feature_dim: int,
    action_dim: int,
    hidden: Sequence[int],
    generators: Sequence[torch.Generator],
    device: str = "cpu",
    precision: str = "fp32",
) -> Net:
    """DDPG critic: ``feature_dim -> h1``; ``h1 + action_dim -> h2 -> ... -> 1`` (action at layer 2)."""
    h = list(hidden)
    fans = [(feature_dim, h[0]), (h[0] + action_dim, h[1])]
    fans += list(zip(h[1:-1], h[2:], strict=True)) + [(h[-1], 1)]
    return init_layers(fans, generators, device, precision)


def critic(params: Params, features: Tensor, action_in: Tensor) -> Tensor:
    """Q(s, a) of the DDPG critic. features (S, B, f), action_in (S, B, m) normalised -> (S, B)."""
    n, weights = len(params) // 2, matmul_weights(params)
    h = torch.relu_(dense(params["b0"], features, weights["w0"]))  # (S, B, h1)
    h = torch.cat([h, action_in], dim=-1)  # (S, B, h1 + m)
    for i in range(1, n):
        h = dense(params[f"b{i}"], h, weights[f"w{i}"])
        if i < n - 1:
            h = torch.relu_(h)
    return h.squeeze(-1)  # (S, B)


def q_values(params: Params, features: Tensor, action_in: Tensor) -> Tensor:
    """Q(s, a_j) for k candidate actions per state, one forward pass each.

    features (S, B, f), action_in (S, B, k, a) -> (S, B, k).
    """
    S, B, k, _ = action_in.shape
    x = torch.cat([features.unsqueeze(2).expand(S, B, k, features.shape[-1]), action_in], dim=-1)
    return mlp(params, x.reshape(S, B * k, -1)).reshape(S, B, k)  # (S, B, k)


# ---- training passes: forward with the activations kept, backward into a gradient buffer ----------


def mlp_forward(params: Params, x: Tensor, out: str = "linear") -> tuple[Tensor, list[Tensor]]:
    """The forward pass of :func:`mlp`, also returning each layer's input (S, B, in_i) for the backward."""
    n, weights = len(params) // 2, matmul_weights(params)
    inputs = []
    for i in range(n):
        inputs.append(x)
        x = dense(params[f"b{i}"], x, weights[f"w{i}"])
        if i < n - 1:
            x = torch.relu_(x)
    return (torch.tanh(x) if out == "tanh" else x), inputs


def _dense_backward(params: Params, i: int, x: Tensor, g: Tensor, grads: Params | None) -> None:
    """Layer i's parameter gradients for output gradient g (S, B, out): baddbmm's autograd formulas,
    ``dW = x^T g`` and ``db = sum_b g`` (autograd's reduction of the broadcast bias), fp32 in both
    precisions."""
    if grads is not None:
        _bmm(x.transpose(1, 2), g, out=grads[f"w{i}"])
        grads[f"b{i}"].copy_(g.sum(dim=1, keepdim=True))


def _relu_backward(g: Tensor, h: Tensor) -> Tensor:
    """ReLU's autograd backward, ``threshold_backward``: g where the ReLU output h is positive, else 0."""
    return torch.ops.aten.threshold_backward(g, h, 0)


def mlp_backward(
    params: Params,
    inputs: list[Tensor],
    y: Tensor,
    grad_y: Tensor,
    grads: Params | None,
    out: str = "linear",
    input_grad: bool = False,
) -> Tensor | None:
    """Backward of :func:`mlp_forward`: parameter gradients into ``grads`` (None: skip them); the gradient
    of the input (S, B, in) if ``input_grad``. ``y`` is the forward's output (tanh's backward reads it)."""
    n, weights = len(params) // 2, matmul_weights(params)
    g = torch.ops.aten.tanh_backward(grad_y, y) if out == "tanh" else grad_y
    for i in reversed(range(n)):
        _dense_backward(params, i, inputs[i], g, grads)
        if i == 0 and not input_grad:
            return None
        g = _bmm(g, weights[f"w{i}"].transpose(1, 2))  # (S, B, in_i)
        if i > 0:
            g = _relu_backward(g, inputs[i])
    return g


def critic_forward(params: Params, features: Tensor, action_in: Tensor) -> tuple[Tensor, list[Tensor]]:
    """:func:`critic` (same bits) with the layer inputs kept. -> (S, B), inputs."""
    n, weights = len(params) // 2, matmul_weights(params)
    h = torch.relu_(dense(params["b0"], features, weights["w0"]))
    h = torch.cat([h, action_in], dim=-1)
    inputs = [features, h]
    for i in range(1, n):
        h = dense(params[f"b{i}"], h, weights[f"w{i}"])
        if i < n - 1:
            h = torch.relu_(h)
            inputs.append(h)
    return h.squeeze(-1), inputs


def critic_backward(
    params: Params, inputs: list[Tensor], grad_q: Tensor, grads: Params | None, action_grad: bool = False
) -> Tensor | None:
    """Backward of :func:`critic_forward` for grad_q (S, B): parameter gradients into ``grads`` (None:
    skip them, and the first layer too); the gradient of the action input (S, B, m) if ``action_grad``,
    through the action's rows of the second layer only."""
    n, weights = len(params) // 2, matmul_weights(params)
    g = grad_q.unsqueeze(-1)  # (S, B, 1)
    for i in reversed(range(1, n)):
        _dense_backward(params, i, inputs[i], g, grads)
        if i == 1:
            break
        g = _relu_backward(_bmm(g, weights[f"w{i}"].transpose(1, 2)), inputs[i])
    h1 = params["b0"].shape[-1]
    if weights["w1"].dtype == torch.bfloat16:  # one product through both row blocks (slices copy in bf16)
        both = _bmm(g, weights["w1"].transpose(1, 2))  # (S, B, h1 + m)
        ga, g_h = (both[..., h1:] if action_grad else None), both[..., :h1]
    else:
        ga = _bmm(g, weights["w1"][:, h1:].transpose(1, 2)) if action_grad else None
        g_h = None if grads is None else _bmm(g, weights["w1"][:, :h1].transpose(1, 2))
    if grads is not None:
        gh = _relu_backward(g_h, inputs[1][..., :h1])
        _dense_backward(params, 0, inputs[0], gh, grads)
    return ga


def select(params: Params, index: Tensor) -> Params:
    """The networks of a subset of seeds, as copies: ``index`` (S',) long (a :class:`Net` of a bf16 Net,
    so a test policy computes in its learner's precision; plain tensors otherwise, as always)."""
    if isinstance(params, Net) and params.precision != "fp32":
        return Net.from_flat(params.flat.detach().index_select(0, index), params.layout, params.precision)
    return {k: v.index_select(0, index) for k, v in params.items()}


def clone(params: Params) -> Params:
    """A detached copy (a target network), in the same layout."""
    if isinstance(params, Net):
        return Net.from_flat(params.flat.detach().clone(), params.layout, params.precision)
    return {k: v.detach().clone() for k, v in params.items()}

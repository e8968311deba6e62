"""Kernels and CPUs: every matrix product the engine makes, swept over cohort sizes on the running CPU;
the pinned code path and what attempts record of it (issue 20; docs/fidelity.md, "Cohort invariance
and CPUs").

The products are recorded from short cohorts of 3 seeds of the paper's networks (so their operands
have a cohort's layout: views of the parameter buffer, transposed weights), then
replayed with fresh operands of the same inner shape and strides at S = 1..8. Torch's own ``bmm`` /
``baddbmm`` may give seed 0 other bits at S = 1 than at S >= 2 (on AVX2-only CPUs, MKL's path for a
lone matrix with one column differs); the report says which. The engine's products (``nets.dense``,
``nets._bmm``) must give the same bits at every S.
"""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest
import torch
from torch.utils._python_dispatch import TorchDispatchMode

from lqrrepro import kernels
from lqrrepro.learn import nets
from lqrrepro.learn.cohort import train_cohort
from lqrrepro.learn.sink import ListSink
from lqrrepro.recipe import load_recipe

torch.set_num_threads(1)

SHORT = {  # a few updates of the paper's networks and batch sizes; lengths only
    "pendulum": ["pendulum.steps_per_episode=12", "pendulum.protocol.learning_episodes=1"],
    "cartpole": ["cartpole.steps_per_episode=12", "cartpole.protocol.learning_episodes=1"],
    "flyer": ["flyer.steps_per_episode=12", "flyer.protocol.learning_steps=12"],
}
COMMON = ["protocol.test_interval=1", "ddpg.warmup_transitions=4", "dqn.warmup_transitions=4"]
VARIANTS = ("DQN", "DQN-LQR-IA", "DDPG", "DDPG-LQR-IA")  # every network and candidate count
RECORDED_S = 3

Layout = tuple[tuple[int, ...], tuple[int, ...]]
"an operand's (shape, strides)"


class _RecordProducts(TorchDispatchMode):
    """Every ``bmm`` / ``baddbmm`` of a cohort of RECORDED_S seeds: op, operand layouts, into a view."""

    def __init__(self) -> None:
        super().__init__()
        self.products: set[tuple[str, tuple[Layout, ...], bool]] = set()

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):  # type: ignore[override]
        kwargs = kwargs or {}
        name = func.overloadpacket.__name__
        tensors = [a for a in args if isinstance(a, torch.Tensor)] + (
            [kwargs["out"]] if "out" in kwargs else []
        )
        if name in ("bmm", "baddbmm") and tensors and tensors[0].shape[0] == RECORDED_S:
            if tensors[-1].dtype == torch.float32:
                layouts = tuple((tuple(t.shape[1:]), tuple(t.stride())) for t in tensors)
                self.products.add((name, layouts, "out" in kwargs))
        return func(*args, **kwargs)


@pytest.fixture(scope="module")
def engine_products() -> list[tuple[str, tuple[Layout, ...], bool]]:
    recorder = _RecordProducts()
    with recorder:
        for env, lengths in SHORT.items():
            recipe = load_recipe("paper", COMMON + lengths)
            for variant in VARIANTS:
                train_cohort(recipe, variant, env, list(range(RECORDED_S)), ListSink())
    return sorted(recorder.products)


def _operand(layout: Layout, S: int, gen: torch.Generator) -> torch.Tensor:
    """Seeds 0..S-1 of an operand with the recorded inner shape and strides (and seed stride), seed
    0's values the same for every S."""
    shape, stride = layout
    span = sum((n - 1) * st for n, st in zip(shape, stride[1:], strict=True)) + 1
    seed_stride = max(stride[0], span)
    values = torch.rand(seed_stride, generator=gen) * 2 - 1
    buffer = torch.cat([values] + [torch.rand(seed_stride, generator=gen) for _ in range(S - 1)])
    return buffer.as_strided((S, *shape), (seed_stride, *stride[1:]))


def _products(op: str, into_view: bool) -> tuple[Callable, Callable]:
    """(torch's own product, the engine's) for one recorded call."""
    if op == "baddbmm":
        return torch.baddbmm, nets.dense
    if into_view:
        return (lambda a, b, out: torch.bmm(a, b, out=out)), (lambda a, b, out: nets._bmm(a, b, out=out))
    return torch.bmm, nets._bmm


def _seed0(op: str, layouts: tuple[Layout, ...], into_view: bool, S: int, engine: bool) -> torch.Tensor:
    operands = [_operand(layout, S, torch.Generator().manual_seed(i)) for i, layout in enumerate(layouts)]
    raw, ours = _products(op, into_view)
    if into_view:
        *inputs, out = operands
        (ours if engine else raw)(*inputs, out)
        return out[0].clone()
    return (ours if engine else raw)(*operands)[0].clone()


def test_every_engine_product_gives_seed_0_the_same_bits_at_every_cohort_size(engine_products, capsys):
    assert len(engine_products) >= 10, engine_products  # forward, backward, into views, every network
    assert any(into for _, _, into in engine_products)  # the weight gradients x^T g
    assert any(lay[-1][1][-2] == 1 and lay[-1][1][-1] != 1 for _, lay, _ in engine_products)  # W^T
    torch_differs, engine_differs = [], []
    for op, layouts, into_view in engine_products:
        alone = {engine: _seed0(op, layouts, into_view, 1, engine) for engine in (False, True)}
        for S in range(2, 9):
            for engine, differs in ((False, torch_differs), (True, engine_differs)):
                if not torch.equal(_seed0(op, layouts, into_view, S, engine), alone[engine]):
                    differs.append((op, [lay[0] for lay in layouts], [lay[1] for lay in layouts], S))
    with capsys.disabled():
        print(f"\n{kernels.cpu_model()} ({kernels.cpu_isa()}; {kernels.kernel_path()}): "
              f"{len(engine_products)} engine products swept over S = 1..8")  # fmt: skip
        inner = sorted(
            {(op, str(shapes), str([st[1:] for st in strides])) for op, shapes, strides, _ in torch_differs}
        )
        for op, shapes, strides in inner:  # one line per product, whatever the seed stride of its operands
            print(f"  torch.{op} {shapes}, inner strides {strides}: seed 0 differs between S = 1 and S >= 2")
        if not inner:
            print("  torch's own products: seed 0 the same at every S on this CPU")
        print(f"  the engine's (nets.dense, nets._bmm): {len(engine_differs)} differ")
    assert engine_differs == [], engine_differs


def test_the_engine_computes_a_lone_seed_as_a_cohort_would_for_every_unit_dimension():
    """The lone-seed doubling keeps each operand's inner layout (a transposed weight stays one), so the
    product takes the kernel a cohort takes; checked against a cohort of 2 directly."""
    gen = torch.Generator().manual_seed(3)
    w_t = (torch.rand(2, 1, 300, generator=gen) - 0.5).transpose(1, 2)  # (2, 300, 1), a W^T view
    g = torch.rand(2, 16, 300, generator=gen) - 0.5
    pair = nets._bmm(g, w_t)
    alone = nets._bmm(g[:1], w_t[:1])
    assert torch.equal(alone[0], pair[0])
    b, x, w = (
        torch.zeros(2, 1, 1),
        torch.rand(2, 16, 300, generator=gen),
        torch.rand(2, 300, 1, generator=gen),
    )
    assert torch.equal(nets.dense(b[:1], x[:1], w[:1])[0], nets.dense(b, x, w)[0])


def _run_python(code: str, **env: str) -> subprocess.CompletedProcess:
    full = {k: v for k, v in os.environ.items() if not k.startswith(("MKL_", "ATEN_", "ONEDNN_", "NPY_"))}
    full.pop(kernels.KERNELS_ENV, None)
    full.update(env)
    return subprocess.run([sys.executable, "-c", code], env=full, capture_output=True, text=True, check=True)


def _in_subprocess(code: str, **env: str) -> str:
    return _run_python(code, **env).stdout.strip()


def test_import_pins_the_avx2_path_unless_told_otherwise():
    probe = (
        "import lqrrepro, os; from lqrrepro import kernels; "
        "print(os.environ.get('MKL_CBWR'), kernels.kernel_path())"
    )
    pinned = _in_subprocess(probe)
    assert pinned.startswith("AVX2 avx2 mkl=AVX2 aten=AVX2 numpy=")
    assert "X86_V4" not in pinned  # NumPy's AVX-512 group is off, where the CPU has it or not
    native = _in_subprocess(probe, LQRREPRO_KERNELS="native")
    assert native.startswith("None native mkl=auto aten=")
    mine = _in_subprocess(probe, MKL_CBWR="COMPATIBLE")  # a variable the user set wins
    assert mine.startswith("COMPATIBLE avx2 mkl=COMPATIBLE")


def test_importing_lqrrepro_after_numpy_warns_where_numpy_kept_its_avx512_loops():
    # NumPy fixes its loops at import: imported first, it keeps AVX-512 where the CPU has it (the suite's
    # first test module did so until conftest.py imported lqrrepro first, and two pinned runs moved)
    path = "from lqrrepro import kernels; print(kernels.kernel_path())"
    late = _run_python(f"import numpy, lqrrepro; {path}")
    kept = "numpy=X86_V4" in late.stdout
    assert kept == ("avx512" in kernels.cpu_isa().split())
    warned = "lqrrepro was imported after NumPy (its AVX-512 loops are on)" in late.stderr
    assert warned == kept, late.stderr
    first = _run_python(f"import lqrrepro, numpy; {path}")
    assert "numpy=X86_V4" not in first.stdout and first.stderr == ""
    meant = _run_python(f"import numpy, lqrrepro; {path}", LQRREPRO_KERNELS="native")
    assert meant.stderr == ""


def test_an_unknown_kernel_path_is_one_line_and_exit_2(tmp_path):
    env = {k: v for k, v in os.environ.items() if k != kernels.KERNELS_ENV}
    env[kernels.KERNELS_ENV] = "avx9"
    r = subprocess.run(
        [str(Path(sys.executable).parent / "lqrrepro"), "--db", f"sqlite:///{tmp_path}/x.db", "status"],
        env=env, capture_output=True, text=True,
    )  # fmt: skip
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
    assert "LQRREPRO_KERNELS='avx9'" in r.stderr and "valid: avx2, native" in r.stderr
    assert not (tmp_path / "x.db").exists()


def test_cpu_model_and_isa_are_read_from_this_machine():
    assert kernels.cpu_model() and kernels.cpu_model() != "x86_64" or not os.path.exists("/proc/cpuinfo")
    isa = kernels.cpu_isa().split()
    with open("/proc/cpuinfo", encoding="utf-8") as f:
        flags = next(line for line in f if line.startswith("flags")).split()
    assert ("avx2" in isa) == ("avx2" in flags) and ("avx512" in isa) == ("avx512f" in flags)

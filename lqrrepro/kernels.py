"""Which CPU code paths the numerical libraries take, and the CPU that ran them.

A run's numbers depend on the kernels its matrix products, reductions and transcendental functions take.
MKL (torch's fp32 products), ATen (torch's own element-wise and reduction kernels), oneDNN (the bf16
products) and NumPy (the tasks' dynamics) each pick a code path from the CPU's instruction set at
start-up: AVX2 on an AMD EPYC or an older Xeon, AVX-512 or AMX on a newer Xeon. Different paths sum in
different orders, so the same run gives other bits on another CPU.

:func:`pin` fixes every one of them to the AVX2 path, which every x86 CPU PyTorch's CPU build targets
has, through the libraries' own switches (``MKL_CBWR``, ``ATEN_CPU_CAPABILITY``, ``ONEDNN_MAX_CPU_ISA``,
``NPY_DISABLE_CPU_FEATURES``). They are read when each library first starts its kernels, so the pin has
to be in the environment before torch and NumPy are imported: ``import lqrrepro`` sets it (unless
``LQRREPRO_KERNELS=native``), and worker processes inherit it. A variable the user set already wins.

What was in effect is recorded on every attempt (:func:`kernel_path`), with the CPU's model and
instruction set (:func:`cpu_model`, :func:`cpu_isa`), so a reader can tell which machine made a
number and on which path. What holds across machines and what was measured: docs/fidelity.md,
"Cohort invariance and CPUs".
"""

from __future__ import annotations

import os
import platform
import sys

KERNEL_PINS: dict[str, dict[str, str]] = {
    "avx2": {
        "MKL_CBWR": "AVX2",
        "ATEN_CPU_CAPABILITY": "avx2",
        "ONEDNN_MAX_CPU_ISA": "AVX2",
        # NumPy 2.x's groups above AVX2 (X86_V3): AVX-512 and its later extensions
        "NPY_DISABLE_CPU_FEATURES": "X86_V4 AVX512_ICL AVX512_SPR",
    },
    "native": {},
}
"``LQRREPRO_KERNELS`` -> the environment that pins the libraries' code paths (native: each its own pick)"

DEFAULT_KERNELS = "avx2"
KERNELS_ENV = "LQRREPRO_KERNELS"


def requested_kernels() -> str:
    """The pin ``LQRREPRO_KERNELS`` asks for (default :data:`DEFAULT_KERNELS`); ValueError if unknown."""
    name = os.environ.get(KERNELS_ENV, DEFAULT_KERNELS).strip().lower() or DEFAULT_KERNELS
    if name not in KERNEL_PINS:
        raise ValueError(f"{KERNELS_ENV}={name!r} is not a kernel path; valid: {', '.join(KERNEL_PINS)}")
    return name


def pin(name: str | None = None) -> str:
    """Put the pin ``name`` (default: :func:`requested_kernels`) into ``os.environ``, keeping any of its
    variables the user set, and export the choice as ``LQRREPRO_KERNELS`` for child processes. Returns
    the name. Effective only for libraries not yet started (:func:`kernel_path` says what took)."""
    name = requested_kernels() if name is None else name
    if name not in KERNEL_PINS:
        raise ValueError(f"kernel path {name!r} is not one of {', '.join(KERNEL_PINS)}")
    for key, value in KERNEL_PINS[name].items():
        os.environ.setdefault(key, value)
    os.environ[KERNELS_ENV] = name
    return name


def started_unpinned(name: str) -> list[str]:
    """The libraries this process started before the pin ``name`` could reach them (imported, or for torch
    used, before ``lqrrepro``) that took a wider path than it asks for: they keep it, so a run here may
    differ in its last bits from the pinned path. NumPy fixes its path at import, ATen at its first
    operation (importing torch alone is early enough for the pin)."""
    if name != "avx2":
        return []
    late = []
    numpy = sys.modules.get("numpy")
    umath = getattr(getattr(numpy, "_core", None), "_multiarray_umath", None)
    if getattr(umath, "__cpu_features__", {}).get("X86_V4"):
        late.append("NumPy (its AVX-512 loops are on)")
    torch = sys.modules.get("torch")
    backends = getattr(torch, "backends", None)
    aten = backends.cpu.get_cpu_capability() if backends is not None else "DEFAULT"
    if aten not in ("AVX2", "DEFAULT"):
        late.append(f"torch (ATen's {aten} kernels are on)")
    return late


def kernel_path() -> str:
    """What is in effect in this process, one line: the pin asked for, MKL's branch, ATen's capability,
    NumPy's dispatch ceiling, e.g. ``avx2 mkl=AVX2 aten=AVX2 numpy=X86_V3``."""
    import numpy
    import torch

    aten = torch.backends.cpu.get_cpu_capability()
    features = getattr(numpy._core._multiarray_umath, "__cpu_features__", {})  # type: ignore[attr-defined]
    groups = [g for g in ("X86_V2", "X86_V3", "X86_V4") if features.get(g)]
    ceiling = groups[-1] if groups else "baseline"
    mkl = os.environ.get("MKL_CBWR", "auto")
    return f"{os.environ.get(KERNELS_ENV, 'native')} mkl={mkl} aten={aten} numpy={ceiling}"


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo`` on Linux), e.g. ``AMD EPYC`` or ``Intel(R) Xeon(R) ...``."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def cpu_isa() -> str:
    """The vector instruction sets the kernels can choose from, widest last: ``avx2``, ``avx2 avx512``,
    ``avx2 avx512 amx`` (from the CPU flags; ``unknown`` where they cannot be read)."""
    flags: set[str] = set()
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:
                if line.startswith("flags"):
                    flags = set(line.split(":", 1)[1].split())
                    break
    except OSError:
        return "unknown" if sys.platform.startswith("linux") else platform.machine()
    names = [("avx2", "avx2"), ("avx512", "avx512f"), ("amx", "amx_tile")]
    found = [name for name, flag in names if flag in flags]
    return " ".join(found) or "sse"

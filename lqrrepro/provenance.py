"""Provenance: where and with what an attempt runs, recorded per run in the ``attempts`` table.

:class:`Provenance` is the value the store writes; :func:`collect` reads it from this process (versions,
the CPU and the kernels' code path, the git commit of a checkout). It sits below the store and the
worker pool, which both use it: a claim records the worker's, an import the importer's.
"""

from __future__ import annotations

import platform
import subprocess
from dataclasses import dataclass
from pathlib import Path

from lqrrepro import __version__


@dataclass(frozen=True)
class Provenance:
    """Where and with what an attempt runs (recorded per run in ``attempts``)."""

    lqrrepro_version: str
    python_version: str
    device: str
    git_commit: str | None = None
    git_dirty: bool | None = None
    torch_version: str | None = None
    numpy_version: str | None = None
    cpu_model: str | None = None
    cpu_isa: str | None = None
    kernels: str | None = None
    "lqrrepro.kernels.kernel_path() of the worker"


def _git(root: Path, *args: str) -> str | None:
    try:
        out = subprocess.run(
            ["git", "-C", str(root), *args], capture_output=True, text=True, timeout=10, check=True
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip()


def collect(device: str) -> Provenance:
    """Versions, the CPU and the kernels' code path, and, when lqrrepro runs from a git checkout, its
    commit and dirty flag."""
    import numpy
    import torch

    from lqrrepro import kernels

    root = Path(__file__).resolve().parent.parent  # the checkout holding lqrrepro/, if any
    commit = dirty = None
    if (root / ".git").exists():
        commit = _git(root, "rev-parse", "HEAD")
        status = _git(root, "status", "--porcelain", "--untracked-files=no")
        dirty = None if status is None else bool(status)
    return Provenance(
        lqrrepro_version=__version__,
        python_version=platform.python_version(),
        device=device,
        git_commit=commit,
        git_dirty=dirty,
        torch_version=torch.__version__,
        numpy_version=numpy.__version__,
        cpu_model=kernels.cpu_model(),
        cpu_isa=kernels.cpu_isa(),
        kernels=kernels.kernel_path(),
    )

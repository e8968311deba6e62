"""lqrrepro: reproduce Caarls (2020), Deep Reinforcement Learning with Embedded LQR Controllers."""

from lqrrepro import kernels as _kernels

__version__ = "0.1.0"

# Before torch and NumPy start their kernels: the same code path, so the same bits, on every x86 CPU
# (lqrrepro.kernels). An unknown LQRREPRO_KERNELS pins nothing here; the CLI reports it in one line.
try:
    _late = _kernels.started_unpinned(_kernels.pin())
except ValueError:
    _late = []
if _late:
    import warnings

    warnings.warn(
        f"lqrrepro was imported after {' and '.join(_late)}, so the AVX2 pin did not reach it: runs in this "
        "process may differ in their last bits from the pinned path (lqrrepro.kernels). Import lqrrepro "
        "first, or set LQRREPRO_KERNELS=native to say that this is meant.",
        stacklevel=2,
    )

"""lqrrepro: reproduce Caarls (2020), Deep Reinforcement Learning with Embedded LQR Controllers."""

from lqrrepro import kernels as _kernels

__version__ = "0.1.0"

# Before torch and NumPy start their kernels: the same code path, so the same bits, on every x86 CPU
# (lqrrepro.kernels). An unknown LQRREPRO_KERNELS pins nothing here; the CLI reports it in one line.
try:
    _kernels.pin()
except ValueError:
    pass

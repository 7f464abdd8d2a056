"""Let LLVM use 512-bit vectors on AVX-512 CPUs before numba compiles anything.

LLVM's tuning for recent Intel cores prefers 256-bit vectors (a guard against the
clock drop of early AVX-512 parts). The WENO kernels are arithmetic-bound, and on
current cores 512-bit vectors make the very_high Air3D solve about 25 % faster
(measured: 20.7 s -> 15.3 s at 101^3 on 2 cores). This only changes code
generation, not the arithmetic: results are identical to the last bit's rounding
of fused multiply-adds, which LLVM may contract either way.

Opt out with ``REACHBENCH_NUMBA_TUNING=default``. Nothing happens if the user set
``NUMBA_CPU_NAME``/``NUMBA_CPU_FEATURES`` or the CPU lacks AVX-512.
"""

from __future__ import annotations

import logging
import os
import sys

log = logging.getLogger(__name__)


def apply() -> bool:
    """Set numba's CPU name/features for wide vectors; return whether it did."""
    if os.environ.get("REACHBENCH_NUMBA_TUNING", "wide") == "default":
        return False
    if os.environ.get("NUMBA_CPU_NAME") or os.environ.get("NUMBA_CPU_FEATURES"):
        return False
    try:
        import llvmlite.binding as llvm

        features = llvm.get_host_cpu_features().flatten()
        name = llvm.get_host_cpu_name()
    except Exception:  # pragma: no cover - exotic platforms
        return False
    if "+avx512f" not in features.split(","):
        return False
    features += ",-prefer-256-bit"
    if "numba" in sys.modules:
        # numba read its environment already; its codegen reads these attributes
        # when it first builds a target machine, which is still ahead of us unless
        # something was compiled before gridsolver was imported.
        from numba.core import config

        if config.CPU_NAME is None and config.CPU_FEATURES is None:
            config.CPU_NAME, config.CPU_FEATURES = name, features
            return True
        return False
    os.environ["NUMBA_CPU_NAME"] = name
    os.environ["NUMBA_CPU_FEATURES"] = features
    return True

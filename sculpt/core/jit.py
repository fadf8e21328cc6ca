"""numba's compilers, with the threading layer this project runs them on.

Every module with compiled kernels imports ``njit`` and ``prange`` from here, so that the
threading layer is chosen before numba starts one: GNU OpenMP, numba's usual choice, aborts a
forked child (the benchmarks fork after querying), so the fork-safe one (workqueue) is used
unless ``NUMBA_THREADING_LAYER`` says otherwise. Kernels are cached on disk (the first call in
a fresh environment compiles them).
"""

from __future__ import annotations

import os

import numba
from numba import njit, prange, types
from numba.extending import intrinsic

if "NUMBA_THREADING_LAYER" not in os.environ:
    numba.config.THREADING_LAYER = "forksafe"

__all__ = ["fma", "njit", "prange"]


@intrinsic
def fma(typingctx, a, b, c):
    """a * b + c rounded once (LLVM's fma), for compiled kernels: how OpenBLAS's small-matrix
    kernels, hence numpy's matmul, accumulate, so that a kernel replacing a numpy product can
    repeat its rounding (numba has no fma of its own)."""
    sig = types.float64(types.float64, types.float64, types.float64)

    def codegen(context, builder, signature, args):
        return builder.fma(*args)

    return sig, codegen

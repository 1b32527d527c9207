"""The one place that sets numba's options for roadbn's compiled kernels.

``cache=True`` writes compiled machine code next to the sources (or into
``NUMBA_CACHE_DIR``), so that a second process starts without compiling.
numba checks only the file that defines a function: after editing a kernel
that other files' kernels call (``_filter_kernels.py``, which the smoother's
and the benchmarks' call), delete the caches (``*.nbi`` and ``*.nbc``) or a
stale caller may run with the old layout. An installed release is safe: its
files are all new.
"""
from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numba

JIT_OPTIONS = {"cache": True, "nogil": True, "error_model": "numpy"}
#: Floating-point licences for the vehicle model and the friction observer: approximate
#: transcendental functions, reassociation, contraction into fused multiply-adds, reciprocals, the
#: sign of zero; never the assumption that no value is NaN or infinite (the observer checks for
#: them). Their results move in the last digits only; the probability kernels stay exact IEEE.
FAST_MATH = {"afn", "contract", "reassoc", "arcp", "nsz"}


def jit(fn: Callable[..., Any] | None = None, *, fast: bool = False) -> Callable[..., Any]:
    """Compile ``fn`` in nopython mode with the project's options (``fast``: with :data:`FAST_MATH`)."""
    options = {**JIT_OPTIONS, "fastmath": FAST_MATH} if fast else JIT_OPTIONS
    if fn is None:
        return lambda f: numba.njit(**options)(f)
    return numba.njit(**options)(fn)


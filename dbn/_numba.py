"""The one place that sets numba's options for roadbn's compiled kernels.

``cache=True`` writes compiled machine code next to the sources (or into
``NUMBA_CACHE_DIR``), so that a second process starts without compiling.
"""
import numba

JIT_OPTIONS = {"cache": True, "nogil": True, "error_model": "numpy"}


def jit(fn):
    """Compile ``fn`` in nopython mode with the project's options."""
    return numba.njit(**JIT_OPTIONS)(fn)


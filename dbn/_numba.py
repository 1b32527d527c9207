"""The one place that sets numba's options for roadbn's compiled kernels.

``cache=True`` writes compiled machine code next to the sources (or into
``NUMBA_CACHE_DIR``), so that a second process starts without compiling.
numba stamps a cached kernel with its own file only (its contents; its time
and size in older releases), but a kernel's machine code holds the kernels it
calls from other files (the smoother's and the benchmarks' hold the filter's):
after such a callee changed, a stale caller would run with the old code and
state layout. So roadbn's kernels are cached with a stamp of every file in
:data:`KERNEL_FILES` together (:func:`kernels_digest`): when any of them
changes, every roadbn kernel is compiled afresh, once.
"""
from __future__ import annotations

import functools
import hashlib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numba
from numba.core import caching

JIT_OPTIONS = {"cache": True, "nogil": True, "error_model": "numpy"}
#: Floating-point licences for the vehicle model and the friction observer: approximate
#: transcendental functions, reassociation, contraction into fused multiply-adds, reciprocals, the
#: sign of zero; never the assumption that no value is NaN or infinite (the observer checks for
#: them). Their results move in the last digits only; the probability kernels stay exact IEEE.
FAST_MATH = {"afn", "contract", "reassoc", "arcp", "nsz"}
#: The licence of the probability kernels' sums (:func:`jit` ``sums``): reassociation alone, so that a
#: sum is added in the machine's vector lanes. Every addition stays IEEE, and the terms are non-negative
#: (probabilities, likelihoods), so no order cancels: in any order a sum of n terms is within (n - 1) u
#: of its exact value relatively (u = 2^-53; 1.9e-13 at n = 1,728). The order, so the last digits, may
#: differ between machines of different vector widths.
SUMS = {"reassoc"}
#: Every file that defines kernels with :func:`jit` (relative to the project's root; a file that is not
#: installed, such as the benchmarks', is passed over).
KERNEL_FILES = ("dbn/_numba.py", "dbn/_filter_kernels.py", "dbn/_smoother_kernels.py", "dbn/_static_kernels.py",
                "sensors/vehicle.py", "sensors/observer.py", "streams/_schedule.py", "streams/_intervals.py",
                "bench/dynamic.py")
_ROOT = Path(__file__).resolve().parent.parent


def jit(fn: Callable[..., Any] | None = None, *, fast: bool = False, sums: bool = False) -> Callable[..., Any]:
    """Compile ``fn`` in nopython mode with the project's options (``fast``: with :data:`FAST_MATH`;
    ``sums``: with :data:`SUMS`, for a kernel that sums non-negative terms, each term from at most one
    multiplication, so that only the sums can be reassociated)."""
    options = {**JIT_OPTIONS, "fastmath": FAST_MATH} if fast else {**JIT_OPTIONS, "fastmath": SUMS} if sums \
        else JIT_OPTIONS
    if fn is None:
        return lambda f: numba.njit(**options)(f)
    return numba.njit(**options)(fn)


@functools.cache
def kernels_digest() -> str:
    """A digest of the contents of every file in :data:`KERNEL_FILES`: the source stamp of each cached kernel."""
    h = hashlib.sha256()
    for name in KERNEL_FILES:
        path = _ROOT / name
        if path.is_file():
            h.update(name.encode() + b"\0" + path.read_bytes() + b"\0")
    return h.hexdigest()


@functools.cache
def _kernel_paths() -> frozenset:
    return frozenset(str((_ROOT / name).resolve()) for name in KERNEL_FILES)


class _AllKernels:
    """A numba cache locator for roadbn's kernel files, stamped with :func:`kernels_digest`; other files
    are left to numba's own locators."""

    def get_source_stamp(self):
        return kernels_digest()

    @classmethod
    def from_function(cls, py_func, py_file):
        if str(Path(py_file).resolve()) not in _kernel_paths():
            return None
        return super().from_function(py_func, py_file)


def _numba_class(name: str) -> type:
    """A class of numba's caching module by its name (older numba releases name it with a leading underscore)."""
    return getattr(caching, name, None) or getattr(caching, "_" + name)


class _UserProvided(_AllKernels, _numba_class("UserProvidedCacheLocator")):
    """``NUMBA_CACHE_DIR``."""


class _InTree(_AllKernels, _numba_class("InTreeCacheLocator")):
    """The sources' ``__pycache__``."""


class _UserWide(_AllKernels, _numba_class("UserWideCacheLocator")):
    """The user's cache folder, where ``__pycache__`` cannot be written (an installation owned by root)."""


_LOCATORS = _numba_class("CacheImpl")._locator_classes
if not any(isinstance(c, type) and issubclass(c, _AllKernels) for c in _LOCATORS):
    _LOCATORS[:0] = [_UserProvided, _InTree, _UserWide]

"""Timing helpers and the machine's description, shared by every suite."""
from __future__ import annotations

import gc
import importlib.metadata
import os
import platform
import time

import numpy as np


def summarise(samples_ns) -> dict:
    """Median, p99 and p99.9 of per-call times, in microseconds."""
    us = np.asarray(samples_ns, dtype=np.float64) / 1e3
    return {"median_us": float(np.median(us)), "p99_us": float(np.percentile(us, 99)),
            "p999_us": float(np.percentile(us, 99.9)), "calls": int(us.size)}


def time_calls(fn, args_cycle, repeats: int, warmup: int = 50) -> dict:
    """Time ``fn(*args)`` call by call, cycling through ``args_cycle``."""
    n = len(args_cycle)
    for i in range(warmup):
        fn(*args_cycle[i % n])
    samples = np.empty(repeats, dtype=np.int64)
    gc_was = gc.isenabled()
    gc.disable()
    try:
        clock = time.perf_counter_ns
        for i in range(repeats):
            args = args_cycle[i % n]
            t0 = clock()
            fn(*args)
            samples[i] = clock() - t0
    finally:
        if gc_was:
            gc.enable()
    return summarise(samples)


def _version(dist: str) -> str | None:
    try:
        return importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:
        return None


def machine() -> dict:
    cpu = platform.processor() or ""
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return {
        "cpu": cpu, "cores": os.cpu_count(), "python": platform.python_version(),
        "system": f"{platform.system()} {platform.release()}",
        "versions": {d: _version(d) for d in ("numpy", "numba", "scipy", "pyarrow", "filterpy",
                                               "pyagrum", "pgmpy", "hmmlearn")},
    }

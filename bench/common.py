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


def in_child(module: str, function: str, args: list, memory_gb: float, timeout_s: float = 900.0) -> dict:
    """``module.function(*args)`` in a fresh Python process whose address space is capped at
    ``memory_gb``, so that a peer that runs out of memory fails alone (a MemoryError or bad_alloc
    inside it, or its death, is reported) instead of taking the machine's memory. The function
    returns something JSON can carry."""
    import json
    import subprocess
    import sys

    code = ("import json, resource, sys\n"
            f"limit = int({memory_gb} * 2**30)\n"
            "resource.setrlimit(resource.RLIMIT_AS, (limit, limit))\n"
            f"from {module} import {function}\n"
            f"print('RESULT ' + json.dumps({function}(*json.loads(sys.argv[1]))))\n")
    try:
        proc = subprocess.run([sys.executable, "-c", code, json.dumps(args)], capture_output=True, text=True,
                              timeout=timeout_s, env=dict(os.environ, OPENBLAS_NUM_THREADS="1"))
    except subprocess.TimeoutExpired:
        return {"failed": f"no answer within {timeout_s:.0f} s"}
    for line in proc.stdout.splitlines():
        if line.startswith("RESULT "):
            return json.loads(line[len("RESULT "):])
    tail = (proc.stderr.strip().splitlines() or ["(no message)"])[-1]
    return {"failed": f"the process ended with code {proc.returncode} under a {memory_gb:g} GB limit: {tail}"[:300]}

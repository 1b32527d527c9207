"""Replay throughput, memory and start-up, each in fresh processes of `roadbn replay`.

Logs of 10^5, 10^6 and 10^7 events are the simulated test-track drive
repeated with shifted times (one drive per log). Each size is replayed once
alone (one core) and twice at once (two drives on two cores); a process's
peak resident memory is its own high-water mark (``VmHWM``, read as it
exits, so that the benchmark's own memory, shared at the fork, does not
count). The time to the first
estimate is that of a fresh ``python`` process making a ``RoadFilter`` and
taking one event, with the numba cache warm and with an empty one. Where
replay's time goes is measured in this process on the 10^6-event log: the
compiled batch kernel's calls (``dbn.ForwardFilter.run``, timed around
each) and the Parquet writer's against the whole replay.
"""
from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from streams.scenarios import simulate_scenario

# the program as `roadbn replay` runs it (streams.cli.run: main in the program's own process)
REPLAY = ("import sys; from streams.cli import main; "
          "code = main(['replay', '--quiet'] + sys.argv[1:], own_process=True); "
          "print([l for l in open('/proc/self/status') if l.startswith('VmHWM')][0].split()[1]); "
          "sys.exit(code)")
#: A fresh process's first estimate, timed in parts: numpy's and numba's imports, the rest of roadbn's,
#: the filter made, its first event (the kernels loaded from the cache, or compiled); then its peak memory
FIRST_ESTIMATE = ("import time; c = time.perf_counter; t0 = c(); import numpy; t1 = c(); import numba; t2 = c(); "
                  "from streams import RoadFilter; t3 = c(); f = RoadFilter(); t4 = c(); f.update(0.0, 'camera', 0); "
                  "t5 = c(); print(t5 - t0, t1 - t0, t2 - t1, t3 - t2, t4 - t3, t5 - t4, "
                  "[l for l in open('/proc/self/status') if l.startswith('VmHWM')][0].split()[1])")
FIRST_PARTS = ("numpy_s", "numba_s", "roadbn_s", "model_s", "first_event_s")


def laps(events: int, seed: int = 11):
    """``events`` rows (t, sensor, value) of the test-track drive, lap after lap, as one table a lap."""
    base, _ = simulate_scenario("test-track", seed=seed)
    base = base.drop_columns([c for c in base.column_names if c not in ("t", "sensor", "value")])
    span = float(pc.max(base.column("t")).as_py()) + 0.01
    done, lap = 0, 0
    while done < events:
        part = base.slice(0, min(base.num_rows, events - done))
        yield part.set_column(0, "t", pa.array(part.column("t").to_numpy() + lap * span))
        done += part.num_rows
        lap += 1


def make_log(path: Path, events: int, seed: int = 11):
    """``events`` rows of the test-track drive, lap after lap, written in row groups."""
    parts = laps(events, seed)
    first = next(parts)
    with pq.ParquetWriter(path, first.schema) as writer:
        writer.write_table(first)
        for part in parts:
            writer.write_table(part)


def _spawn(args, env):
    return subprocess.Popen(args, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)


def _reap(proc) -> str:
    """Wait for ``proc``; its stdout as text."""
    out, err = proc.communicate()
    if proc.returncode != 0:
        raise RuntimeError(f"{proc.args} failed ({proc.returncode}): {err.decode().strip()[-500:]}")
    return out.decode()


def replay_runs(logs: dict[int, Path], tmp: Path, env) -> list[dict]:
    cmd = [sys.executable, "-c", REPLAY]
    rows = []
    for n, log in logs.items():
        for procs in (1, 2):
            started = time.perf_counter()
            running = [_spawn(cmd + [str(log), "-o", str(tmp / f"est-{n}-{k}.parquet")], env)
                       for k in range(procs)]
            rss = [int(_reap(p).split()[-1]) * 1024 for p in running]  # VmHWM is in kB
            seconds = time.perf_counter() - started
            rows.append({"events": n, "processes": procs, "seconds": seconds,
                         "events_per_s": n * procs / seconds, "peak_rss_mb": max(rss) / 2**20})
            for k in range(procs):
                (tmp / f"est-{n}-{k}.parquet").unlink()
    return rows


def first_estimate(env, cold: bool) -> dict:
    """Seconds from interpreter start-up to the first estimate: (inside the process, whole process)."""
    runs = []
    for _ in range(1 if cold else 3):
        with tempfile.TemporaryDirectory() as cache:
            e = dict(env, NUMBA_CACHE_DIR=cache) if cold else env
            t0 = time.perf_counter()
            out = _reap(_spawn([sys.executable, "-c", FIRST_ESTIMATE], e)).split()
            runs.append([time.perf_counter() - t0, *map(float, out)])
    whole, inside, *parts, rss = np.median(np.array(runs), axis=0)
    return {"import_to_estimate_s": float(inside), "process_s": float(whole),
            "parts": dict(zip(FIRST_PARTS, map(float, parts))), "peak_rss_mb": float(rss) / 1024}


#: The parts of replay timed in this process (``split``): (module, owner's name or None, function), by part.
PARTS = {"kernel": ("dbn", "ForwardFilter", "run"), "schedule": ("streams._schedule", None, "schedule"),
         "parse": ("streams.filter", "RoadFilter", "parse_many"), "read": ("streams.replay", None, "read_events"),
         "rows": ("streams.replay", None, "estimate_batch"), "write": ("streams.replay", "_Writer", "flush")}


def _timed(parts: dict, spent: dict) -> list:
    """Each part's function replaced by one that adds its seconds to ``spent[part]`` (a generator's: those of
    each item); the kernel also counts its steps in ``spent["steps"]``. Returns what to put back."""
    import importlib
    import inspect

    put_back = []
    for part, (module, owner, name) in parts.items():
        where = importlib.import_module(module)
        where = getattr(where, owner) if owner else where
        plain = getattr(where, name)

        def call(*args, _plain=plain, _part=part, **kwargs):
            t0 = time.perf_counter()
            try:
                return _plain(*args, **kwargs)
            finally:
                spent[_part] += time.perf_counter() - t0
                if _part == "kernel":
                    spent["steps"] += len(args[1])

        def items(*args, _plain=plain, _part=part, **kwargs):
            it = _plain(*args, **kwargs)
            while True:
                t0 = time.perf_counter()
                try:
                    item = next(it)
                except StopIteration:
                    return
                finally:
                    spent[_part] += time.perf_counter() - t0
                yield item

        setattr(where, name, items if inspect.isgeneratorfunction(plain) else call)
        put_back.append((where, name, plain))
    return put_back


def split(log: Path, tmp: Path, repeats: int = 3) -> dict:
    """Replay in this process: the whole replay's seconds and those of its parts (:data:`PARTS`: the batch
    kernel's calls, the compiled schedule, converting the readings, reading the log, making the estimate
    rows, writing them; the rest is replay's holding and ordering of the rows), in the run with the least
    time besides the kernel; and the same without the frames ahead (``filter.frames_ahead = 0``), run by
    run alternately."""
    from streams.replay import replay

    out = tmp / "split.parquet"
    configs = {"default": None, "without_ahead": {"filter": {"frames_ahead": 0}}}
    for config in configs.values():
        replay(log, out, config=config, progress=False)  # compiled and warm
    runs = {name: [] for name in configs}
    spent = dict.fromkeys([*PARTS, "steps"], 0.0)
    put_back = _timed(PARTS, spent)
    try:
        for _ in range(repeats):
            for name, config in configs.items():
                spent.update(dict.fromkeys(spent, 0.0))
                t0 = time.perf_counter()
                events = replay(log, out, config=config, progress=False)
                runs[name].append({"events": events, "seconds": time.perf_counter() - t0, **spent})
    finally:
        for where, name, plain in put_back:
            setattr(where, name, plain)
    best, alone = (min(runs[name], key=lambda r: r["seconds"] - r["kernel"]) for name in configs)
    n = best["events"]
    parts = {p: best[p] / n * 1e6 for p in PARTS}
    return {"events": n, "seconds": best["seconds"], "kernel_steps": int(best["steps"]),
            "us_per_event": best["seconds"] / n * 1e6, "kernel_us_per_event": parts["kernel"],
            "kernel_us_per_step": best["kernel"] / best["steps"] * 1e6,
            "rest_us_per_event": (best["seconds"] - best["kernel"]) / n * 1e6,
            "parts_us_per_event": parts,
            "other_us_per_event": (best["seconds"] - sum(best[p] for p in PARTS)) / n * 1e6,
            "write_us_per_event": parts["write"],
            "without_ahead": {"us_per_event": alone["seconds"] / n * 1e6,
                              "kernel_us_per_event": alone["kernel"] / n * 1e6}}


def run(quick: bool) -> dict:
    sizes = (20_000,) if quick else (100_000, 1_000_000, 10_000_000)
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(Path(__file__).resolve().parents[1]), env.get("PYTHONPATH", "")])
    with tempfile.TemporaryDirectory() as tmpdir:
        tmp = Path(tmpdir)
        logs = {}
        for n in sizes:
            logs[n] = tmp / f"log-{n}.parquet"
            make_log(logs[n], n)
        # one replay first, untimed: every kernel of replay's path compiled into the cache (after an edit of a
        # kernel file they all compile afresh), so that the timed runs measure a warm cache
        _reap(_spawn([sys.executable, "-c", REPLAY, str(logs[sizes[0]]), "-o", str(tmp / "warm.parquet")], env))
        warm = first_estimate(env, cold=False)
        cold = first_estimate(env, cold=True)
        rows = replay_runs(logs, tmp, env)
        where = split(logs[sizes[min(1, len(sizes) - 1)]], tmp, 1 if quick else 3)
    return {"runs": rows, "first_estimate": {"warm": warm, "cold": cold}, "split": where,
            "targets": {"events_per_s": 300_000, "two_core_speedup": 1.9, "peak_rss_mb": 200.0,
                        "warm_first_estimate_s": 0.5, "cold_first_estimate_s": 5.0}}

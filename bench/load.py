"""Replay under the load patterns of real fleet logs, each in a fresh `roadbn replay` process.

One log of the simulated test-track drive (the same events every time) is
laid out in different ways: as one drive; cut into many short drives (memory
must stay flat in their number); as two drives interleaved row by row against
the same two one after the other; with one stream (the left acoustic sensor)
stamped 0.3 s late, inside the reorder window; with a NaN time every 8,000
rows. Each case reports events per second, its ratio to the clean case of
the same events, and the process's peak resident memory (``VmHWM``).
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
import pyarrow.parquet as pq

from .replay import REPLAY, laps


def _base(events: int) -> pa.Table:
    """``events`` rows of the test-track drive, lap after lap (t, sensor as strings, value)."""
    table = pa.concat_tables(laps(events))
    return table.set_column(1, "sensor", table.column("sensor").cast(pa.string()))


def _with_drives(table: pa.Table, ids: np.ndarray) -> pa.Table:
    return table.add_column(0, "drive", pa.array(ids.astype(str)))


def cases(events: int, quick: bool = False) -> dict[str, tuple[pa.Table, str]]:
    """name -> (log, the clean case it is compared with); a quick run cuts the log into 2,000 drives only."""
    base = _base(events)
    n = base.num_rows
    out = {"one drive": (base, "one drive")}
    for drives in (2000,) if quick else (20, 200, 2000):
        ids = np.repeat(np.arange(drives), -(-n // drives))[:n]
        out[f"{drives:,} drives"] = (_with_drives(base, ids), "one drive")
    half = n // 2
    two = _with_drives(base, (np.arange(n) >= half).astype(int))
    t = two.column("t").to_numpy().copy()
    t[half:] -= t[half] - t[0]  # the second drive over the same time span as the first
    two = two.set_column(1, "t", pa.array(t))
    out["2 drives, one after the other"] = (two, "2 drives, one after the other")
    order = np.argsort(t, kind="stable")
    out["2 drives, interleaved"] = (two.take(order), "2 drives, one after the other")
    late = base.column("t").to_numpy() + np.where(base.column("sensor").to_numpy(zero_copy_only=False)
                                                  == "rcs_left", 0.3, 0.0)
    out["a stream 0.3 s late"] = (base.set_column(0, "t", pa.array(late)), "one drive")
    nan_t = base.column("t").to_numpy().copy()
    nan_t[::8000] = np.nan
    out["a NaN time every 8,000 rows"] = (base.set_column(0, "t", pa.array(nan_t)), "one drive")
    return out


def _replay(log: Path, out: Path, env) -> tuple[float, float]:
    start = time.perf_counter()
    proc = subprocess.run([sys.executable, "-c", REPLAY, str(log), "-o", str(out)], env=env,
                          capture_output=True, text=True)
    seconds = time.perf_counter() - start
    if proc.returncode != 0:
        raise RuntimeError(f"replay of {log.name} failed: {proc.stderr.strip()[-500:]}")
    return seconds, int(proc.stdout.split()[-1]) / 1024  # VmHWM kB -> MB


def run(quick: bool) -> dict:
    events = 40_000 if quick else 400_000
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(Path(__file__).resolve().parents[1]), env.get("PYTHONPATH", "")])
    rows = {}
    with tempfile.TemporaryDirectory() as tmpdir:
        tmp = Path(tmpdir)
        for k, (name, (table, clean)) in enumerate(cases(events, quick).items()):
            log = tmp / f"log-{k}.parquet"
            pq.write_table(table, log, row_group_size=65536)
            seconds, rss = _replay(log, tmp / "est.parquet", env)
            rows[name] = {"events": table.num_rows, "seconds": seconds, "events_per_s": table.num_rows / seconds,
                          "peak_rss_mb": rss, "compared_with": clean}
    for r in rows.values():
        r["slowdown"] = rows[r["compared_with"]]["events_per_s"] / r["events_per_s"]
    return {"events": events, "cases": rows, "targets": {"max_slowdown": 2.0}}


def render(d: dict) -> list[str]:
    lines = ["## Replay under load patterns (fresh `roadbn replay` processes)", "",
             f"{d['events']:,} events of the test-track drive laid out in different ways; slowdown is "
             "against the clean case of the same events.", "",
             "| case | events/s | slowdown | peak memory MB |", "|---|---:|---:|---:|"]
    for name, r in d["cases"].items():
        lines.append(f"| {name} | {r['events_per_s']:,.0f} | {r['slowdown']:.2f}x against "
                     f"{r['compared_with']} | {r['peak_rss_mb']:.0f} |")
    worst = max(r["slowdown"] for r in d["cases"].values())
    lines += ["", f"Target: every case within {d['targets']['max_slowdown']:.0f}x of its clean case, and memory "
              f"flat in the number of drives; the worst slowdown here is {worst:.2f}x.", ""]
    return lines

"""Fleet replay: a dataset of many drives through `roadbn replay FOLDER -o FOLDER`, in fresh processes.

The dataset is the simulated test-track drive cut into drives of equal
length, many drives to a file (sorted by drive, a row group per drive), as a
fleet's daily upload would be. It is replayed with ``--jobs 1`` and
``--jobs 2`` (and ``--jobs 2 --float32``), and with ``--engine ray`` on a
local cluster of two workers when Ray is installed. Peak memory is each
process's high-water mark: the command's own, and the largest of its
worker processes (``ru_maxrss`` of the children, read as the command
exits). Output size is bytes of estimate files per byte of event files,
for the fleet and for the test-track drive on its own.
"""
from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from .replay import laps

FLEET = ("import resource, sys; from streams.cli import main; "
         "code = main(['replay', '--quiet'] + sys.argv[1:], own_process=True); "
         "own = [l for l in open('/proc/self/status') if l.startswith('VmHWM')][0].split()[1]; "
         "print(own, resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss); sys.exit(code)")


def make_fleet(folder: Path, drives: int, per_drive: int, per_file: int) -> int:
    """``drives`` drives of ``per_drive`` events each, ``per_file`` drives to a file; returns the bytes."""
    folder.mkdir(parents=True, exist_ok=True)
    table = pa.concat_tables(laps(drives * per_drive))
    table = table.set_column(1, "sensor", table.column("sensor").cast(pa.string()))
    for f in range(0, drives, per_file):
        part = table.slice(f * per_drive, per_file * per_drive)
        ids = np.repeat(np.arange(f, f + per_file), per_drive)[:part.num_rows]
        part = part.add_column(0, "drive", pa.array([f"car{i:05}" for i in ids]))
        t = part.column("t").to_numpy()
        part = part.set_column(1, "t", pa.array(t - np.repeat(t[::per_drive], per_drive)[:len(t)]))  # from 0
        pq.write_table(part, folder / f"day-{f // per_file:03}.parquet", row_group_size=per_drive)
    return sum(p.stat().st_size for p in folder.iterdir())


def _size(folder: Path) -> int:
    return sum(p.stat().st_size for p in folder.rglob("*.parquet"))


def _run(args: list, env) -> dict:
    start = time.perf_counter()
    proc = subprocess.run([sys.executable, "-c", FLEET, *args], env=env, capture_output=True, text=True)
    seconds = time.perf_counter() - start
    if proc.returncode != 0:
        raise RuntimeError(f"fleet replay {args} failed: {proc.stderr.strip()[-800:]}")
    own, children = proc.stdout.split()[-2:]
    return {"seconds": seconds, "peak_rss_mb": int(own) / 1024, "worker_peak_rss_mb": int(children) / 1024}


def _one_drive_sizes(tmp: Path, env) -> dict:
    """The test-track drive's event log and its estimate table, with and without --float32."""
    from streams.scenarios import simulate_scenario

    log, _ = simulate_scenario("test-track", seed=11)
    pq.write_table(log, tmp / "tt.parquet")
    out = {"input_bytes": (tmp / "tt.parquet").stat().st_size}
    for name, extra in (("float64", []), ("float32", ["--float32"])):
        subprocess.run([sys.executable, "-m", "streams", "replay", str(tmp / "tt.parquet"), "-o",
                        str(tmp / f"tt-{name}.parquet"), "-q", *extra], env=env, check=True, capture_output=True)
        out[f"{name}_bytes"] = (tmp / f"tt-{name}.parquet").stat().st_size
        out[f"{name}_ratio"] = out[f"{name}_bytes"] / out["input_bytes"]
    return out


def run(quick: bool) -> dict:
    drives, per_drive, per_file = (40, 2_000, 10) if quick else (1_000, 10_000, 50)
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(Path(__file__).resolve().parents[1]), env.get("PYTHONPATH", "")])
    runs = {}
    with tempfile.TemporaryDirectory() as tmpdir:
        tmp = Path(tmpdir)
        logs = tmp / "logs"
        in_bytes = make_fleet(logs, drives, per_drive, per_file)
        events = drives * per_drive
        cases = {"--jobs 1": ["--jobs", "1"], "--jobs 2": ["--jobs", "2"],
                 "--jobs 2 --float32": ["--jobs", "2", "--float32"]}
        if not quick and importlib.util.find_spec("ray") is not None:  # the tests check Ray's rows
            cases["--engine ray (2 workers)"] = ["--engine", "ray", "--jobs", "2"]
        for k, (name, extra) in enumerate(cases.items()):
            out = tmp / f"est{k}"
            r = _run([str(logs), "-o", str(out), *extra], env)
            r["events_per_s"] = events / r["seconds"]
            r["output_per_input_byte"] = _size(out) / in_bytes
            runs[name] = r
        one = _one_drive_sizes(tmp, env)
    base = runs["--jobs 1"]["events_per_s"]
    for r in runs.values():
        r["speedup"] = r["events_per_s"] / base
    return {"drives": drives, "events": events, "input_bytes": in_bytes, "runs": runs, "test_track": one,
            "targets": {"two_job_speedup": 1.8, "peak_rss_mb": 300, "float32_output_ratio": 3.0}}


def render(d: dict) -> list[str]:
    lines = ["## Fleet replay (`roadbn replay FOLDER -o FOLDER`, fresh processes)", "",
             f"{d['drives']:,} drives, {d['events']:,} events in all ({d['input_bytes'] / 1e6:.1f} MB of Parquet), "
             "into a dataset partitioned by drive.", "",
             "| run | events/s | against --jobs 1 | peak memory MB (command / largest worker) | output bytes per "
             "input byte |", "|---|---:|---:|---:|---:|"]
    for name, r in d["runs"].items():
        workers = "-" if "ray" in name else f"{r['worker_peak_rss_mb']:.0f}"  # Ray's workers are not its children
        lines.append(f"| {name} | {r['events_per_s']:,.0f} | {r['speedup']:.2f}x | {r['peak_rss_mb']:.0f} / "
                     f"{workers} | {r['output_per_input_byte']:.1f} |")
    tt = d["test_track"]
    tg = d["targets"]
    jobs2, ray = d["runs"].get("--jobs 2"), next((r for n, r in d["runs"].items() if "ray" in n), None)
    if jobs2 and ray:
        ratio = ray["events_per_s"] / jobs2["events_per_s"]
        lines += ["", f"Ray against `--jobs 2` on the same two cores: {ratio:.2f}x "
                  "(the engine's overhead: starting the local cluster, shipping each unit's pieces and results); "
                  "Ray's workers are its own processes, not the command's, so their memory is not in the table."]
    lines += ["", f"The test-track drive alone: its event log {tt['input_bytes'] / 1e3:.0f} kB, the estimate table "
              f"{tt['float64_ratio']:.1f}x that, {tt['float32_ratio']:.1f}x with `--float32` (target "
              f"{tg['float32_output_ratio']:.0f}x). Targets: two jobs at least {tg['two_job_speedup']}x one; memory "
              f"per process flat in the number of drives, at most {tg['peak_rss_mb']} MB.", ""]
    return lines

"""The friction observer: time per 100 Hz step (predict and update), median, on one core; the
observer inside replay (bus samples per second, against the 10,000 of a 100 Hz bus at 100x real
time); and the simulator: the time of a 10-minute drive."""
from __future__ import annotations

import tempfile
import time
from pathlib import Path

import pyarrow.parquet as pq

from sensors.observer import FrictionObserver
from streams.replay import replay
from streams.scenarios import simulate_drive
from sensors.simulator import SIGNALS, Manoeuvre, simulate

from .common import time_calls

COL = {n: i for i, n in enumerate(SIGNALS)}


def run(quick: bool) -> dict:
    drive = simulate(10.0, 20.0, [(0, 0.8)], [Manoeuvre("step_steer", 2.0, 4.0, 0.04),
                                               Manoeuvre("brake", 7.0, 2.0, 3.0)], seed=5)
    rows = [(s[COL["steering"]], s[2:6].copy(), s[6:10].copy(), s[COL["yaw_rate"]], s[COL["ax"]], s[COL["ay"]])
            for s in drive.signals]
    obs = FrictionObserver()
    timing = time_calls(obs.step, rows, repeats=300 if quick else 3000, warmup=100)
    t0 = time.perf_counter()
    simulate(600.0, 20.0, [(0, 1.0), (3000, 0.5), (6000, 0.9)],
             [Manoeuvre("sine_steer", 100.0, 60.0, 0.02), Manoeuvre("brake", 300.0, 3.0, 3.0)], seed=6)
    sim_s = time.perf_counter() - t0
    return {"results": {"roadbn FrictionObserver.step": timing}, "target_us": 100.0,
            "drive": "step steer and braking at 20 m/s, mu_max 0.8", "simulate_10_min_s": sim_s,
            "replay": _replay_with_bus(quick)}


def _replay_with_bus(quick: bool) -> dict:
    """``replay`` of the test-track drive with and without its bus table, side by side, best of runs:
    the bus samples per second that the observer inside adds."""
    sim = simulate_drive("test-track", seed=17, observer_events=False)
    with tempfile.TemporaryDirectory() as tmp:
        log, bus, out = Path(tmp) / "log.parquet", Path(tmp) / "bus.parquet", Path(tmp) / "est.parquet"
        pq.write_table(sim.log, log)
        pq.write_table(sim.bus, bus)
        replay(log, out, bus=bus, progress=False)   # warm
        runs = {"events": [], "events and bus": []}
        for _ in range(1 if quick else 3):
            for name, kw in (("events", {}), ("events and bus", {"bus": bus})):
                t0 = time.perf_counter()
                replay(log, out, progress=False, **kw)
                runs[name].append(time.perf_counter() - t0)
    plain, both = min(runs["events"]), min(runs["events and bus"])
    samples = sim.bus.num_rows
    return {"bus_samples": samples, "events": sim.log.num_rows, "drive_s": samples * 0.01,
            "events_s": plain, "events_and_bus_s": both, "bus_samples_per_s": samples / (both - plain),
            "target_bus_samples_per_s": 10000}

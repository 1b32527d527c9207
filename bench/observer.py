"""The friction observer: time per 100 Hz step (predict and update), median, on one core;
and the simulator: the time of a 10-minute drive."""
from __future__ import annotations

import time

from sensors.observer import FrictionObserver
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
            "drive": "step steer and braking at 20 m/s, mu_max 0.8", "simulate_10_min_s": sim_s}

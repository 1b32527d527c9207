"""The friction observer on a vehicle model that roadbn did not write: CommonRoad's multi-body
BMW 320i (``tests/independent_vehicle.py``), every manoeuvre of the tests over several noise seeds.

Per manoeuvre and seed: how many estimates were emitted, when the first came, the last one, the
largest error from 2 s after the manoeuvre's start, the share of estimates within 3 of their
claimed standard deviation, and their median claimed standard deviation.
"""
from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np

from sensors.observer import FrictionObserver

CASES = [("step_steer", 0.015, 0.3), ("step_steer", 0.025, 0.6), ("step_steer", 0.035, 1.0),
         ("sine_steer", 0.03, 0.6), ("sine_steer", 0.04, 1.0),
         ("brake", 2.45, 0.3), ("brake", 2.94, 0.6), ("brake", 4.9, 0.6), ("brake", 2.94, 1.0), ("brake", 4.9, 1.0),
         ("constant", 0.0, 0.6)]
SEEDS = (5, 11, 23)


def _harness():
    path = Path(__file__).parent.parent / "tests" / "independent_vehicle.py"
    spec = importlib.util.spec_from_file_location("independent_vehicle", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module   # its dataclasses look their module up
    spec.loader.exec_module(module)
    return module


def run(quick: bool) -> dict:
    iv = _harness()
    params = iv.roadbn_params()
    rows = []
    for kind, amount, mu in CASES:
        for seed in SEEDS[:1] if quick else SEEDS:
            bus = iv.drive(kind, amount, mu, duration=4.0, seed=seed)
            obs = FrictionObserver(params)
            est = np.array([(bus.t[i], e.mu, e.std) for i, s in enumerate(bus.samples())
                            if (e := obs.step(*s)) is not None]).reshape(-1, 3)
            row = {"kind": kind, "amount": amount, "mu": mu, "seed": seed, "emitted": int(len(est))}
            if len(est):
                late = est[est[:, 0] >= 3.0]
                row.update(first_s=float(est[0, 0] - 1.0), last=float(est[-1, 1]),
                           worst_late=float(np.abs(late[:, 1] - mu).max()) if len(late) else None,
                           within_3_std=float(np.mean(np.abs(est[:, 1] - mu) <= 3 * est[:, 2])),
                           median_std=float(np.median(est[:, 2])))
            rows.append(row)
    return {"rows": rows, "model": "CommonRoad multi-body model, BMW 320i (vehicle 2), 20 m/s, manoeuvre at 1 s"}

"""Scenarios: simulated drives as data, turned into an event log and a truth table.

A scenario is a dict (see :data:`SCENARIOS`): the road as segments (length,
pavement, weather, mu_max) driven ``laps`` times at ``speed``; the air
temperature; manoeuvres (kind, start, duration, amount, as in
:mod:`sensors.simulator`) so that the friction observer gets excitation;
the camera's error episodes (``camera_episodes``: the fields of
:class:`sensors.camera_episodes.CameraEpisodes`, its defaults when absent);
camera faults (a stretch of road, by pavement and weather, on which a share
``probability`` of the frames read ``label``, in episodes too); the acoustic
sensors' mean latency; sensor drop-outs (a sensor silent between two times).
``simulate_scenario`` runs the vehicle simulator on it, draws every sensor's
readings through the models of ``sensors/`` at their rates, runs the friction
observer on the bus signals, and returns the event log (columns drive, t,
sensor, value, scores) and the truth (drive, t, R, W, mu_max: state names and
the true mu value).
"""
from __future__ import annotations

import copy
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa

from dbn.paper import CAMERA_CLASSES, camera_row
from sensors.camera_episodes import CameraEpisodes, camera_labels, glare_mask
from sensors.simulator import SIGNALS, Manoeuvre, simulate

from .bus import WHEELS
from .config import Config, load_config

RATES = {"camera": 15.0, "rcs": 10.0, "air_temperature": 1.0, "speed": 50.0}

_TEST_TRACK_LAP = [
    # the paper's drive: dry asphalt, wet cobblestone, wet concrete, back to wet cobblestone, wet asphalt
    (120.0, "asphalt", "dry", 1.0),
    (80.0, "cobblestone", "wet", 0.4),
    (110.0, "concrete", "wet", 0.8),
    (60.0, "cobblestone", "wet", 0.4),
    (130.0, "asphalt", "wet", 0.65),
    (100.0, "asphalt", "dry", 1.0),
]

SCENARIOS: dict[str, dict] = {
    "test-track": {
        "about": "The paper's test-track drive: dry asphalt, wet cobblestone, wet concrete and wet asphalt, "
                 "wet for positive x, about +8 degC; the camera reads the wet concrete as snow and the wet "
                 "cobblestone now and then as dry cobblestone; the acoustic sensors answer late.",
        "segments": _TEST_TRACK_LAP, "laps": 3, "speed": 12.0, "air_temperature": 8.0,
        "precipitation": False,
        "manoeuvres": [("brake", 12.0, 2.5, 3.0), ("step_steer", 40.0, 3.0, 0.05), ("brake", 75.0, 2.0, 2.5),
                       ("sine_steer", 100.0, 6.0, 0.04), ("step_steer", 140.0, 3.0, -0.05)],
        "camera_faults": [{"pavement": "concrete", "weather": "wet", "label": "S", "probability": 0.85},
                          {"pavement": "cobblestone", "weather": "wet", "label": "CbD", "probability": 0.12}],
        "rcs_latency": 1.5, "dropouts": [],
    },
    "winter": {
        "about": "A winter drive near 0 degC: snow on asphalt and concrete, a cleared stretch, falling snow.",
        "segments": [(300.0, "asphalt", "snow", 0.25), (200.0, "asphalt", "wet", 0.6),
                     (250.0, "concrete", "snow", 0.3), (150.0, "asphalt", "dry", 0.95)],
        "laps": 2, "speed": 14.0, "air_temperature": -1.5, "precipitation": True,
        "manoeuvres": [("brake", 20.0, 2.0, 1.5), ("step_steer", 70.0, 3.0, 0.03), ("brake", 110.0, 2.0, 2.0)],
        "camera_faults": [], "rcs_latency": 1.0, "dropouts": [],
    },
    "rain": {
        "about": "Rain starts and ends during the drive: dry asphalt and concrete turn wet and dry again.",
        "segments": [(400.0, "asphalt", "dry", 1.0), (300.0, "asphalt", "wet", 0.65),
                     (300.0, "concrete", "wet", 0.8), (300.0, "asphalt", "dry", 1.0)],
        "laps": 1, "speed": 16.0, "air_temperature": 12.0, "precipitation": True,
        "manoeuvres": [("brake", 15.0, 2.0, 3.0), ("step_steer", 35.0, 3.0, 0.03), ("brake", 60.0, 2.0, 3.0)],
        "camera_faults": [], "rcs_latency": 1.0, "dropouts": [],
    },
    "dropouts": {
        "about": "The test track with sensor drop-outs and long gaps: the camera, one acoustic sensor and "
                 "the speed stream go silent for a while.",
        "segments": _TEST_TRACK_LAP, "laps": 2, "speed": 12.0, "air_temperature": 8.0, "precipitation": False,
        "manoeuvres": [("brake", 12.0, 2.5, 3.0), ("step_steer", 40.0, 3.0, 0.05)],
        "camera_faults": [], "rcs_latency": 1.5,
        "dropouts": [("camera", 20.0, 35.0), ("rcs_left", 30.0, 70.0), ("speed", 50.0, 54.0),
                     ("camera", 60.0, 62.0), ("air_temperature", 0.0, 60.0)],
    },
}


def scenario(name: str) -> dict:
    try:
        return copy.deepcopy(SCENARIOS[name])
    except KeyError:
        raise ValueError(f"unknown scenario {name!r}; scenarios are {', '.join(SCENARIOS)}") from None


def _segment_at(segments, s: np.ndarray):
    """Index of the segment under each distance (the road repeats lap after lap)."""
    ends = np.cumsum([seg[0] for seg in segments])
    return np.searchsorted(ends, np.mod(s, ends[-1]), side="right")


def _silent(dropouts, sensor: str, t: np.ndarray) -> np.ndarray:
    quiet = np.zeros(t.shape, bool)
    for name, start, end in dropouts:
        if name == sensor:
            quiet |= (t >= start) & (t < end)
    return quiet


@dataclass(frozen=True)
class Simulated:
    """A simulated drive: its event log, its truth table and its bus table (``streams.bus``)."""

    log: pa.Table
    truth: pa.Table
    bus: pa.Table


def simulate_scenario(name: str, seed: int = 0, drive: str | None = None,
                      config: str | Path | Mapping[str, object] | Config | None = None) -> tuple[pa.Table, pa.Table]:
    """(event log, truth table) of a scenario, as pyarrow Tables (columns as in the module docstring)."""
    sim = simulate_drive(name, seed, drive, config)
    return sim.log, sim.truth


def simulate_drive(name: str, seed: int = 0, drive: str | None = None,
                   config: str | Path | Mapping[str, object] | Config | None = None,
                   observer_events: bool = True, seconds: float | None = None) -> Simulated:
    """A scenario simulated with the car and sensors of ``config`` (``streams.config``; default: the
    defaults). With ``observer_events`` the event log holds the friction observer's estimates (at
    50 Hz, the observer run on the bus signals); without, it has none and the bus table is the
    observer's input (``roadbn replay --bus``). ``seconds``: only the drive's first seconds (the same
    road; other random draws than the whole drive's)."""
    cfg = load_config(config)
    sc = scenario(name)
    rng = np.random.default_rng(seed)
    segs = sc["segments"]
    lap = sum(s[0] for s in segs)
    duration = sc["laps"] * lap / sc["speed"]
    if seconds is not None:
        if not (math.isfinite(seconds) and seconds > 0):
            raise ValueError(f"seconds must be a positive number, got {seconds!r}")
        duration = min(duration, float(seconds))
    road = []
    for k in range(sc["laps"]):
        start = k * lap
        for length, _, _, mu in segs:
            road.append((start, mu))
            start += length
    manoeuvres = [Manoeuvre(*m) for m in sc["manoeuvres"]]
    bus = simulate(duration, sc["speed"], road, manoeuvres, params=cfg.vehicle, seed=seed)
    t_bus = bus.signal("t")
    drive = drive or f"{name}-{seed}"

    def truth_at(s):
        return _segment_at(segs, np.asarray(s))

    def at_time(t):  # distance at arbitrary times, from the 100 Hz truth
        return np.interp(t, t_bus, bus.distance)

    events = []  # (t, sensor, value, scores)
    # speed
    for t in np.arange(0.0, duration, 1.0 / RATES["speed"]):
        k = min(int(round(t * 100)), len(t_bus) - 1)
        events.append((t, "speed", float(bus.signal("speed")[k]), None))
    # camera: the road 6.3 m ahead, errors in episodes (sensors.camera_episodes), faults on their stretches
    readers = cfg.readers()
    cam = readers["camera"]
    frames = np.arange(0.02, duration, 1.0 / RATES["camera"])
    under = [segs[int(i)] for i in truth_at(at_time(frames) + cfg.look_ahead)]
    truth_class = np.array([camera_row(seg[1], seg[2]) for seg in under])
    episodes = CameraEpisodes(**sc.get("camera_episodes", {}))
    glare = glare_mask(frames, episodes, rng)
    rows = np.where(glare[:, None], cam.degraded[truth_class], cam.nominal[truth_class])
    for fault in sc["camera_faults"]:  # a fault reads ``label`` on a share ``probability`` of its stretch's frames
        on = np.array([(seg[1], seg[2]) == (fault["pavement"], fault["weather"]) for seg in under], bool)
        rows[on] *= 1.0 - fault["probability"]
        rows[on, CAMERA_CLASSES.index(fault["label"])] += fault["probability"]
    labels = camera_labels(truth_class, frames, rows, rng, episodes)
    events.extend((float(t), "camera", float(label), None) for t, label in zip(frames, labels))
    # acoustic sensors: the wetness they report lags W by a random delay at each change
    for side, offset in (("rcs_left", 0.03), ("rcs_right", 0.07)):
        rcs = readers[side]
        times = np.arange(offset, duration, 1.0 / RATES["rcs"])
        weather_now = np.array([segs[int(i)][2] for i in truth_at(at_time(times))])
        pavement = np.array([segs[int(i)][1] for i in truth_at(at_time(times))])
        reported = weather_now.copy()
        switch_at = 0.0
        for j in range(1, len(times)):
            if weather_now[j] != weather_now[j - 1]:
                switch_at = times[j] + rng.exponential(sc["rcs_latency"])
            if times[j] < switch_at:
                reported[j] = reported[j - 1]
        for t, w, r in zip(times, reported, pavement):
            events.append((t, side, float(rcs.sample(str(w), str(r), rng)), None))
    # air temperature
    air = readers["air_temperature"]
    for t in np.arange(0.5, duration, 1.0 / RATES["air_temperature"]):
        events.append((t, "air_temperature", air.sample(sc["air_temperature"], rng), None))
    # the friction observer on the bus signals
    col = {n: i for i, n in enumerate(SIGNALS)}
    if observer_events:
        obs = cfg.friction_observer()
        for k, row in enumerate(bus.signals):
            est = obs.step(row[col["steering"]], row[2:6], row[6:10], row[col["yaw_rate"]], row[col["ax"]],
                           row[col["ay"]])
            if est is not None and k % 2 == 0:  # 50 Hz
                events.append((float(row[0]), "friction_observer", min(est.mu, 2.0), None))
    events.sort(key=lambda e: e[0])
    ts = np.array([e[0] for e in events])
    keep = np.ones(len(events), bool)
    for sensor in {d[0] for d in sc["dropouts"]}:
        is_sensor = np.array([e[1] == sensor for e in events])
        keep &= ~(is_sensor & _silent(sc["dropouts"], sensor, ts))
    events = [e for e, k in zip(events, keep) if k]
    log = pa.table({
        "drive": pa.array([drive] * len(events)),
        "t": pa.array([e[0] for e in events], type=pa.float64()),
        "sensor": pa.array([e[1] for e in events]).dictionary_encode(),
        "value": pa.array([e[2] for e in events], type=pa.float64()),
        "scores": pa.array([e[3] for e in events], type=pa.list_(pa.float32())),
    })
    idx = truth_at(bus.distance)
    truth = pa.table({
        "drive": pa.array([drive] * len(t_bus)), "t": pa.array(t_bus, type=pa.float64()),
        "R": pa.array([segs[int(i)][1] for i in idx]), "W": pa.array([segs[int(i)][2] for i in idx]),
        "mu_max": pa.array(bus.mu, type=pa.float64()), "distance": pa.array(bus.distance, type=pa.float64()),
    })
    names = {"t": "t", "steering": "steering", "yaw_rate": "yaw_rate", "ax": "ax", "ay": "ay",
             **{f"torque_{i + 1}": f"torque_{w}" for i, w in enumerate(WHEELS)},
             **{f"omega_{i + 1}": f"omega_{w}" for i, w in enumerate(WHEELS)}}
    bus_table = pa.table({"drive": pa.array([drive] * len(t_bus)),
                          **{ours: pa.array(bus.signal(theirs), type=pa.float64()) for theirs, ours in names.items()}})
    return Simulated(log, truth, bus_table)


def describe() -> str:
    return "\n".join(f"{name}: {sc['about']}" for name, sc in SCENARIOS.items())


"""Bus tables: the vehicle's bus signals in, the friction observer's estimates out.

A bus table (Parquet or Arrow IPC) has one row per bus sample:

| column | type | meaning |
|---|---|---|
| drive | string or integer, optional | which drive of the event log the sample belongs to |
| t | float64 seconds, timestamp, or integers with a time unit | sample time |
| steering | float | steering angle at the front wheels [rad], positive to the left |
| steering_wheel | float | instead of ``steering``: the steering-wheel angle [rad], divided by ``vehicle.steering_ratio`` |
| torque_fl, torque_fr, torque_rl, torque_rr | float | wheel torques [N m], drive positive, brake negative |
| omega_fl, omega_fr, omega_rl, omega_rr | float | wheel speeds [rad/s] |
| yaw_rate | float | [rad/s], positive to the left |
| ax, ay | float | accelerations [m/s^2], ISO 8855 (x forward, y left) |
| speed | float, optional | speed over ground [m/s] (e.g. GNSS): a measurement of the observer's speed, where not null |

:func:`observe` runs the configured car's friction observer over one drive's
samples in time order, each with its own time step (the difference of the
timestamps). A sample with a signal that is not finite or outside its
plausible range (``sensors.observer.BusLimits``), or that is not later than
the sample before it, changes nothing and becomes a rejected row with its
reason; an observer estimate becomes a ``friction_observer`` event at the
sample's time. The observer takes the same steps as in ``RoadFilter.update_bus``
fed the same samples one at a time (which raises ``ValueError`` for a bad
signal where replay writes a rejected row).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pyarrow as pa

from sensors import Speed

from .config import Config

if TYPE_CHECKING:
    from sensors.observer import FrictionObserver

WHEELS = ("fl", "fr", "rl", "rr")
#: The largest plausible speed over ground [m/s], as ``sensors.Speed``'s.
MAX_SPEED = Speed().valid_range[1]
#: The status of a bus sample on which the observer's state stopped being finite.
OBSERVER_RESET = "friction observer reset: its state stopped being finite; it starts afresh from the next sample"
#: A bus sample on which the observer emitted nothing.
SILENT = None
#: The bus sample's 12 values, in the order of ``FrictionObserver.step``.
SIGNALS = ("steering", *(f"torque_{w}" for w in WHEELS), *(f"omega_{w}" for w in WHEELS), "yaw_rate", "ax", "ay")
OPTIONAL = ("drive", "steering_wheel", "speed")


@dataclass
class DriveBus:
    """One drive's bus samples: input row numbers, times [s], the 12 values per sample (``SIGNALS``) and
    the speed over ground (NaN where the table has none); ``steering_ratio`` where the steering came
    as the steering-wheel angle (and was divided by it)."""

    rows: np.ndarray
    t: np.ndarray
    values: np.ndarray
    speed: np.ndarray
    steering_ratio: float | None = None


def check_bus_schema(schema: pa.Schema, path: Path, error: type[Exception]) -> None:
    """Raise ``error`` (an exception class) naming a missing or mistyped column of a bus table."""
    names = set(schema.names)
    steer = "steering" if "steering" in names else ("steering_wheel" if "steering_wheel" in names else None)
    if steer is None:
        raise error(f"{path}: bus column 'steering' is missing (the angle at the wheels [rad]; or give "
                    "'steering_wheel', the steering-wheel angle [rad], with vehicle.steering_ratio)")
    for name in ("t", *SIGNALS[1:], steer):
        if name not in names:
            raise error(f"{path}: bus column '{name}' is missing; a bus table needs t, {', '.join(SIGNALS)}")
        kind = schema.field(name).type
        if name != "t" and not (pa.types.is_floating(kind) or pa.types.is_integer(kind)):
            raise error(f"{path}: bus column '{name}' has type {kind}; it must be a number (float64)")
    if "speed" in names and not (pa.types.is_floating(schema.field("speed").type)
                                 or pa.types.is_integer(schema.field("speed").type)):
        raise error(f"{path}: bus column 'speed' has type {schema.field('speed').type}; it must be float64 m/s")


def bus_speed(table: pa.Table) -> np.ndarray:
    """The bus table's speed over ground [m/s], NaN where it is null or the table has none."""
    if "speed" not in table.column_names:
        return np.full(table.num_rows, math.nan)
    return table.column("speed").cast(pa.float64()).to_numpy()


def bus_values(table: pa.Table, config: Config) -> np.ndarray:
    """The (n, 12) float64 values of a bus table's rows (nulls as NaN), steering at the wheels."""
    out = np.empty((table.num_rows, 12))
    for j, name in enumerate(SIGNALS):
        if name == "steering" and "steering" not in table.column_names:
            col = table.column("steering_wheel")
            scale = 1.0 / config.vehicle.steering_ratio
        else:
            col, scale = table.column(name), 1.0
        out[:, j] = col.cast(pa.float64()).to_numpy() * scale
    return out


def _reasons(bus: DriveBus, limits, max_time: float) -> list:
    """Per sample, the text of its rejection (naming its input row) or None; the time order is
    checked by :func:`observe`."""
    rows, t, values = bus.rows, bus.t, bus.values
    reasons = [None] * len(t)
    bounds = limits.bounds
    with np.errstate(invalid="ignore"):
        bad_value = ~(np.abs(values) <= bounds)   # NaN fails too
    bad_time = ~(np.abs(t) <= max_time)
    for i in np.flatnonzero(bad_value.any(axis=1) | bad_time).tolist():
        if bad_time[i]:
            reasons[i] = f"rejected: bus row {rows[i]}: time {float(t[i]):g} is not finite or beyond +-{max_time:g} s"
            continue
        j = int(np.flatnonzero(bad_value[i])[0])
        if j == 0 and bus.steering_ratio is not None:
            ratio = bus.steering_ratio
            reasons[i] = (f"rejected: bus row {rows[i]}: steering_wheel {float(values[i, 0]) * ratio:g} rad must be "
                          f"finite and within +-{bounds[0] * ratio:g} (+-{bounds[0]:g} rad at the wheels, "
                          f"steering ratio {ratio:g})")
            continue
        reasons[i] = (f"rejected: bus row {rows[i]}: {SIGNALS[j]} {float(values[i, j]):g} must be finite and "
                      f"within +-{bounds[j]:g}")
    return reasons


def observe(bus: DriveBus, observer: FrictionObserver, max_time: float) -> tuple[np.ndarray, list, list]:
    """The observer over one drive's samples, in sample order: (times, sensors, readings), one per
    sample. A reading is the estimate (a float) of a ``friction_observer`` event, ``SILENT`` for a
    sample without an estimate (the road filter takes no slice for it and writes no row),
    ``OBSERVER_RESET`` for an observer that started afresh (no slice either, with a row of that
    status), or the status text of a rejected sample (its row carries the latest belief)."""
    reasons = _reasons(bus, observer.limits, max_time)
    times, sensors, readings = [], [], []
    last = -math.inf
    for i in range(len(bus.t)):
        t = float(bus.t[i])
        reason = reasons[i]
        speed = float(bus.speed[i])
        if reason is None and not (math.isnan(speed) or 0.0 <= speed <= MAX_SPEED):
            reason = f"rejected: bus row {bus.rows[i]}: speed {speed:g} must be within 0..{MAX_SPEED:g} m/s"
        if reason is None and t <= last:
            reason = (f"rejected: bus row {bus.rows[i]}: not after the previous sample (at {t:.6g} s, previous "
                      f"{last:.6g} s)")
        if reason is not None:
            times.append(t)
            sensors.append("bus")
            readings.append(reason)
            continue
        resets = observer.resets
        est = observer.step_checked(bus.values[i], None if last == -math.inf else t - last,
                                    None if math.isnan(speed) else speed)
        last = t
        times.append(t)
        if observer.resets != resets:
            sensors.append("bus")
            readings.append(OBSERVER_RESET)
        elif est is not None:
            sensors.append("friction_observer")
            readings.append(float(est.mu))
        else:
            sensors.append("bus")
            readings.append(SILENT)
    return np.array(times, dtype=np.float64), sensors, readings

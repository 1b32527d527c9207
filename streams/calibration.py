"""Tire calibration: a car's slip stiffness from its bus signals in ordinary driving (``roadbn calibrate``).

The friction observer reads mu_max from how the tire forces bend away from
the slip stiffness, so a slip stiffness that is off reads as a wrong mu_max.
Far from the limit the forces are linear in the slip and do not depend on
mu_max, so ordinary driving (speeding up, braking gently) shows the slip
stiffness alone: a calibrating observer (``FrictionObserver(calibrate=mu)``)
holds mu_max at a value for a dry road and estimates a factor on the
configured slip stiffness. Each drive of the bus table gives a factor and
its standard deviation; the drives are combined by inverse variance (each
drive's estimate carries the prior 1 +- 0.5 once, negligible against a few
seconds of data).

The cornering stiffness is not calibrated: in quasi-steady cornering a car
whose front and rear stiffness per unit load are alike steers the same
whatever their value, and the transients of ordinary driving did not
identify it on a multi-body model; it stays as configured.
"""
from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

from sensors.observer import FrictionObserver, stiffness_factor

from .bus import OBSERVER_RESET, DriveBus, observe
from .config import Config, load_config
from .filter import MAX_TIME


@dataclass(frozen=True)
class Calibration:
    """The configuration with the calibrated slip stiffness, and what it rests on."""

    config: Config
    factor: float        # calibrated / configured slip stiffness
    std: float           # standard deviation of the factor
    samples: int         # bus samples used
    drives: int          # drives that gave a factor


#: The largest standard deviation of the calibrated factor that ``roadbn calibrate`` writes a configuration
#: with: beyond it the drive does not determine the stiffness (16 s of ordinary driving gives about 1 %).
MAX_FACTOR_STD = 0.1


def calibrate(buses: dict[str, DriveBus], config: str | Path | Mapping[str, object] | Config | None = None,
              mu: float = 1.0) -> Calibration:
    """Calibrate the slip stiffness of ``config``'s car on ``buses`` (drive -> ``streams.bus.DriveBus``,
    as ``streams.replay.read_bus`` gives), assuming mu_max ``mu`` (a dry road)."""
    cfg = load_config(config)
    weights = total = 0.0
    samples = drives = 0
    for bus in buses.values():
        observer = FrictionObserver(cfg.vehicle, cfg.observer, limits=cfg.bus, calibrate=mu)
        _, _, readings = observe(bus, observer, MAX_TIME)
        if observer.started is None:   # no usable sample, or it ended in a fresh start
            continue
        factor, std = stiffness_factor(observer)
        weights += 1.0 / std ** 2
        total += factor / std ** 2
        samples += sum(not isinstance(r, str) or r == OBSERVER_RESET for r in readings)
        drives += 1
    if weights == 0.0:
        raise ValueError("calibration: no drive of the bus table gave usable samples")
    factor, std = total / weights, math.sqrt(1.0 / weights)
    vehicle = dataclasses.replace(cfg.vehicle, slip_stiffness=cfg.vehicle.slip_stiffness * factor)
    return Calibration(dataclasses.replace(cfg, vehicle=vehicle), factor, std, samples, drives)

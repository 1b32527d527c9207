"""The friction observer's settings and the plausible ranges of the bus signals.

They live apart from :mod:`sensors.observer` (and its filterpy) so that a
configuration can name them without loading the filter; ``sensors.observer``
re-exports both.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from .vehicle import check_fields, param


@dataclass(frozen=True)
class ObserverSettings:
    """Tuning of the friction observer. The process noises are standard deviations per 10 ms of
    bus time (a step of another length scales their variances with it); every field states its
    unit, meaning and plausible range, and a value outside raises ``ValueError``."""

    mu0: float = param(0.7, "", "initial estimate: the middle of the range of dry and wet roads", 0.05, 1.5)
    mu0_std: float = param(0.3, "", "standard deviation of the initial estimate", 0.01, 2.0)
    mu_walk: float = param(0.004, "per 10 ms", "random walk of mu_max (0.04 per second)", 0.0, 0.1)
    threshold: float = param(0.02, "", "sensitivity |S_mu| (paper eq. 2) above which an estimate is emitted ...", 0.0, 1.0)
    max_std: float = param(0.1, "", "... once its standard deviation is below this", 0.001, 1.0)
    q_yaw: float = param(0.005, "rad/s per 10 ms", "process noise of the yaw rate", 1e-6, 1.0)
    q_beta: float = param(0.001, "rad per 10 ms", "process noise of the side-slip angle", 1e-6, 1.0)
    q_omega: float = param(0.1, "rad/s per 10 ms", "process noise of the wheel speeds", 1e-6, 10.0)
    q_speed: float = param(0.01, "m/s per 10 ms", "process noise of the speed", 1e-6, 1.0)
    q_torque: float = param(10.0, "N m per 10 ms", "random walk of each wheel torque (100 N m per second)", 1e-3, 1e4)
    torque_jump: float = param(2.0, "", "a measured torque further from its state than this many standard deviations "
                               "(of the two together) has stepped within the bus interval: the state moves to the "
                               "middle, and its variance grows by the square of half the gap (a brake or throttle "
                               "step). 2: noise alone crosses it on 5 % of the samples, where it moves the state "
                               "by about one noise std; a brake step of 0.5 g is 30 of them", 0.0, 100.0)
    r_omega: float = param(0.03, "rad/s", "noise of the wheel-speed signals", 1e-4, 10.0)
    r_yaw: float = param(0.002, "rad/s", "noise of the yaw-rate signal", 1e-5, 1.0)
    r_accel: float = param(0.3, "m/s^2", "noise of a_x and a_y: the sensors' 0.05 plus the model's remaining error "
                           "(load transfer, substeps)", 1e-3, 10.0)
    r_torque_share: float = param(0.02, "", "noise of the torque signals: this share of the value ...", 0.0, 0.5)
    r_torque_floor: float = param(5.0, "N m", "... plus this", 0.01, 1000.0)
    min_speed: float = param(3.0, "m/s", "below this speed the observer only follows and emits nothing", 0.5, 50.0)
    substeps: int = param(5, "per 10 ms", "model steps per 10 ms of bus time: the wheels' backward-Euler lag is one "
                          "substep", 1, 100)
    r_speed: float = param(0.05, "m/s", "noise of a speed-over-ground signal (GNSS), where the bus has one",
                           0.001, 10.0)
    max_dt: float = param(0.1, "s", "a longer gap between two bus samples restarts the observer from the later one",
                          0.01, 10.0)

    speed_from_accelerometer: bool = field(default=True, metadata={
        "doc": "true: the speed integrates the measured accelerations (their noise and the road's grade are "
               "its process noise q_speed); false: it follows the model's tire forces. With every wheel braked "
               "the speed is observed only through the tire model, and an error in it reads as a wrong slip "
               "and so as a wrong mu_max"})
    body_accelerometer: bool = field(default=False, metadata={
        "doc": "false: the bus a_x, a_y are level (roll and pitch compensated); true: they come from a sensor "
               "fixed to the body, and the observer adds the gravity that vehicle.roll_gradient and "
               "vehicle.pitch_gradient tilt into its axes"})

    def __post_init__(self):
        check_fields(self, "observer")
        if not isinstance(self.substeps, int):
            raise ValueError(f"observer.substeps = {self.substeps!r} must be an integer")
        for name in ("body_accelerometer", "speed_from_accelerometer"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"observer.{name} = {getattr(self, name)!r} must be true or false")


_NUMBERS = frozenset((float, int, np.float64, np.float32, np.int64, np.int32))


def _four(values) -> bool:
    """Four numbers, as a float or integer array or a list or tuple of floats and ints (no bools)."""
    if isinstance(values, np.ndarray):
        return values.shape == (4,) and values.dtype.kind in "fiu"
    return isinstance(values, (list, tuple)) and len(values) == 4 and all(type(v) in _NUMBERS for v in values)


def _shown(value) -> str:
    """``value`` for a message: its repr, cut short."""
    try:
        text = repr(value)
    except ValueError:  # an integer of more digits than Python prints
        return "(an integer too long to print)"
    return text if len(text) <= 60 else text[:57] + "..."


@dataclass(frozen=True)
class BusLimits:
    """The plausible range of each bus signal; a sample outside it is a fault and is refused.

    Each bound is well beyond what a road car produces, so that only broken
    signals (a wrong scale, an overflowed counter, a decoding error) fall
    outside: steering 1 rad at the wheels (57 deg, past full lock), 10,000 N m
    per wheel (a strong electric drive is about 3,000 N m at the wheel),
    3,000 rad/s of wheel speed (ten times a road car's top speed on a 0.3 m
    radius; the simulator's unlimited wheelspin on ice passes 1,000 rad/s),
    3 rad/s of yaw rate (a full spin in two seconds), 30 m/s^2 (3 g) of
    acceleration. A configuration's ``[bus]`` table sets them (a truck's wheel
    torques, a sensor with another range).
    """

    steering: float = param(1.0, "rad", "a sample with a larger |steering angle at the wheels| is refused", 0.01, 10.0)
    torque: float = param(10000.0, "N m", "... with a larger |wheel torque|", 1.0, 1e6)
    omega: float = param(3000.0, "rad/s", "... with a larger |wheel speed|", 1.0, 1e5)
    yaw_rate: float = param(3.0, "rad/s", "... with a larger |yaw rate|", 0.01, 100.0)
    accel: float = param(30.0, "m/s^2", "... with a larger |a_x| or |a_y|", 1.0, 1000.0)

    def __post_init__(self):
        check_fields(self, "bus")
        # the bound of each of a checked sample's 12 values
        object.__setattr__(self, "bounds", np.array([self.steering] + [self.torque] * 4 + [self.omega] * 4
                                                     + [self.yaw_rate] + [self.accel] * 2))

    def check(self, steering: float, torques: Sequence[float] | np.ndarray, omegas: Sequence[float] | np.ndarray,
              yaw_rate: float, ax: float, ay: float) -> np.ndarray:
        """The sample as 12 float64 values (steering, 4 torques, 4 wheel speeds, yaw rate, a_x, a_y),
        or ``ValueError`` naming the signal that is missing, not a number, or out of range."""
        numbers = _NUMBERS
        if (type(steering) in numbers and type(yaw_rate) in numbers and type(ax) in numbers and type(ay) in numbers
                and _four(torques) and _four(omegas)):
            out = np.empty(12)
            try:
                out[0], out[9], out[10], out[11] = steering, yaw_rate, ax, ay
                out[1:5] = torques
                out[5:9] = omegas
            except OverflowError:  # an integer beyond every float: named below
                pass
            else:
                if (np.abs(out) <= self.bounds).all():
                    return out   # the common case; anything else gets the checks below, which name the fault
        out = np.empty(12)
        for i, (name, value, limit, count) in enumerate((
                ("steering", steering, self.steering, 1), ("torques", torques, self.torque, 4),
                ("omegas", omegas, self.omega, 4), ("yaw_rate", yaw_rate, self.yaw_rate, 1),
                ("ax", ax, self.accel, 1), ("ay", ay, self.accel, 1))):
            lo = (0, 1, 5, 9, 10, 11)[i]
            try:
                raw = np.asarray(value)
            except (TypeError, ValueError):
                raise ValueError(f"bus sample: {name} {_shown(value)} is not a number") from None
            if raw.dtype.kind not in "fiu":  # text, a bool, None, a ragged list, an integer beyond a float
                raise ValueError(f"bus sample: {name} {_shown(value)} is not a number a float can hold")
            vec = raw.astype(np.float64)
            if vec.shape != ((count,) if count > 1 else ()):
                raise ValueError(f"bus sample: {name} needs {'one number' if count == 1 else f'{count} numbers (fl, fr, rl, rr)'}, "
                                 f"got {_shown(value)}")
            if not np.all(np.isfinite(vec)) or np.any(np.abs(vec) > limit):
                raise ValueError(f"bus sample: {name} {vec.tolist()} must be finite and within +-{limit:g}")
            out[lo:lo + count] = vec.ravel()
        return out

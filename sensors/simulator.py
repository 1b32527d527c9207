"""A vehicle simulator on the two-track model: driver inputs in, noisy bus signals out.

The plant runs at 1 kHz (semi-implicit, see :mod:`sensors.vehicle`); the
driver and the bus run at 100 Hz. A road is a list of (distance from which it
holds [m], mu_max); each wheel sees the road under it. Manoeuvres are data:
``Manoeuvre(kind, start, duration, amount)`` with kind

* ``"constant"``: hold ``amount`` m/s from then on (the driver holds the
  initial speed until told otherwise, and returns to it after each manoeuvre,
  accelerating by at most 2 m/s^2 and braking by at most 3 m/s^2);
* ``"coast"``: no torque at all (``amount`` is ignored);
* ``"brake"``: straight braking at ``amount`` m/s^2, brake balance 70/30;
* ``"accelerate"``: ``amount`` m/s^2 of front-wheel drive;
* ``"step_steer"``: a steering step of ``amount`` rad at the wheels, ramped in 0.15 s;
* ``"sine_steer"``: ``amount`` rad at ``frequency`` Hz.

A traction control cuts the drive torque of a wheel whose slip exceeds 8 %
(to none at 12 %), so that a driven wheel on a slippery road does not spin
up; braking has no ABS (a manoeuvre beyond the road's friction locks wheels).

Bus signals (units and noise, standard deviations): steering angle at the
wheels [rad, 0.001], wheel torques [N m, 2 % + 5], wheel speeds [rad/s, 0.03],
yaw rate [rad/s, 0.002], a_x and a_y [m/s^2, 0.05], speed [m/s, 0.03].
"""
from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np

from .vehicle import AUX_AX, AUX_AY, N_AUX, VehicleParams, step

PLANT_DT = 0.001
BUS_DT = 0.01
SIGNALS = ("t", "steering", "torque_1", "torque_2", "torque_3", "torque_4",
           "omega_1", "omega_2", "omega_3", "omega_4", "yaw_rate", "ax", "ay", "speed")
NOISE = {"steering": 0.001, "omega": 0.03, "yaw_rate": 0.002, "ax": 0.05, "ay": 0.05, "speed": 0.03}
KINDS = ("constant", "coast", "brake", "accelerate", "step_steer", "sine_steer")
#: The driver's speed control stays within these accelerations [m/s^2].
MAX_ACCEL, MAX_DECEL = 2.0, 3.0
#: Traction control: a driven wheel's torque is cut back linearly from this slip on, to none at TCS_CUT.
TCS_SLIP, TCS_CUT = 0.08, 0.12


def traction_control(torques: np.ndarray, omegas: np.ndarray, speed: float, radius: float) -> None:
    """Cut the drive torque of each wheel that spins (slip above ``TCS_SLIP``), in place, as a car's traction
    control does; braking torques are left alone."""
    ref = max(speed, 1.0)
    for i in range(4):
        if torques[i] > 0:
            slip = (omegas[i] * radius - speed) / ref
            if slip > TCS_SLIP:
                torques[i] *= max(0.0, 1.0 - (slip - TCS_SLIP) / (TCS_CUT - TCS_SLIP))


@dataclass(frozen=True)
class Manoeuvre:
    kind: str
    start: float
    duration: float
    amount: float
    frequency: float = 0.5

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ValueError(f"unknown manoeuvre {self.kind!r}; kinds are {list(KINDS)}")
        if not (self.duration > 0 and self.start >= 0):
            raise ValueError(f"manoeuvre {self.kind}: start must be >= 0 and duration > 0 s")


@dataclass
class Drive:
    """The bus signals (``signals[:, SIGNALS.index(name)]``) and the truth at 100 Hz."""

    signals: np.ndarray
    distance: np.ndarray
    speed: np.ndarray
    mu: np.ndarray
    states: np.ndarray
    accelerations: np.ndarray = field(repr=False)

    def signal(self, name: str) -> np.ndarray:
        return self.signals[:, SIGNALS.index(name)]


def road_mu(road: Sequence[tuple[float, float]], s: float) -> float:
    """mu_max at distance ``s`` of a road [(from_distance, mu), ...] sorted by distance."""
    mu = road[0][1]
    for start, value in road:
        if s >= start:
            mu = value
        else:
            break
    return mu


def simulate(duration: float, speed: float, road: Iterable[tuple[float, float]], manoeuvres: Sequence[Manoeuvre] = (),
             params: VehicleParams | None = None, seed: int = 0, noise: bool = True) -> Drive:
    """Drive for ``duration`` seconds from ``speed`` m/s on ``road``, doing ``manoeuvres``."""
    params = params or VehicleParams()
    p = params.array()
    rng = np.random.default_rng(seed)
    road = sorted((float(a), float(b)) for a, b in road)
    x = np.zeros(7)
    x[6] = speed
    x[2:6] = speed / params.wheel_radius
    new = np.empty(7)
    aux = np.zeros(N_AUX)
    dx = np.zeros(7)
    u = np.zeros(5)
    mu = np.empty(4)
    n = int(round(duration / BUS_DT))
    signals = np.empty((n, len(SIGNALS)))
    states = np.empty((n, 7))
    acc = np.empty((n, 2))
    dist = np.empty(n)
    mus = np.empty(n)
    s = 0.0
    target = speed
    integral = 0.0
    m, rad = params.mass, params.wheel_radius
    substeps = int(round(BUS_DT / PLANT_DT))
    for k in range(n):
        t = k * BUS_DT
        # the driver, at 100 Hz
        active = [mv for mv in manoeuvres if mv.start <= t < mv.start + mv.duration]
        delta = 0.0
        brake = drive = None
        coast = False
        for mv in active:
            if mv.kind == "constant":
                target = mv.amount
            elif mv.kind == "coast":
                coast = True
            elif mv.kind == "brake":
                brake = mv.amount
            elif mv.kind == "accelerate":
                drive = mv.amount
            elif mv.kind == "step_steer":
                delta += mv.amount * min(1.0, (t - mv.start) / 0.15)
            else:
                delta += mv.amount * math.sin(2 * math.pi * mv.frequency * (t - mv.start))
        resist = 0.5 * params.air_density * params.drag_area * x[6] ** 2 + params.rolling_resistance * m * 9.81
        torques = np.zeros(4)
        if coast:
            integral = 0.0
        elif brake is not None:
            total = m * brake * rad - resist * rad
            torques[:] = -max(total, 0.0) * np.array([0.35, 0.35, 0.15, 0.15])
            integral = 0.0
        elif drive is not None:
            torques[:2] = (m * drive + resist) * rad / 2
            integral = 0.0
        else:
            err = target - x[6]
            demand = 1.0 * err + 0.2 * (integral + err * BUS_DT)
            if -MAX_DECEL < demand < MAX_ACCEL:  # anti-windup: the integral rests while the demand is clamped
                integral += err * BUS_DT
            force = resist + m * min(max(demand, -MAX_DECEL), MAX_ACCEL)
            if force >= 0:
                torques[:2] = force * rad / 2
            else:
                torques[:] = force * rad * np.array([0.35, 0.35, 0.15, 0.15])
        traction_control(torques, x[2:6], x[6], rad)
        u[0] = delta
        u[1:] = torques
        for i in range(4):
            offset = params.lf if i < 2 else -params.lr
            mu[i] = road_mu(road, s + offset)
        states[k] = x
        dist[k] = s
        mus[k] = road_mu(road, s)
        for _ in range(substeps):
            step(x, u, mu, p, PLANT_DT, new, aux, dx, 2, False)   # no sensitivities: the bus has none
            s += PLANT_DT * x[6] * math.cos(x[1])
            x[:] = new
        acc[k] = aux[AUX_AX], aux[AUX_AY]
        signals[k] = (t, delta, *torques, *x[2:6], x[0], aux[AUX_AX], aux[AUX_AY],
                      0.5 * (x[4] + x[5]) * rad)
    if noise:
        cols = {name: i for i, name in enumerate(SIGNALS)}
        signals[:, cols["steering"]] += rng.normal(0, NOISE["steering"], n)
        for i in range(1, 5):
            tq = signals[:, cols[f"torque_{i}"]]
            signals[:, cols[f"torque_{i}"]] = tq + rng.normal(0, 1, n) * (0.02 * np.abs(tq) + 5.0)
            signals[:, cols[f"omega_{i}"]] += rng.normal(0, NOISE["omega"], n)
        for name in ("yaw_rate", "ax", "ay", "speed"):
            signals[:, cols[name]] += rng.normal(0, NOISE[name], n)
    return Drive(signals, dist, states[:, 6], mus, states, acc)

"""A vehicle model that roadbn did not write, for the friction observer's tests.

CommonRoad's multi-body model (M. Althoff and G. Wuersching, "CommonRoad:
Vehicle Models", TU Munich, 2020; ``pip install commonroad-vehicle-models``):
29 states (sprung mass with roll and pitch, unsprung masses on compliant
joints, vertical tire springs, four wheels), its own Pacejka magic-formula
tire (MF 5.2 coefficients, combined slip, camber) and the parameter set of a
BMW 320i (vehicle 2). The peak friction coefficients of its tire, ``p_dx1`` and
``p_dy1``, are set to the road's mu_max.

A simple driver steers (through the model's steering-rate input, within its
0.4 rad/s limit) and sets the longitudinal acceleration demand, which the
model turns into wheel torques (brakes 66 % front, the engine on the rear
axle). Every 10 ms the states become roadbn's bus signals, with the units and
ISO 8855 signs of ``sensors.vehicle`` and the noise of roadbn's simulator:
steering at the wheels, the four wheel torques the model applies, the wheel
speeds (the model's wheels named "left" are on the right in ISO 8855 axes, and
are given as such), the yaw rate, and the accelerations of the sprung mass, either level
(roll and pitch compensated) or as a body-fixed sensor reads them (with the
components of gravity that roll and pitch tilt into its axes).
"""
from __future__ import annotations

import copy
import math
from dataclasses import dataclass

import numpy as np
from scipy.integrate import solve_ivp
from vehiclemodels.init_mb import init_mb
from vehiclemodels.parameters_vehicle2 import parameters_vehicle2
from vehiclemodels.utils.acceleration_constraints import acceleration_constraints
from vehiclemodels.vehicle_dynamics_mb import vehicle_dynamics_mb

from sensors.vehicle import VehicleParams

G = 9.81
BUS_DT = 0.01
_BASE = parameters_vehicle2()


def bmw_320i(mu: float):
    """CommonRoad's BMW 320i with both peak friction coefficients of its tire set to ``mu``."""
    p = copy.deepcopy(_BASE)
    p.tire.p_dx1 = mu
    p.tire.p_dy1 = mu
    return p


def roadbn_params(tire: bool = True) -> VehicleParams:
    """The BMW 320i as ``VehicleParams``: its body (mass, axle distances, tracks, height of the centre
    of gravity, yaw and wheel inertia, rolling radius; the model has no drag or rolling resistance)
    and what a user measures on a car with a few test manoeuvres, here on the model: the front
    axle's share of the lateral load transfer in steady cornering (0.58), the body's pitch from the
    front load after a brake step (first peak 0.28 s after the onset, 49 % overshoot: 1.8 Hz,
    damping 0.22) and its roll from the lateral load transfer after a steering step (a least-squares
    fit of the oscillator: 3.3 Hz, damping 0.35), and the body's roll and pitch per unit acceleration
    from what they add to a body-fixed accelerometer in steady cornering and braking (0.0157 and
    0.0055 rad per m/s^2); with ``tire`` also its tire's slip and cornering stiffness and curve
    factors (else roadbn's defaults)."""
    p, t = _BASE, _BASE.tire
    body = dict(mass=p.m, lf=p.a, lr=p.b, track_front=p.T_f, track_rear=p.T_r, cg_height=p.h_cg,
                yaw_inertia=p.I_z, wheel_radius=p.R_w, wheel_inertia=p.I_y_w, drag_area=0.0,
                rolling_resistance=0.0, roll_share_front=0.58, pitch_frequency=1.8, pitch_damping=0.22,
                roll_frequency=3.3, roll_damping=0.35, roll_gradient=0.0157, pitch_gradient=0.0055)
    if tire:
        body.update(slip_stiffness=t.p_kx1, cornering_stiffness=abs(t.p_ky1), cornering_stiffness_rear=abs(t.p_ky1),
                    shape_x=t.p_cx1, curvature_x=t.p_ex1,
                    shape_y=t.p_cy1, curvature_y=t.p_ey1)
    return VehicleParams(**body)


@dataclass
class Bus:
    """Bus samples at 100 Hz (columns as ``FrictionObserver.step`` takes them) and the truth."""

    t: np.ndarray
    steering: np.ndarray
    torques: np.ndarray      # (n, 4) fl, fr, rl, rr
    omegas: np.ndarray       # (n, 4)
    yaw_rate: np.ndarray
    ax: np.ndarray
    ay: np.ndarray
    speed: np.ndarray        # true speed over ground
    mu: float

    def samples(self):
        for i in range(len(self.t)):
            yield (self.steering[i], self.torques[i], self.omegas[i], self.yaw_rate[i], self.ax[i], self.ay[i])


def drive(kind: str, amount: float, mu: float, speed: float = 20.0, duration: float = 6.0, start: float = 1.0,
          frequency: float = 0.5, seed: int = 0, body_accelerometer: bool = False, noise: bool = True,
          ramp: float = 0.0) -> Bus:
    """One manoeuvre from ``start``: ``step_steer`` (``amount`` rad at the wheels), ``sine_steer``
    (``amount`` rad at ``frequency`` Hz), ``brake`` (``amount`` m/s^2 of deceleration demand, reached
    linearly over ``ramp`` seconds), ``constant`` (hold the speed) or ``ordinary`` (ordinary driving,
    far from the limit: steering ``amount`` rad at ``frequency`` Hz while every 8 s the driver speeds
    up at 1 m/s^2 for 2 s and brakes at 1.5 m/s^2 for 2 s). Outside braking the driver holds
    ``speed``."""
    p = bmw_320i(mu)
    x = np.array(init_mb([0.0, 0.0, 0.0, speed, 0.0, 0.0, 0.0], p), dtype=float)
    n = int(round(duration / BUS_DT))
    out = {k: np.empty(n) for k in ("steering", "yaw_rate", "ax", "ay", "speed")}
    torques, omegas = np.empty((n, 4)), np.empty((n, 4))
    for k in range(n):
        t = k * BUS_DT
        active = t >= start
        target = 0.0
        if kind == "step_steer" and active:
            target = amount
        elif kind in ("sine_steer", "ordinary") and active:
            target = amount * math.sin(2 * math.pi * frequency * (t - start))
        steer_rate = float(np.clip((target - x[2]) / BUS_DT, -0.4, 0.4))
        phase = (t - start) % 8.0
        if kind == "brake" and active:
            accel = -amount * (min(1.0, (t - start) / ramp) if ramp > 0 else 1.0)
        elif kind == "ordinary" and active and phase < 2.0:
            accel = 1.0
        elif kind == "ordinary" and active and 4.0 <= phase < 6.0:
            accel = -1.5
        else:
            accel = 1.0 * (speed - x[3])
        u = [steer_rate, accel]
        f = vehicle_dynamics_mb(list(x), u, p)
        a_eff = acceleration_constraints(x[3], accel, p.longitudinal)
        brake = p.m * p.R_w * min(a_eff, 0.0)
        engine = p.m * p.R_w * max(a_eff, 0.0)
        front = 0.5 * (p.T_sb * brake + p.T_se * engine)
        rear = 0.5 * ((1 - p.T_sb) * brake + (1 - p.T_se) * engine)
        ax = f[3] - x[5] * x[10]          # sum of the tire forces along x / m
        ay = f[10] + x[5] * x[3]          # the sprung mass's lateral acceleration, level
        if body_accelerometer:
            # gravity tilted into the axes: the model's pitch x[8] is negative nose down and its roll
            # x[6] negative when the body leans to the right (ISO 8855 has both the other way round)
            ax, ay = ax * math.cos(x[8]) + G * math.sin(x[8]), ay * math.cos(x[6]) - G * math.sin(x[6])
        out["steering"][k], out["yaw_rate"][k], out["ax"][k], out["ay"][k] = x[2], x[5], ax, ay
        out["speed"][k] = math.hypot(x[3], x[10])
        torques[k] = (front, front, rear, rear)
        # the model's "left" wheels sit at y = -T/2 (its yaw moment and wheel speeds say so): in ISO 8855,
        # with y to the left, they are the right-hand ones
        omegas[k] = x[24], x[23], x[26], x[25]
        sol = solve_ivp(lambda _, y: vehicle_dynamics_mb(list(y), u, p), (0.0, BUS_DT), x, method="LSODA",
                        rtol=1e-7, atol=1e-9)
        x = sol.y[:, -1]
    if noise:
        rng = np.random.default_rng(seed)
        out["steering"] += rng.normal(0, 0.001, n)
        torques = torques + rng.normal(0, 1, (n, 4)) * (0.02 * np.abs(torques) + 5.0)
        omegas = omegas + rng.normal(0, 0.03, (n, 4))
        out["yaw_rate"] += rng.normal(0, 0.002, n)
        out["ax"] += rng.normal(0, 0.05, n)
        out["ay"] += rng.normal(0, 0.05, n)
    return Bus(np.arange(n) * BUS_DT, out["steering"], torques, omegas, out["yaw_rate"], out["ax"], out["ay"],
               out["speed"], mu)

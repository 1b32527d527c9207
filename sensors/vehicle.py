"""The two-track vehicle model with Pacejka magic-formula tires (combined slip).

State x = (yaw rate r [rad/s], side-slip angle beta [rad], wheel speeds
omega_1..4 [rad/s], speed v [m/s] of the centre of gravity); wheels 1 front
left, 2 front right, 3 rear left, 4 rear right. Inputs u = (steering angle
delta at the front wheels [rad], wheel torques T_1..4 [N m], drive > 0, brake
< 0). Signs follow ISO 8855: x forward, y left, z up; yaw rate and steering
positive to the left; a_y positive to the left.

Tires: with the normalised slips s_x = c_x kappa and s_y = c_y tan(alpha) (c_x,
c_y: slip and cornering stiffness per unit load) and s = |(s_x, s_y)|, the
resultant force is F = mu F_z g(s / mu), g(y) = sin(C atan(B y - E (B y -
atan(B y)))) with B = 1 / C, directed along (s_x, s_y). So the slope at zero
slip is the stiffness (c_x F_z, c_y F_z) and the peak is mu F_z, whatever mu.
The sensitivity of paper eq. 2 is dF/dmu / F_z = (g(y) - y g'(y)) (s_x, s_y) / s.
The longitudinal and the lateral direction each have their own g (shape and
curvature factors). The lateral load transfer m a_y h / track is shared
between the axles by ``roll_share_front`` (the roll stiffness distribution);
the loads follow the accelerations as the body pitches and rolls on its
suspension: each transfer a damped oscillator of the body's pitch or roll
frequency driven by a_x or a_y (aux ``AUX_LX``, ``AUX_LY``).

Integration: the wheel speeds are stiff (a wheel's slip settles within
milliseconds), so every step is semi-implicit in each wheel's own slip
stiffness and explicit in the rest.
"""
from __future__ import annotations

import math
from dataclasses import astuple, dataclass, field, fields
from typing import Any

import numpy as np

from dbn._numba import jit

G = 9.81
N_STATE = 7
N_INPUT = 5
#: aux outputs of ``dynamics``: a_x, a_y, then S_mu_x (4), S_mu_y (4), F_z (4), F_x wheel (4), F_y wheel (4),
#: the body's load accelerations that the wheel loads follow, with their rates (pitch and roll), and each
#: wheel's speed along its own axis (4)
AUX_AX, AUX_AY, AUX_SX, AUX_SY, AUX_FZ, AUX_FX, AUX_FY, AUX_LX, AUX_LY, AUX_LXD, AUX_LYD, AUX_UL = (
    0, 1, 2, 6, 10, 14, 18, 22, 23, 24, 25, 26)
N_AUX = 30


def param(default: float, unit: str, doc: str, lo: float, hi: float) -> Any:
    """A dataclass field with its unit, meaning and plausible range (closed), as the configuration shows them."""
    return field(default=default, metadata={"unit": unit, "doc": doc, "range": (lo, hi)})


def check_fields(obj: object, name: str) -> None:
    """``ValueError`` naming the first field of dataclass ``obj`` that is not a number in its range."""
    for f in fields(obj):
        if "range" not in f.metadata:
            continue
        lo, hi = f.metadata["range"]
        value = getattr(obj, f.name)
        values = value if isinstance(value, tuple) else (value,)
        for v in values:
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or not lo <= v <= hi:
                unit = f.metadata.get("unit", "")
                raise ValueError(f"{name}.{f.name} = {value!r} must be a number within {lo:g}..{hi:g} {unit}".rstrip())


@dataclass(frozen=True)
class VehicleParams:
    """A compact car of the Golf class (the paper's test vehicle is a VW Golf GTE).

    Mass, wheelbase, tracks and tire size are the Golf GTE's published figures
    (VW technical data, 2015: 1,615 kg unladen with driver, wheelbase 2.63 m,
    track 1.54 / 1.51 m, 225/45 R17). The centre of gravity (60 % of the load
    on the front axle, 0.55 m high) and the yaw inertia (m * 0.98 * l_f * l_r)
    are typical of front-engined hatchbacks; the drag area is c_d 0.30 times
    2.2 m^2; the tire numbers are typical of a summer tire (slip stiffness 18
    and cornering stiffness 12 per unit load, shape factor 1.6). Every field
    states its unit, meaning and plausible range; a value outside the range
    raises ``ValueError``.
    """

    mass: float = param(1615.0, "kg", "vehicle mass with driver", 100.0, 1e5)
    lf: float = param(1.052, "m", "centre of gravity to the front axle", 0.1, 10.0)
    lr: float = param(1.578, "m", "centre of gravity to the rear axle", 0.1, 10.0)
    track_front: float = param(1.54, "m", "front track width", 0.5, 5.0)
    track_rear: float = param(1.51, "m", "rear track width", 0.5, 5.0)
    cg_height: float = param(0.55, "m", "height of the centre of gravity", 0.05, 5.0)
    yaw_inertia: float = param(2627.0, "kg m^2", "moment of inertia about the vertical axis", 10.0, 1e6)
    wheel_radius: float = param(0.316, "m", "effective rolling radius of the tires", 0.1, 2.0)
    wheel_inertia: float = param(1.2, "kg m^2", "inertia of one wheel with tire and brake disc", 0.05, 100.0)
    drag_area: float = param(0.66, "m^2", "drag coefficient times frontal area, c_d A", 0.0, 20.0)
    air_density: float = param(1.2, "kg/m^3", "density of the air", 0.5, 2.0)
    rolling_resistance: float = param(0.012, "", "rolling resistance coefficient", 0.0, 0.1)
    slip_stiffness: float = param(18.0, "1", "longitudinal slip stiffness c_x, per unit slip and unit load", 1.0, 100.0)
    cornering_stiffness: float = param(12.0, "1/rad", "cornering stiffness c_y of the front tires, per radian and unit "
                                       "load (of the axle as a whole: with its camber, compliance and roll steer)",
                                       1.0, 100.0)
    cornering_stiffness_rear: float = param(12.0, "1/rad", "the same of the rear tires; front and rear per unit load "
                                            "alike make the car neutral in steering, a lower front one understeer",
                                            1.0, 100.0)
    shape_x: float = param(1.6, "", "shape factor C of the longitudinal magic-formula curve", 1.0, 2.0)
    curvature_x: float = param(0.0, "", "curvature factor E of the longitudinal curve", -10.0, 1.0)
    shape_y: float = param(1.6, "", "shape factor C of the lateral magic-formula curve", 1.0, 2.0)
    curvature_y: float = param(0.0, "", "curvature factor E of the lateral curve", -10.0, 1.0)
    roll_share_front: float = param(0.6, "", "the front axle's share of the lateral load transfer (roll stiffness distribution)", 0.0, 1.0)
    steering_ratio: float = param(14.0, "", "steering-wheel angle per angle at the front wheels (a bus steering_wheel signal is divided by it)", 1.0, 50.0)
    roll_gradient: float = param(0.0065, "rad per m/s^2", "body roll per unit lateral acceleration (0.064 rad per g)", 0.0, 0.05)
    pitch_gradient: float = param(0.0045, "rad per m/s^2", "body pitch per unit longitudinal acceleration (0.044 rad per g)", 0.0, 0.05)
    pitch_frequency: float = param(1.5, "Hz", "natural frequency of the body's pitch on its suspension: the "
                                   "longitudinal load transfer follows a_x as this oscillator (0: at once)", 0.0, 10.0)
    pitch_damping: float = param(0.3, "", "damping ratio of the body's pitch", 0.05, 2.0)
    roll_frequency: float = param(1.5, "Hz", "natural frequency of the body's roll: the lateral load transfer follows "
                                  "a_y as this oscillator (0: at once)", 0.0, 10.0)
    roll_damping: float = param(0.3, "", "damping ratio of the body's roll", 0.05, 2.0)
    v_min: float = param(1.0, "m/s", "floor of the speeds that the slips divide by", 0.1, 10.0)

    def __post_init__(self):
        check_fields(self, "vehicle")

    def array(self) -> np.ndarray:
        return np.array(astuple(self), dtype=np.float64)


# indices into VehicleParams.array()
(P_M, P_LF, P_LR, P_BF, P_BR, P_H, P_IZ, P_R, P_J, P_CDA, P_RHO, P_FR, P_CX, P_CY, P_CYR, P_CXS, P_EX, P_CYS,
 P_EY, P_ROLL_F, P_STEER, P_ROLL, P_PITCH, P_PF, P_PD, P_RF, P_RD, P_VMIN) = range(28)


@jit(fast=True)
def magic(y, c, e, deriv=True):
    """g(y) and g'(y) of the normalised magic formula (slope 1 at 0, peak 1); without ``deriv`` g'(y) is 0
    (not computed)."""
    b = 1.0 / c
    by = b * y
    if e == 0.0:
        phi = by
        dphi = b
    else:
        phi = by - e * (by - math.atan(by))
        dphi = b - e * (b - b / (1.0 + by * by))
    arg = c * math.atan(phi)
    if not deriv:
        return math.sin(arg), 0.0
    return math.sin(arg), math.cos(arg) * c / (1.0 + phi * phi) * dphi


@jit(fast=True)
def tire(sx, sy, mu, cx, ex, cy, ey, sens=True):
    """Normalised forces (F_x, F_y) / F_z and sensitivities d/dmu of them (0 without ``sens``).

    The longitudinal and the lateral curve each have their own shape and
    curvature factors (``cx``, ``ex`` and ``cy``, ``ey``), both at the
    combined normalised slip.
    """
    s = math.sqrt(sx * sx + sy * sy)
    if s < 1e-12:
        return sx, sy, 0.0, 0.0
    y = s / mu
    gx, dgx = magic(y, cx, ex, sens)
    if cy == cx and ey == ex:
        gy, dgy = gx, dgx
    else:
        gy, dgy = magic(y, cy, ey, sens)
    if not sens:
        return mu * gx * sx / s, mu * gy * sy / s, 0.0, 0.0
    return mu * gx * sx / s, mu * gy * sy / s, (gx - y * dgx) * sx / s, (gy - y * dgy) * sy / s


@jit(fast=True)
def dynamics(x, u, mu, p, dx, aux, sweeps=2, sens=True):
    """dx/dt of the state and the aux outputs, for friction ``mu`` (one value per wheel).

    The wheel loads follow from the accelerations, which follow from the
    loads: ``sweeps`` rounds of that, the first from the accelerations
    already in ``aux`` (from the previous step, when stepping along).
    Without ``sens`` the sensitivities S_mu in ``aux`` are 0 (not computed).
    """
    r = x[0]
    beta = x[1]
    v = x[6]
    delta = u[0]
    m = p[P_M]
    lf = p[P_LF]
    lr = p[P_LR]
    wb = lf + lr
    rad = p[P_R]
    vmin = p[P_VMIN]
    cb = math.cos(beta)
    sb = math.sin(beta)
    vx = v * cb
    vy = v * sb
    cdf = math.cos(delta)
    sdf = math.sin(delta)
    ax = aux[AUX_AX]
    ay = aux[AUX_AY]
    lag_x = p[P_PF] > 0.0
    lag_y = p[P_RF] > 0.0
    if lag_x and lag_y:  # the loads follow the body's load accelerations, which this call does not change
        sweeps = 1
    for sweep in range(sweeps):  # loads from the accelerations of the previous sweep
        fx_tot = 0.0
        fy_tot = 0.0
        mz = 0.0
        for i in range(4):
            front = i < 2
            xi = lf if front else -lr
            yi = (p[P_BF] if front else p[P_BR]) * (0.5 if i % 2 == 0 else -0.5)
            static = m * G * (lr if front else lf) / wb * 0.5
            lx = aux[AUX_LX] if lag_x else ax
            ly = aux[AUX_LY] if lag_y else ay
            long_shift = -m * lx * p[P_H] / wb * 0.5 if front else m * lx * p[P_H] / wb * 0.5
            axle_share = p[P_ROLL_F] if front else 1.0 - p[P_ROLL_F]
            lat_shift = m * ly * p[P_H] / (p[P_BF] if front else p[P_BR]) * axle_share
            fz = static + long_shift + (-lat_shift if i % 2 == 0 else lat_shift)
            fz = max(fz, 50.0)
            cd = cdf if front else 1.0
            sd = sdf if front else 0.0
            ui = vx - r * yi
            wi = vy + r * xi
            ul = ui * cd + wi * sd
            wl = -ui * sd + wi * cd
            den = max(abs(ul), vmin)
            kappa = (x[2 + i] * rad - ul) / den
            kappa = min(max(kappa, -1.0), 1.0)
            tan_a = -wl / den
            fxn, fyn, sxn, syn = tire(p[P_CX] * kappa, (p[P_CY] if front else p[P_CYR]) * tan_a, mu[i], p[P_CXS],
                                      p[P_EX], p[P_CYS], p[P_EY], sens and sweep == sweeps - 1)
            fxw = fxn * fz
            fyw = fyn * fz
            fxb = fxw * cd - fyw * sd
            fyb = fxw * sd + fyw * cd
            fx_tot += fxb
            fy_tot += fyb
            mz += xi * fyb - yi * fxb
            if sweep == sweeps - 1:
                aux[AUX_SX + i] = sxn
                aux[AUX_SY + i] = syn
                aux[AUX_FZ + i] = fz
                aux[AUX_FX + i] = fxw
                aux[AUX_FY + i] = fyw
                aux[AUX_UL + i] = ul
                spin = x[2 + i] / 0.5   # tanh is +-1.0 exactly beyond 19.1
                roll = p[P_FR] * fz * rad * (math.tanh(spin) if abs(spin) < 19.1 else math.copysign(1.0, spin))
                dx[2 + i] = (u[1 + i] - rad * fxw - roll) / p[P_J]
        fx_tot -= 0.5 * p[P_RHO] * p[P_CDA] * vx * abs(vx)
        ax = fx_tot / m
        ay = fy_tot / m
    aux[AUX_AX] = ax
    aux[AUX_AY] = ay
    vd = max(v, vmin)
    dx[6] = ax * cb + ay * sb
    dx[1] = (-ax * sb + ay * cb) / vd - r
    dx[0] = mz / p[P_IZ]


@jit(fast=True)
def _oscillator(aux, i, a, f, z, dt):
    if f <= 0.0:
        aux[AUX_LX + i] = a
        aux[AUX_LXD + i] = 0.0
        return
    w = 2.0 * math.pi * f
    rate = aux[AUX_LXD + i] + dt * (w * w * (a - aux[AUX_LX + i]) - 2.0 * z * w * aux[AUX_LXD + i])
    aux[AUX_LXD + i] = rate
    aux[AUX_LX + i] += dt * rate


@jit(fast=True)
def body_loads(aux, ax, ay, p, dt, steps=1):
    """Move the body's load accelerations (``aux[AUX_LX]``, ``aux[AUX_LY]`` and their rates) on by ``dt``
    toward the accelerations ``ax``, ``ay``, in ``steps`` equal steps: each a damped oscillator of the
    body's pitch or roll frequency, stepped semi-implicitly; a frequency of 0 follows at once."""
    h = dt / steps
    for _ in range(steps):
        _oscillator(aux, 0, ax, p[P_PF], p[P_PD], h)
        _oscillator(aux, 1, ay, p[P_RF], p[P_RD], h)


@jit(fast=True)
def step(x, u, mu, p, dt, out, aux, dx, sweeps=2, sens=True):
    """One semi-implicit Euler step of ``dt``: ``out`` gets the new state, ``aux`` the outputs at x (the
    sensitivities only with ``sens``) and the lagged accelerations moved on by ``dt``."""
    dynamics(x, u, mu, p, dx, aux, sweeps, sens)
    body_loads(aux, aux[AUX_AX], aux[AUX_AY], p, dt)
    rad = p[P_R]
    for i in range(4):
        # each wheel implicitly in its own slip stiffness (linear tire, the stiffest case)
        stiff = rad * rad * p[P_CX] * aux[AUX_FZ + i] / (p[P_J] * max(abs(aux[AUX_UL + i]), p[P_VMIN]))
        out[2 + i] = max(x[2 + i] + dt * dx[2 + i] / (1.0 + dt * stiff), 0.0)
    out[0] = x[0] + dt * dx[0]
    out[1] = x[1] + dt * dx[1]
    out[6] = max(x[6] + dt * dx[6], 0.0)

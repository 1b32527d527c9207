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

Integration: the wheel speeds are stiff (a wheel's slip settles within
milliseconds), so every step is semi-implicit in each wheel's own slip
stiffness and explicit in the rest.
"""
from __future__ import annotations

import math
from dataclasses import astuple, dataclass

import numpy as np

from dbn._numba import jit

G = 9.81
N_STATE = 7
N_INPUT = 5
#: aux outputs of ``dynamics``: a_x, a_y, then S_mu_x (4), S_mu_y (4), F_z (4), F_x wheel (4), F_y wheel (4)
AUX_AX, AUX_AY, AUX_SX, AUX_SY, AUX_FZ, AUX_FX, AUX_FY = 0, 1, 2, 6, 10, 14, 18
N_AUX = 22


@dataclass(frozen=True)
class VehicleParams:
    """A compact car of the Golf class (the paper's test vehicle is a VW Golf GTE).

    Mass, wheelbase, tracks and tire size are the Golf GTE's published figures
    (VW technical data, 2015: 1,615 kg unladen with driver, wheelbase 2.63 m,
    track 1.54 / 1.51 m, 225/45 R17). The centre of gravity (60 % of the load
    on the front axle, 0.55 m high) and the yaw inertia (m * 0.98 * l_f * l_r)
    are typical of front-engined hatchbacks; the drag area is c_d 0.30 times
    2.2 m^2; the tire numbers are typical of a summer tire (slip stiffness 18
    and cornering stiffness 12 per unit load, shape factor 1.6).
    """

    mass: float = 1615.0              # kg
    lf: float = 1.052                 # m, centre of gravity to front axle
    lr: float = 1.578                 # m, to rear axle
    track_front: float = 1.54         # m
    track_rear: float = 1.51          # m
    cg_height: float = 0.55           # m
    yaw_inertia: float = 2627.0       # kg m^2
    wheel_radius: float = 0.316       # m
    wheel_inertia: float = 1.2        # kg m^2, wheel, tire and brake disc
    drag_area: float = 0.66           # m^2, c_d * A
    air_density: float = 1.2          # kg/m^3
    rolling_resistance: float = 0.012
    slip_stiffness: float = 18.0      # c_x, per unit slip and unit load
    cornering_stiffness: float = 12.0  # c_y, per radian and unit load
    shape: float = 1.6                # C of the magic formula
    curvature: float = 0.0            # E of the magic formula
    v_min: float = 1.0                # m/s, floor of the speeds that slips divide by

    def array(self) -> np.ndarray:
        return np.array(astuple(self), dtype=np.float64)


# indices into VehicleParams.array()
(P_M, P_LF, P_LR, P_BF, P_BR, P_H, P_IZ, P_R, P_J, P_CDA, P_RHO, P_FR, P_CX, P_CY, P_C, P_E,
 P_VMIN) = range(17)


@jit
def magic(y, c, e):
    """g(y) and g'(y) of the normalised magic formula (slope 1 at 0, peak 1)."""
    b = 1.0 / c
    by = b * y
    if e == 0.0:
        phi = by
        dphi = b
    else:
        phi = by - e * (by - math.atan(by))
        dphi = b - e * (b - b / (1.0 + by * by))
    arg = c * math.atan(phi)
    return math.sin(arg), math.cos(arg) * c / (1.0 + phi * phi) * dphi


@jit
def tire(sx, sy, mu, c, e):
    """Normalised forces (F_x, F_y) / F_z and sensitivities d/dmu of them."""
    s = math.sqrt(sx * sx + sy * sy)
    if s < 1e-12:
        return sx, sy, 0.0, 0.0
    y = s / mu
    g, dg = magic(y, c, e)
    f = mu * g
    sens = g - y * dg
    return f * sx / s, f * sy / s, sens * sx / s, sens * sy / s


@jit
def dynamics(x, u, mu, p, dx, aux, sweeps=2):
    """dx/dt of the state and the aux outputs, for friction ``mu`` (one value per wheel).

    The wheel loads follow from the accelerations, which follow from the
    loads: ``sweeps`` rounds of that, the first from the accelerations
    already in ``aux`` (from the previous step, when stepping along).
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
    for sweep in range(sweeps):  # loads from the accelerations of the previous sweep
        fx_tot = 0.0
        fy_tot = 0.0
        mz = 0.0
        for i in range(4):
            front = i < 2
            xi = lf if front else -lr
            yi = (p[P_BF] if front else p[P_BR]) * (0.5 if i % 2 == 0 else -0.5)
            static = m * G * (lr if front else lf) / wb * 0.5
            long_shift = -m * ax * p[P_H] / wb * 0.5 if front else m * ax * p[P_H] / wb * 0.5
            axle_share = lr / wb if front else lf / wb
            lat_shift = m * ay * p[P_H] / (p[P_BF] if front else p[P_BR]) * axle_share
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
            fxn, fyn, sxn, syn = tire(p[P_CX] * kappa, p[P_CY] * tan_a, mu[i], p[P_C], p[P_E])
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
                roll = p[P_FR] * fz * rad * math.tanh(x[2 + i] / 0.5)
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


@jit
def step(x, u, mu, p, dt, out, aux, dx, sweeps=2):
    """One semi-implicit Euler step of ``dt``: ``out`` gets the new state, ``aux`` the outputs at x."""
    dynamics(x, u, mu, p, dx, aux, sweeps)
    rad = p[P_R]
    vx = x[6] * math.cos(x[1])
    vy = x[6] * math.sin(x[1])
    cdf = math.cos(u[0])
    sdf = math.sin(u[0])
    for i in range(4):
        # each wheel implicitly in its own slip stiffness (linear tire, the stiffest case)
        front = i < 2
        xi = p[P_LF] if front else -p[P_LR]
        yi = (p[P_BF] if front else p[P_BR]) * (0.5 if i % 2 == 0 else -0.5)
        ui = vx - x[0] * yi
        wi = vy + x[0] * xi
        ul = ui * cdf + wi * sdf if front else ui
        stiff = rad * rad * p[P_CX] * aux[AUX_FZ + i] / (p[P_J] * max(abs(ul), p[P_VMIN]))
        out[2 + i] = max(x[2 + i] + dt * dx[2 + i] / (1.0 + dt * stiff), 0.0)
    out[0] = x[0] + dt * dx[0]
    out[1] = x[1] + dt * dx[1]
    out[6] = max(x[6] + dt * dx[6], 0.0)

"""The model-based friction observer: an unscented Kalman filter on the two-track model.

State (r, beta, omega_1..4, v, mu_max), as in the paper, and the four wheel
torques T_1..4; the steering angle at the wheels is the one input, with each
bus sample's own time step. Measurements: the four torque signals, the four
wheel speeds, the yaw rate, the longitudinal and lateral accelerations (units
and signs in :mod:`sensors.vehicle`) and, where the bus has one, a speed over
ground. The torques are states because their signals are noisy (2 % + 5 N m):
taken as exact inputs, that noise drives the model's wheels where the real
ones do not go, which reads as a stiff tire and so as a higher mu_max. The
speed integrates the measured accelerations (with every wheel braked the
tires do not show it), and the wheel loads follow the accelerations as the
body pitches and rolls. After each step the observer computes the
sensitivities S_mu,x,i and S_mu,y,i of paper eq. 2 at its estimate and emits
(mu_max, standard deviation) only while one of them exceeds ``threshold``
and the estimate's standard deviation is below ``max_std``; otherwise it
emits nothing. A calibrating observer (``calibrate=mu``) holds mu_max and
estimates a factor on the slip stiffness instead.

filterpy's UKF is used through :class:`GuardedUKF`, which propagates every
sigma point in one compiled call and keeps the covariance symmetric positive
definite (filterpy's own UKF can lose it and then fails in a Cholesky); the
observer's step runs its predict and update in one compiled call
(:func:`ukf_step`, equal to GuardedUKF's), falling back to GuardedUKF to
repair a covariance.
"""
from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter, unscented_transform

from dbn._numba import jit

from .settings import BusLimits, ObserverSettings
from .vehicle import (AUX_AX, AUX_AY, AUX_LX, AUX_SX, AUX_SY, G, N_AUX, P_CX, P_PITCH, P_ROLL, VehicleParams,
                      body_loads, dynamics, step)


MU_RANGE = (0.05, 1.5)
#: The range of a calibrating observer's stiffness factor (against the configured slip stiffness).
STIFFNESS_RANGE = (0.3, 3.0)


def nearest_pd(p: np.ndarray, floor: float = 1e-12) -> np.ndarray:
    """The symmetric matrix nearest to ``p`` with eigenvalues >= ``floor`` (relative to its scale)."""
    sym = 0.5 * (p + p.T)
    w, v = np.linalg.eigh(sym)
    scale = max(float(np.max(np.abs(w))), 1e-300)
    return (v * np.maximum(w, floor * scale)) @ v.T


@jit(fast=True)
def _sigma_points(x, p, scale, out):
    """Van der Merwe's 2n+1 points about x with spread sqrt(scale * P) (rows of the upper factor)."""
    n = x.shape[0]
    upper = np.linalg.cholesky(scale * p).T
    out[0] = x
    for k in range(n):
        out[k + 1] = x + upper[k]
        out[n + k + 1] = x - upper[k]


@jit(fast=True)
def _unscented(sigmas, wm, wc, noise, mean, cov):
    """Weighted mean and covariance (plus ``noise``) of sigma points."""
    m, n = sigmas.shape
    for j in range(n):
        acc = 0.0
        for i in range(m):
            acc += wm[i] * sigmas[i, j]
        mean[j] = acc
    for a in range(n):
        for b in range(a, n):
            acc = 0.0
            for i in range(m):
                acc += wc[i] * (sigmas[i, a] - mean[a]) * (sigmas[i, b] - mean[b])
            cov[a, b] = acc + noise[a, b]
            cov[b, a] = cov[a, b]


@jit(fast=True)
def _kalman_update(x, p, sigmas_f, sigmas_h, wm, wc, r, z, s_out, k_out, y_out):
    """The UKF update in place on x and P: S, the cross covariance, K = Pxz S^-1 (by Cholesky), x, P."""
    m, nz = sigmas_h.shape
    n = x.shape[0]
    zp = np.zeros(nz)
    _unscented(sigmas_h, wm, wc, r, zp, s_out)
    pxz = np.zeros((n, nz))
    for i in range(m):
        for a in range(n):
            da = wc[i] * (sigmas_f[i, a] - x[a])
            for b in range(nz):
                pxz[a, b] += da * (sigmas_h[i, b] - zp[b])
    low = np.linalg.cholesky(s_out)
    # K = Pxz S^-1, row by row: S k = Pxz[a] with S = L L^T, by forward and back substitution
    for a in range(n):
        for b in range(nz):
            acc = pxz[a, b]
            for c in range(b):
                acc -= low[b, c] * k_out[a, c]
            k_out[a, b] = acc / low[b, b]
        for b in range(nz - 1, -1, -1):
            acc = k_out[a, b]
            for c in range(b + 1, nz):
                acc -= low[c, b] * k_out[a, c]
            k_out[a, b] = acc / low[b, b]
    for b in range(nz):
        y_out[b] = z[b] - zp[b]
    for a in range(n):
        acc = 0.0
        for b in range(nz):
            acc += k_out[a, b] * y_out[b]
        x[a] += acc
    # P - K S K^T = P - K Pxz^T, kept symmetric
    for a in range(n):
        for c in range(a, n):
            acc = 0.0
            for b in range(nz):
                acc += k_out[a, b] * pxz[c, b]
            v = 0.5 * (p[a, c] + p[c, a]) - acc
            p[a, c] = v
            p[c, a] = v


class CompiledSigmaPoints(MerweScaledSigmaPoints):
    """filterpy's scaled sigma points and weights, the points computed in one compiled call."""

    def sigma_points(self, x: np.ndarray | Sequence[float], P: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=np.float64).ravel()
        if x.shape[0] != self.n:
            raise ValueError(f"expected size(x) {self.n}, but size is {x.shape[0]}")
        out = np.empty((2 * self.n + 1, self.n))
        scale = self.alpha ** 2 * (self.n + self.kappa)  # lambda + n, as filterpy
        _sigma_points(x, np.ascontiguousarray(P, dtype=np.float64), scale, out)
        return out


def compiled_unscented_transform(sigmas: np.ndarray, Wm: np.ndarray, Wc: np.ndarray,
                                 noise_cov: np.ndarray | None = None, mean_fn: Callable[..., np.ndarray] | None = None,
                                 residual_fn: Callable[..., np.ndarray] | None = None
                                 ) -> tuple[np.ndarray, np.ndarray]:
    """filterpy's ``unscented_transform`` for plain means and residuals, compiled."""
    if mean_fn is not None or (residual_fn is not None and residual_fn is not np.subtract):
        return unscented_transform(sigmas, Wm, Wc, noise_cov, mean_fn, residual_fn)
    n = sigmas.shape[1]
    mean = np.empty(n)
    cov = np.empty((n, n))
    noise = np.zeros((n, n)) if noise_cov is None else np.asarray(noise_cov, dtype=np.float64)
    _unscented(np.ascontiguousarray(sigmas, dtype=np.float64), Wm, Wc, noise, mean, cov)
    return mean, cov


class GuardedUKF(UnscentedKalmanFilter):
    """filterpy's UKF with batched sigma-point functions and a covariance kept positive definite.

    ``fx_batch(sigmas, dt, **fx_args)`` and ``hx_batch(sigmas, **hx_args)``
    map every sigma point at once; without them the per-point ``fx``/``hx``
    of filterpy are used. No ``LinAlgError`` escapes: a covariance that is not
    positive definite is replaced by its nearest positive definite matrix, and a
    measurement whose innovation covariance has no Cholesky factor is skipped
    (both counted in ``repairs``).
    """

    def __init__(self, *args, fx_batch=None, hx_batch=None, **kwargs):
        super().__init__(*args, **kwargs)
        self.fx_batch = fx_batch
        self.hx_batch = hx_batch
        self.repairs = 0

    def _guard(self):
        self.P = 0.5 * (self.P + self.P.T)

    def _sigma_points(self):
        """filterpy's sigma points, repairing P first when its Cholesky factor does not exist."""
        try:
            return self.points_fn.sigma_points(self.x, self.P)
        except np.linalg.LinAlgError:
            self.P = nearest_pd(self.P)
            self.repairs += 1
            return self.points_fn.sigma_points(self.x, self.P)

    def compute_process_sigmas(self, dt: float, fx: Callable[..., np.ndarray] | None = None,
                               **fx_args: object) -> None:
        self._guard()
        sigmas = self._sigma_points()
        if self.fx_batch is not None and fx is None:
            self.sigmas_f = self.fx_batch(sigmas, dt, **fx_args)
            return
        fx = fx or self.fx
        for i, s in enumerate(sigmas):
            self.sigmas_f[i] = fx(s, dt, **fx_args)

    def predict(self, dt: float | None = None, UT: Callable[..., tuple[np.ndarray, np.ndarray]] | None = None,
                fx: Callable[..., np.ndarray] | None = None, **fx_args: object) -> None:
        if self.fx_batch is None or UT is not None or fx is not None:
            self._guard()
            try:
                super().predict(dt, UT, fx, **fx_args)
            except np.linalg.LinAlgError:
                self.P = nearest_pd(self.P)
                self.repairs += 1
                super().predict(dt, UT, fx, **fx_args)
            self._guard()
            return
        # filterpy's predict, with the process sigmas computed in one batch
        self.compute_process_sigmas(self._dt if dt is None else dt, **fx_args)
        self.x, self.P = compiled_unscented_transform(self.sigmas_f, self.Wm, self.Wc, self.Q, self.x_mean,
                                                      self.residual_x)  # symmetric by construction
        self.sigmas_f = self._sigma_points()
        self.x_prior = self.x.copy()
        self.P_prior = self.P.copy()

    def update(self, z: np.ndarray | Sequence[float] | None, R: np.ndarray | float | None = None,
               UT: Callable[..., tuple[np.ndarray, np.ndarray]] | None = None,
               hx: Callable[..., np.ndarray] | None = None, **hx_args: object) -> None:
        if self.hx_batch is None or hx is not None or z is None or UT is not None:
            super().update(z, R, UT, hx, **hx_args)
            self._guard()
            return
        # filterpy's update, with the measurement sigmas computed in one batch and the rest compiled
        R = self.R if R is None else (np.eye(self._dim_z) * R if np.isscalar(R) else R)
        self.sigmas_h = np.ascontiguousarray(np.atleast_2d(self.hx_batch(self.sigmas_f, **hx_args)), dtype=float)
        nz = self.sigmas_h.shape[1]
        self.S, self.K, self.y = np.empty((nz, nz)), np.empty((self._dim_x, nz)), np.empty(nz)
        x, P = self.x.astype(np.float64), np.ascontiguousarray(self.P, dtype=np.float64)
        try:
            _kalman_update(x, P, np.ascontiguousarray(self.sigmas_f, dtype=float), self.sigmas_h, self.Wm,
                           self.Wc, np.ascontiguousarray(R, dtype=float), np.asarray(z, dtype=float).ravel(),
                           self.S, self.K, self.y)
        except np.linalg.LinAlgError:  # S not positive definite: keep the prediction, skip this measurement
            self.repairs += 1
            return
        self.x, self.P = x, P
        self.z = np.array(z, copy=True)
        self.x_post = self.x.copy()
        self.P_post = self.P.copy()
        self._log_likelihood = self._likelihood = self._mahalanobis = None


@jit(fast=True)
def _stiffness(p, x, out):
    """``out``: the vehicle parameters ``p`` with the slip stiffness scaled by the state's factor x[12]
    where it has one (a calibrating observer)."""
    if x.shape[0] > 12:
        out[P_CX] = p[P_CX] * min(max(x[12], STIFFNESS_RANGE[0]), STIFFNESS_RANGE[1])


@jit(fast=True)
def propagate(sigmas, u, p, dt, substeps, acc, out, kinematic=False):
    """The process model for every sigma point: ``substeps`` vehicle steps with the point's own mu.

    The load transfer of each substep comes from the accelerations of the one
    before (the first from ``acc``: the filter's latest a_x, a_y, and the
    body's load accelerations and their rates, ``sensors.vehicle.body_loads``),
    one sweep per substep.
    """
    aux = np.zeros(N_AUX)
    dx = np.zeros(7)
    cur = np.zeros(7)
    new = np.zeros(7)
    mu = np.empty(4)
    uk = np.empty(5)
    uk[0] = u[0]
    pk = p.copy()
    h = dt / substeps
    for k in range(sigmas.shape[0]):
        # copies as loops: a slice assignment's shape check (its message) takes numba seconds to compile
        mu[:] = min(max(sigmas[k, 7], MU_RANGE[0]), MU_RANGE[1])
        for i in range(4):
            uk[1 + i] = sigmas[k, 8 + i]
            aux[AUX_LX + i] = acc[2 + i]
        _stiffness(p, sigmas[k], pk)
        aux[AUX_AX] = acc[0]
        aux[AUX_AY] = acc[1]
        for i in range(7):
            cur[i] = sigmas[k, i]
        for _ in range(substeps):
            step(cur, uk, mu, pk, h, new, aux, dx, 1, False)   # the sensitivities are measure()'s
            if kinematic:
                cb, sb = math.cos(cur[1]), math.sin(cur[1])
                new[6] = max(cur[6] + h * (acc[0] * cb + acc[1] * sb), 0.0)
            for i in range(7):
                cur[i] = new[i]
        for i in range(sigmas.shape[1]):
            out[k, i] = cur[i] if i < 7 else sigmas[k, i]


@jit(fast=True)
def measure(sigmas, u, p, out, sens, body=False, load=None):
    """The measurement model for every sigma point: the 4 wheel torques, the 4 wheel speeds, yaw rate,
    a_x, a_y (the order of the bus sample after the steering angle).

    ``sens`` gets, per point, the largest |S_mu| over the four wheels and both directions. ``load``:
    the body's load accelerations and their rates (``sensors.vehicle.body_loads``). With
    ``body`` the accelerations are those of a sensor fixed to the body: the body pitches by
    ``pitch_gradient * a_x`` and rolls by ``roll_gradient * a_y`` (nose down in braking, leaning
    out of a turn), which tilts gravity into the sensor's axes.
    """
    aux = np.zeros(N_AUX)
    dx = np.zeros(7)
    mu = np.empty(4)
    uk = np.empty(5)
    uk[0] = u[0]
    pk = p.copy()
    for k in range(sigmas.shape[0]):
        mu[:] = min(max(sigmas[k, 7], MU_RANGE[0]), MU_RANGE[1])
        for i in range(4):
            uk[1 + i] = sigmas[k, 8 + i]
        _stiffness(p, sigmas[k], pk)
        aux[:] = 0.0
        if load is not None:
            for i in range(4):
                aux[AUX_LX + i] = load[i]
        dynamics(sigmas[k, :7], uk, mu, pk, dx, aux)
        for i in range(4):
            out[k, i] = sigmas[k, 8 + i]
            out[k, 4 + i] = sigmas[k, 2 + i]
        out[k, 8] = sigmas[k, 0]
        ax, ay = aux[AUX_AX], aux[AUX_AY]
        if body:
            pitch, roll = -p[P_PITCH] * ax, p[P_ROLL] * ay   # ISO 8855: pitch nose down, roll right side down
            ax, ay = ax * math.cos(pitch) - G * math.sin(pitch), ay * math.cos(roll) + G * math.sin(roll)
        out[k, 9] = ax
        out[k, 10] = ay
        best = 0.0
        for i in range(4):
            best = max(best, abs(aux[AUX_SX + i]), abs(aux[AUX_SY + i]))
        sens[k] = best


@jit(fast=True)
def _lower_cholesky(a, scale, low) -> bool:
    """``low`` <- the lower Cholesky factor of ``scale * a``; False (and ``low`` unusable) if it has none."""
    n = a.shape[0]
    for j in range(n):
        s = scale * a[j, j]
        for k in range(j):
            s -= low[j, k] * low[j, k]
        if not s > 0.0:
            return False
        d = math.sqrt(s)
        low[j, j] = d
        for i in range(j + 1, n):
            t = scale * a[i, j]
            for k in range(j):
                t -= low[i, k] * low[j, k]
            low[i, j] = t / d
        for i in range(j):
            low[i, j] = 0.0
    return True


@jit(fast=True)
def _points(x, low, out):
    """Van der Merwe's points about x with the columns of ``low`` (as ``_sigma_points``)."""
    n = x.shape[0]
    for j in range(n):
        out[0, j] = x[j]
    for k in range(n):
        for j in range(n):
            out[k + 1, j] = x[j] + low[j, k]
            out[n + k + 1, j] = x[j] - low[j, k]


@jit(fast=True)
def advance_loads(acc, loads, ax, ay, p, dt, steps, fresh):
    """``acc`` for a step to a sample of level accelerations ``ax``, ``ay``: those, then the body's load
    accelerations and their rates (``loads``, ``sensors.vehicle.body_loads``) where the step starts, which
    it moves on by ``dt`` in ``steps``, and where it ends. A ``fresh`` start has the body at rest in the
    loads of its sample."""
    if fresh:
        loads[AUX_LX] = ax
        loads[AUX_LX + 1] = ay
        loads[AUX_LX + 2] = 0.0
        loads[AUX_LX + 3] = 0.0
    acc[0] = ax
    acc[1] = ay
    for i in range(4):
        acc[2 + i] = loads[AUX_LX + i]
    if not fresh:
        body_loads(loads, ax, ay, p, dt, steps)
    for i in range(4):
        acc[6 + i] = loads[AUX_LX + i]


@jit
def finite(x, P) -> bool:
    """Whether every entry of ``x`` and ``P`` is finite."""
    for v in x:
        if not math.isfinite(v):
            return False
    for v in P.flat:
        if not math.isfinite(v):
            return False
    return True


@jit(fast=True)
def torque_std(torque, share, floor):
    """A wheel torque signal's noise: ``share`` of its value plus ``floor`` [N m]."""
    return share * abs(torque) + floor


@jit(fast=True)
def torque_steps(x, P, R, torques, share, floor, jump):
    """The torque measurements' variances into R's first four diagonal entries (``share`` of the value plus
    ``floor``), and a torque that steps: a measured torque further from its state than ``jump`` standard
    deviations (of the state and the measurement together) has stepped within the last bus interval, and
    the torque that acted over the interval is anywhere between the two, so the state moves to their
    middle and its variance grows by the square of half the difference, before the prediction. A random walk alone
    trails a brake step by several samples, and the wheels' deceleration meanwhile reads as a low mu_max
    that the weak information of braking far from the limit can take seconds to undo."""
    for i in range(4):
        std = torque_std(torques[i], share, floor)
        R[i, i] = std * std
        gap = torques[i] - x[8 + i]
        if gap * gap > jump * jump * (std * std + P[8 + i, 8 + i]):
            x[8 + i] += 0.5 * gap
            P[8 + i, 8 + i] += 0.25 * gap * gap


@jit(fast=True)
def ukf_step(x, P, Q, R, z, u, p, dt, substeps, acc, kinematic, body, wm, wc, scale, with_speed, work):
    """One predict and update of the observer's UKF in place on x and P, as ``GuardedUKF.predict`` and
    ``update`` do it with ``propagate`` and ``measure`` (the same sigma points, weights and order of
    operations). Returns 0, or 1 (P, or the predicted P, has no Cholesky factor: nothing was
    changed, or the prediction was; the caller repairs). An innovation covariance without a Cholesky
    factor raises ``LinAlgError`` after the prediction, which then stands (the measurement is skipped).
    ``work`` holds the scratch arrays (sigma points, factors, S, K, y, sensitivities)."""
    sig, sig_f, sig_h, low, S, K, y, sens = work
    n = x.shape[0]
    for a in range(n):
        for b in range(a, n):
            v = 0.5 * (P[a, b] + P[b, a])
            P[a, b] = v
            P[b, a] = v
    if not _lower_cholesky(P, scale, low):
        return 1
    _points(x, low, sig)
    propagate(sig, u, p, dt, substeps, acc, sig_f, kinematic)
    _unscented(sig_f, wm, wc, Q, x, P)
    if not _lower_cholesky(P, scale, low):
        return 1
    _points(x, low, sig_f)
    nz = 12 if with_speed else 11
    measure(sig_f, u, p, sig_h[:, :11], sens, body, acc[6:10])
    if with_speed:
        for k in range(sig_f.shape[0]):
            sig_h[k, 11] = sig_f[k, 6]
    _kalman_update(x, P, sig_f, sig_h[:, :nz], wm, wc, R, z, S[:nz, :nz], K[:, :nz], y[:nz])
    return 0


@dataclass(frozen=True)
class Estimate:
    mu: float
    std: float
    sensitivity: float


#: A calibration's prior on its stiffness factor (1 +- 0.5: a tire twice as stiff, or half, is
#: within 2 standard deviations) and its random walk per 10 ms (slow: a drive's stiffness is one).
CALIBRATION_STD = 0.5
CALIBRATION_WALK = 1e-4


class FrictionObserver:
    """The friction observer, fed one bus sample at a time by :meth:`step`.

    Each sample carries its own time step ``dt`` (by default ``dt`` of the
    constructor, 10 ms): the model runs in substeps of at most
    10 ms / ``settings.substeps`` and the process noise grows with the step.
    A step longer than ``settings.max_dt`` (a gap in the bus) restarts the
    observer from that sample, as does a state that stops being finite
    (counted in ``restarts`` and ``resets``).

    ``calibrate``: None (the friction observer) or a known mu_max, at which
    the observer instead estimates a factor on the configured slip stiffness
    (:func:`stiffness_factor`), for ``streams.calibration.calibrate``.
    """

    def __init__(self, params: VehicleParams | None = None, settings: ObserverSettings | None = None,
                 dt: float = 0.01, limits: BusLimits | None = None, calibrate: float | None = None):
        self.params = params or VehicleParams()
        self.settings = s = settings or ObserverSettings()
        self.limits = limits or BusLimits()
        if not 0.0 < dt <= s.max_dt:
            raise ValueError(f"observer: dt {dt!r} s must be > 0 and at most max_dt = {s.max_dt:g} s")
        self.dt = dt
        self.resets = 0    # how often the filter's state stopped being finite and it started afresh
        self.restarts = 0  # how often a gap in the bus longer than max_dt made it start afresh
        self._p = self.params.array()
        self.calibrate = calibrate
        if calibrate is not None and not MU_RANGE[0] <= calibrate <= MU_RANGE[1]:
            raise ValueError(f"observer: the calibration's mu_max {calibrate!r} must be within {MU_RANGE}")
        n = 12 if calibrate is None else 13
        points = CompiledSigmaPoints(n, alpha=0.5, beta=2.0, kappa=0.0)
        self.ukf = GuardedUKF(dim_x=n, dim_z=11, dt=dt, fx=None, hx=None, points=points,
                              fx_batch=self._fx_batch, hx_batch=self._hx_batch)
        # process noise per 10 ms, scaled by each step's length; a calibration holds mu_max
        walk = [s.q_yaw, s.q_beta] + [s.q_omega] * 4 + [s.q_speed, s.mu_walk if calibrate is None else 0.0]
        self._q10 = np.diag(np.array(walk + [s.q_torque] * 4 + [CALIBRATION_WALK] * (n - 12)) ** 2)
        self._q_dt = None
        # measurement noise in the order of measure(); the torques' part follows their values
        self.ukf.R = np.diag(np.array([0.0] * 4 + [s.r_omega] * 4 + [s.r_yaw, s.r_accel, s.r_accel]) ** 2)
        self.started = None   # None before the first sample, False after a restart
        self._u = np.zeros(1)    # the one input, the steering angle (the torques are states)
        # the latest measured (level) a_x, a_y, and the body's load accelerations and their rates (the load
        # transfer) at the start of the step, where the prediction begins, and at its end, where it is measured
        self._acc = np.zeros(10)
        self._loads = np.zeros(N_AUX)
        #: the predict and update in one compiled call; False: through filterpy's UKF step by step
        self.compiled = True
        self._scale = points.alpha ** 2 * (n + points.kappa)
        m = 2 * n + 1
        self._work = (np.empty((m, n)), np.empty((m, n)), np.empty((m, 12)), np.zeros((n, n)), np.empty((12, 12)),
                      np.empty((n, 12)), np.empty(12), np.empty(m))
        self._r12 = np.zeros((12, 12))
        # a body-fixed sensor reads a_x (1 + g pitch_gradient) and a_y (1 + g roll_gradient), to first order:
        # what the speed and the body's loads follow is the level acceleration
        pr = self.params
        self._tilt = ((1.0 + G * pr.pitch_gradient, 1.0 + G * pr.roll_gradient) if s.body_accelerometer
                      else (1.0, 1.0))
        self._saved = (np.empty(n), np.empty((n, n)))   # x and P before a compiled step, for its repair
        self._one = (np.empty((1, n)), np.empty((1, 11)), np.empty(1))   # the estimate's point, h, S_mu
        self._steps = (1, 1)   # model substeps and body-load steps for the bus step self._q_dt

    def _compiled_step(self, z, r, dt, with_speed) -> bool:
        """The predict and update in one compiled call (``ukf_step``); False where it leaves the repair of
        a covariance to the filterpy path (which then runs the step from the start)."""
        ukf = self.ukf
        x = np.ascontiguousarray(ukf.x, dtype=np.float64)
        P = np.ascontiguousarray(ukf.P, dtype=np.float64)
        saved = self._saved
        np.copyto(saved[0], x)
        np.copyto(saved[1], P)
        try:
            code = ukf_step(x, P, np.ascontiguousarray(ukf.Q), r, z, self._u, self._p, dt, self._steps[0], self._acc,
                            self.settings.speed_from_accelerometer, self.settings.body_accelerometer, ukf.Wm,
                            ukf.Wc, self._scale, with_speed, self._work)
        except np.linalg.LinAlgError:   # S not positive definite: keep the prediction, skip this measurement
            ukf.repairs += 1
            code = 0
        if code != 0:
            ukf.x, ukf.P = saved[0].copy(), saved[1].copy()
            return False
        ukf.x, ukf.P = x, P
        return True

    def _substeps(self, dt: float) -> int:
        """Model steps for a bus step of ``dt``: at most 10 ms / ``settings.substeps`` each."""
        return max(1, math.ceil(dt / 0.01 * self.settings.substeps - 1e-9))

    def _fx_batch(self, sigmas, dt, u):
        out = np.empty_like(sigmas)
        propagate(np.ascontiguousarray(sigmas), u, self._p, dt, self._substeps(dt), self._acc, out,
                  self.settings.speed_from_accelerometer)
        return out

    def _hx_batch(self, sigmas, u, speed=False):
        out = np.empty((sigmas.shape[0], 11))
        sens = np.empty(sigmas.shape[0])
        measure(np.ascontiguousarray(sigmas), u, self._p, out, sens, self.settings.body_accelerometer, self._acc[6:])
        return np.concatenate([out, sigmas[:, 6:7]], axis=1) if speed else out

    def _start(self, omegas, yaw_rate, torques):
        """The state from a sample: speed from the rear wheels, mu_max at its prior (or the calibration's);
        a calibration's restart keeps its stiffness factor and that factor's variance."""
        s = self.settings
        v0 = float(np.mean(omegas[2:])) * self.params.wheel_radius
        mu, mu_std = (s.mu0, s.mu0_std) if self.calibrate is None else (self.calibrate, 1e-3)
        x = np.array([yaw_rate, 0.0, *omegas, v0, mu, *torques])
        var = np.array([0.02, 0.01, 0.1, 0.1, 0.1, 0.1, 0.3, mu_std,
                        *(torque_std(t, s.r_torque_share, s.r_torque_floor) for t in torques)]) ** 2
        if self.calibrate is not None:
            factor, factor_var = (1.0, CALIBRATION_STD ** 2) if self.started is None else \
                (self.ukf.x[12], self.ukf.P[12, 12])
            x, var = np.append(x, factor), np.append(var, factor_var)
        self.ukf.x, self.ukf.P = x, np.diag(var)
        self.started = True

    def step(self, steering: float, torques: Sequence[float] | np.ndarray, omegas: Sequence[float] | np.ndarray,
             yaw_rate: float, ax: float, ay: float, dt: float | None = None) -> Estimate | None:
        """One bus sample (steering [rad at the wheels], 4 torques [N m], 4 wheel speeds [rad/s],
        yaw rate [rad/s], a_x and a_y [m/s^2]) ``dt`` seconds after the previous one; returns an
        estimate or None."""
        return self.step_checked(self.limits.check(steering, torques, omegas, yaw_rate, ax, ay), dt)

    def step_checked(self, values: np.ndarray, dt: float | None = None, speed: float | None = None
                     ) -> Estimate | None:
        """:meth:`step` on a sample already checked by ``limits.check`` (its 12 values); ``speed``, a
        measurement of the speed over ground [m/s] with noise ``settings.r_speed``, where there is one."""
        s = self.settings
        dt = self.dt if dt is None else float(dt)
        if not dt > 0.0:
            raise ValueError(f"observer: the time step {dt!r} s must be > 0")
        if dt > s.max_dt:  # a gap: start afresh from this sample, as from the first
            if self.started:
                self.restarts += 1
                self.started = False
            dt = self.dt
        fresh = not self.started
        if fresh:
            self._start(values[5:9], values[9], values[1:5])
        if self._q_dt != dt:
            self.ukf.Q = self._q10 * (dt / 0.01)
            self._q_dt = dt
            self._steps = (self._substeps(dt), max(1, math.ceil(dt / 0.002 - 1e-9)))
        self._u[0] = values[0]
        # the level accelerations, and the body's loads where the step starts and where it ends, at this sample
        advance_loads(self._acc, self._loads, values[10] / self._tilt[0], values[11] / self._tilt[1], self._p, dt,
                      self._steps[1], fresh)
        r = self.ukf.R
        torque_steps(self.ukf.x, self.ukf.P, r, values[1:5], s.r_torque_share, s.r_torque_floor, s.torque_jump)
        if speed is None:
            z, rz = values[1:], r
        else:
            z, rz = np.append(values[1:], speed), self._r12
            rz[:11, :11] = r
            rz[11, 11] = s.r_speed ** 2
        if not (self.compiled and self._compiled_step(z, rz, dt, speed is not None)):
            self.ukf.predict(dt=dt, u=self._u)
            self.ukf.update(z, R=rz, u=self._u, speed=speed is not None)
        if not finite(self.ukf.x, self.ukf.P):
            # a state that is not finite never recovers: start afresh from the next sample
            self.started = None   # not finite: nothing of it is kept
            self.resets += 1
            return None
        x = self.ukf.x
        x[7] = min(max(x[7], MU_RANGE[0]), MU_RANGE[1])
        if self.calibrate is not None:
            x[12] = min(max(x[12], STIFFNESS_RANGE[0]), STIFFNESS_RANGE[1])
            return None
        point, out, sens = self._one
        point[0] = x
        measure(point, self._u, self._p, out, sens, s.body_accelerometer, self._acc[6:])
        std = math.sqrt(max(self.ukf.P[7, 7], 0.0))
        if x[6] < s.min_speed or sens[0] < s.threshold or std > s.max_std:
            return None
        return Estimate(float(x[7]), std, float(sens[0]))


def stiffness_factor(observer: FrictionObserver) -> tuple[float, float]:
    """A calibrating observer's factor on the configured slip stiffness, and its standard deviation."""
    if observer.calibrate is None:
        raise ValueError("observer: not a calibrating observer (FrictionObserver(calibrate=mu_max))")
    return float(observer.ukf.x[12]), math.sqrt(max(float(observer.ukf.P[12, 12]), 0.0))

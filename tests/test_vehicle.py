"""The two-track model, the simulator and the friction observer."""
import math

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter, MerweScaledSigmaPoints

from sensors.observer import (CompiledSigmaPoints, FrictionObserver, GuardedUKF,
                              compiled_unscented_transform)
from sensors.simulator import SIGNALS, Manoeuvre, simulate
from sensors.vehicle import VehicleParams, tire

COL = {n: i for i, n in enumerate(SIGNALS)}


CURVES = {"default": VehicleParams(), "own curves": VehicleParams(shape_x=1.65, curvature_x=0.3, shape_y=1.3,
                                                               curvature_y=-0.8)}


@pytest.mark.parametrize("curves", CURVES)
@pytest.mark.parametrize("mu", [0.3, 0.6, 1.0])
def test_magic_formula_peak_and_slope(mu, curves):
    p = CURVES[curves]
    c = (p.shape_x, p.curvature_x, p.shape_y, p.curvature_y)
    fz = 4000.0
    kappas = np.linspace(0, 1, 20001)
    fx = np.array([tire(p.slip_stiffness * k, 0.0, mu, *c)[0] for k in kappas]) * fz
    assert fx.max() == pytest.approx(mu * fz, rel=1e-6)
    fy = np.array([tire(0.0, p.cornering_stiffness * math.tan(a), mu, *c)[1] for a in kappas * 0.5]) * fz
    assert fy.max() == pytest.approx(mu * fz, rel=1e-6)
    h = 1e-7
    slope = tire(p.slip_stiffness * h, 0.0, mu, *c)[0] * fz / h
    assert slope == pytest.approx(p.slip_stiffness * fz, rel=1e-6)
    lateral = tire(0.0, p.cornering_stiffness * math.tan(h), mu, *c)[1] * fz / h
    assert lateral == pytest.approx(p.cornering_stiffness * fz, rel=1e-6)


@pytest.mark.parametrize("curves", CURVES)
def test_sensitivity_is_the_derivative_in_mu(curves):
    p = CURVES[curves]
    c = (p.shape_x, p.curvature_x, p.shape_y, p.curvature_y)
    for sx, sy, mu in ((0.3, 0.1, 0.8), (2.0, -1.0, 0.5), (0.05, 0.0, 1.0)):
        _, _, dx, dy = tire(sx, sy, mu, *c)
        h = 1e-6
        up = tire(sx, sy, mu + h, *c)
        down = tire(sx, sy, mu - h, *c)
        assert dx == pytest.approx((up[0] - down[0]) / (2 * h), rel=1e-5, abs=1e-9)
        assert dy == pytest.approx((up[1] - down[1]) / (2 * h), rel=1e-5, abs=1e-9)


def test_vehicle_parameters_out_of_range_are_refused():
    with pytest.raises(ValueError, match=r"vehicle.mass = -5.0 must be a number within 100..100000 kg"):
        VehicleParams(mass=-5.0)
    with pytest.raises(ValueError, match="vehicle.roll_share_front"):
        VehicleParams(roll_share_front=1.2)
    with pytest.raises(ValueError, match="vehicle.lf"):
        VehicleParams(lf=float("nan"))


def test_coasting_loses_speed_only_to_the_resistances():
    p = VehicleParams()
    drive = simulate(20.0, 30.0, [(0, 1.0)], [Manoeuvre("coast", 0.0, 20.0, 0.0)], noise=False)
    # the same resistances on a point mass carrying the wheels' rotational inertia
    m_eff = p.mass + 4 * p.wheel_inertia / p.wheel_radius ** 2
    v = 30.0
    dt = 1e-4
    expected = [v]
    for k in range(1, len(drive.speed)):
        for _ in range(100):
            v -= dt * (0.5 * p.air_density * p.drag_area * v * v + p.rolling_resistance * p.mass * 9.81) / m_eff
        expected.append(v)
    np.testing.assert_allclose(drive.speed, expected, rtol=2e-3)
    assert drive.speed[-1] < 30.0 - 5.0


@pytest.mark.parametrize("points", [MerweScaledSigmaPoints, CompiledSigmaPoints])
def test_guarded_ukf_equals_the_linear_kalman_filter(points):
    """On a linear model the unscented transform is exact: same x and P at every step."""
    rng = np.random.default_rng(7)
    dt = 0.1
    F = np.array([[1, dt, 0, 0], [0, 1, 0, 0], [0, 0, 1, dt], [0, 0, 0, 1.0]])
    H = np.array([[1.0, 0, 0, 0], [0, 0, 1.0, 0]])
    Q = np.diag([1e-3, 1e-2, 1e-3, 1e-2])
    R = np.diag([0.5, 0.3])
    kf = KalmanFilter(dim_x=4, dim_z=2)
    ukf = GuardedUKF(dim_x=4, dim_z=2, dt=dt, fx=lambda x, dt: F @ x, hx=lambda x: H @ x,
                     points=points(4, alpha=0.3, beta=2.0, kappa=0.0),
                     fx_batch=lambda s, dt: s @ F.T, hx_batch=lambda s: s @ H.T)
    for f in (kf, ukf):
        f.x = np.array([0.0, 1.0, 0.0, -0.5])
        f.P = np.eye(4)
        f.Q, f.R = Q, R
    kf.F, kf.H = F, H
    truth = np.array([0.0, 1.0, 0.0, -0.5])
    for _ in range(100):
        truth = F @ truth + rng.normal(0, 0.05, 4)
        z = H @ truth + rng.normal(0, 0.5, 2)
        kf.predict()
        kf.update(z)
        ukf.predict()
        ukf.update(z)
        np.testing.assert_allclose(ukf.x, kf.x.ravel(), rtol=0, atol=1e-9)
        np.testing.assert_allclose(ukf.P, kf.P, rtol=0, atol=1e-9)


def test_compiled_sigma_points_and_transform_equal_filterpy():
    from filterpy.kalman import unscented_transform

    rng = np.random.default_rng(11)
    a = rng.normal(size=(5, 5))
    P = a @ a.T + np.eye(5)
    x = rng.normal(size=5)
    ours, theirs = CompiledSigmaPoints(5, 0.5, 2.0, 0.0), MerweScaledSigmaPoints(5, 0.5, 2.0, 0.0)
    np.testing.assert_allclose(ours.sigma_points(x, P), theirs.sigma_points(x, P), rtol=0, atol=1e-12)
    sig = theirs.sigma_points(x, P) ** 2
    for got, want in zip(compiled_unscented_transform(sig, theirs.Wm, theirs.Wc, np.eye(5)),
                         unscented_transform(sig, theirs.Wm, theirs.Wc, np.eye(5))):
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-11)


@pytest.mark.parametrize("points", [MerweScaledSigmaPoints, CompiledSigmaPoints])
def test_guarded_ukf_repairs_a_broken_covariance(points):
    ukf = GuardedUKF(dim_x=2, dim_z=1, dt=0.1, fx=lambda x, dt: x, hx=lambda x: x[:1],
                     points=points(2, alpha=0.5, beta=2.0, kappa=0.0),
                     fx_batch=lambda s, dt: s, hx_batch=lambda s: s[:, :1])
    ukf.x = np.zeros(2)
    ukf.P = np.array([[1.0, 2.0], [2.0, 1.0]])  # indefinite
    ukf.predict()
    ukf.update(np.array([0.3]))
    assert ukf.repairs >= 1
    np.linalg.cholesky(ukf.P)


def observe(drive, params=None):
    obs = FrictionObserver(params)
    out = []
    for k, s in enumerate(drive.signals):
        e = obs.step(s[COL["steering"]], s[2:6], s[6:10], s[COL["yaw_rate"]], s[COL["ax"]], s[COL["ay"]])
        out.append((k * 0.01, e))
    return out


@pytest.mark.parametrize("mu", [0.3, 0.6, 1.0])
def test_step_steer_estimate_within_0_1_in_2_s(mu):
    start = 3.0
    drive = simulate(6.0, 20.0, [(0, mu)], [Manoeuvre("step_steer", start, 3.0, 0.04)], seed=3)
    estimates = [(t, e) for t, e in observe(drive) if e is not None and start <= t <= start + 2.0]
    assert estimates, "no estimate during the step steer"
    t_last, e_last = estimates[-1]
    assert abs(e_last.mu - mu) < 0.1, (mu, t_last, e_last)


def braking_estimates(mu):
    start = 3.0
    drive = simulate(6.0, 20.0, [(0, mu)], [Manoeuvre("brake", start, 3.0, 0.3 * 9.81)], seed=3)
    return [e for t, e in observe(drive) if e is not None and start <= t <= start + 2.0]


def test_braking_on_a_low_friction_road():
    estimates = braking_estimates(0.3)
    assert estimates and abs(estimates[-1].mu - 0.3) < 0.1


def test_braking_on_a_medium_friction_road():
    """The torque signals' noise is measurement noise of the torque states, not an exact input:
    read as exact, it made braking on mu 0.6 come out 0.1-0.2 high."""
    estimates = braking_estimates(0.6)
    assert estimates and abs(estimates[-1].mu - 0.6) < 0.1


def test_braking_far_from_the_limit_is_withheld():
    """Straight braking at 0.3 g uses only 30 % of mu 1.0: the slip hardly depends on mu there (S_mu about
    0.02), and the estimate never gets confident enough to be emitted."""
    assert braking_estimates(1.0) == []


def test_a_heavy_car_braking_on_high_friction():
    """A car the observer was not tuned on (2,400 kg, a high centre of gravity, large wheels) braking at
    0.4 g on mu_max 1.0: while its torque states trailed the brake step, it emitted 0.38 rising to 0.86,
    11 % of the estimates within 3 std (``torque_jump`` = 100 does that still)."""
    suv = VehicleParams(mass=2400.0, lf=1.35, lr=1.55, cg_height=0.72, yaw_inertia=4800.0, wheel_inertia=1.8,
                        wheel_radius=0.37)
    drive = simulate(7.0, 20.0, [(0, 1.0)], [Manoeuvre("brake", 3.0, 3.0, 4.0)], params=suv, seed=37)
    est = np.array([(e.mu, e.std) for _, e in observe(drive, suv) if e is not None])
    assert len(est) > 100
    assert np.all(np.abs(est[:, 0] - 1.0) < 0.1) and np.all(np.abs(est[:, 0] - 1.0) <= 3 * est[:, 1])


def test_no_confident_estimate_without_information():
    """Where braking says little about mu 1.0, what the observer does emit is not far off."""
    for seed in range(3):
        drive = simulate(6.0, 20.0, [(0, 1.0)], [Manoeuvre("brake", 3.0, 3.0, 0.3 * 9.81)], seed=seed)
        obs = FrictionObserver()
        for k, s in enumerate(drive.signals):
            e = obs.step(s[COL["steering"]], s[2:6], s[6:10], s[COL["yaw_rate"]], s[COL["ax"]], s[COL["ay"]])
            assert e is None or abs(e.mu - 1.0) < 3 * e.std, (seed, k, e)


def test_constant_speed_emits_nothing():
    for mu in (0.3, 1.0):
        drive = simulate(8.0, 25.0, [(0, mu)], [], seed=4)
        assert all(e is None for _, e in observe(drive))


def test_bad_bus_samples():
    obs = FrictionObserver()
    with pytest.raises(ValueError, match=r"bus sample: omegas \[60.0, 60.0, nan, 60.0\] must be finite"):
        obs.step(0.0, [0.0] * 4, [60.0, 60.0, float("nan"), 60.0], 0.0, 0.0, 0.0)
    with pytest.raises(ValueError, match=r"bus sample: torques needs 4 numbers \(fl, fr, rl, rr\)"):
        obs.step(0.0, [0.0] * 3, [60.0] * 4, 0.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="bus sample: torques needs 4 numbers"):  # 5 + 3 is 8, not misassigned
        obs.step(0.0, [0.0] * 5, [60.0] * 3, 0.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="bus sample: torques needs 4 numbers"):
        obs.step(0.0, 0.0, [60.0] * 4, 0.0, 0.0, 0.0)
    with pytest.raises(ValueError, match=r"bus sample: ax 1e\+300 must be finite and within \+-30"):
        obs.step(0.0, [0.0] * 4, [60.0] * 4, 0.0, 1e300, 0.0)
    with pytest.raises(ValueError, match="bus sample: omegas .* within \\+-3000"):
        obs.step(0.0, [0.0] * 4, [60.0, 1e200, 60.0, 60.0], 0.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="bus sample: steering True is not a number"):
        obs.step(True, [0.0] * 4, [60.0] * 4, 0.0, 0.0, 0.0)
    assert not obs.started


def test_observer_whose_state_stops_being_finite_starts_afresh():
    obs = FrictionObserver()
    for _ in range(3):
        obs.step(0.0, [50.0] * 4, [60.0] * 4, 0.0, 0.1, 0.0)
    obs.ukf.P[0, 0] = np.nan  # what an overflow inside the model would leave
    assert obs.step(0.0, [50.0] * 4, [60.0] * 4, 0.0, 0.1, 0.0) is None
    assert obs.resets == 1 and not obs.started
    obs.step(0.0, [50.0] * 4, [60.0] * 4, 0.0, 0.1, 0.0)  # a fresh start from this sample
    assert obs.started and np.all(np.isfinite(obs.ukf.x)) and np.all(np.isfinite(obs.ukf.P))


def test_road_mu_changes_with_distance_under_each_wheel():
    drive = simulate(4.0, 20.0, [(0, 1.0), (40.0, 0.3)], [], noise=False)
    assert drive.mu[0] == 1.0 and drive.mu[-1] == 0.3
    assert np.all(np.diff(drive.distance) > 0)
    with pytest.raises(ValueError, match="unknown manoeuvre"):
        Manoeuvre("drift", 0.0, 1.0, 1.0)


def test_the_compiled_step_is_filterpys_step():
    """The observer's predict and update in one compiled call equal GuardedUKF's filterpy step by step,
    with and without a speed measurement."""
    drive = simulate(6.0, 20.0, [(0, 0.6)], [Manoeuvre("step_steer", 1.0, 2.0, 0.03),
                                              Manoeuvre("brake", 3.5, 2.0, 3.0)], seed=12)
    fast, slow = FrictionObserver(), FrictionObserver()
    slow.compiled = False
    for k, s in enumerate(drive.signals):
        values = fast.limits.check(s[COL["steering"]], s[2:6], s[6:10], s[COL["yaw_rate"]], s[COL["ax"]],
                                   s[COL["ay"]])
        speed = float(drive.speed[k]) if k % 4 == 0 else None
        a, b = fast.step_checked(values, None, speed), slow.step_checked(values, None, speed)
        assert (a is None) == (b is None)
        np.testing.assert_allclose(fast.ukf.x, slow.ukf.x, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(fast.ukf.P, slow.ukf.P, rtol=1e-8, atol=1e-12)

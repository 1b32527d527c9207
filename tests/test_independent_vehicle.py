"""The friction observer on a vehicle model that roadbn did not write (tests/independent_vehicle.py)."""
import math

import numpy as np
import pytest

from independent_vehicle import drive, roadbn_params
from sensors.observer import FrictionObserver, ObserverSettings


def estimates(bus, params=None, settings=None):
    obs = FrictionObserver(params or roadbn_params(), settings)
    out = [(bus.t[i], e.mu, e.std) for i, s in enumerate(bus.samples()) if (e := obs.step(*s)) is not None]
    return np.array(out).reshape(-1, 3)


def test_the_independent_model_behaves_as_a_car():
    turn = drive("step_steer", 0.02, 1.0, duration=4.0, noise=False)
    k = np.searchsorted(turn.t, 3.5)
    assert turn.ay[k] == pytest.approx(turn.speed[k] * turn.yaw_rate[k], rel=0.02)   # steady cornering
    assert np.mean(turn.omegas[k, 2:]) * roadbn_params().wheel_radius == pytest.approx(turn.speed[k], rel=0.01)
    body = drive("step_steer", 0.02, 1.0, duration=4.0, noise=False, body_accelerometer=True)
    assert body.ay[k] > turn.ay[k] * 1.05   # leaning out of the turn tilts gravity into the sensor's y axis
    stop = drive("brake", 3.0, 1.0, duration=3.0, noise=False)
    assert stop.ax[200] == pytest.approx(-3.0, abs=0.3)
    assert drive("brake", 3.0, 1.0, duration=3.0, noise=False, body_accelerometer=True).ax[200] < stop.ax[200] - 0.05


@pytest.mark.parametrize("mu, decel", [(0.3, 2.45), (0.6, 2.94)])
def test_braking_near_the_limit_is_estimated_honestly(mu, decel):
    """Braking that uses 80 % and 50 % of the friction: within 0.1 inside 2 s, the std consistent."""
    est = estimates(drive("brake", decel, mu, duration=4.0, seed=5))
    assert len(est) > 100 and est[0, 0] < 3.0
    late = est[est[:, 0] >= 3.0]
    assert np.all(np.abs(late[:, 1] - mu) < 0.1)
    assert np.mean(np.abs(est[:, 1] - mu) <= 3 * est[:, 2]) >= 0.95


@pytest.mark.xfail(strict=True, reason=(
    "the observer's model does not yet fit this car in cornering: with the tire's own stiffness (21.9 per "
    "unit load) the step steer on mu 1.0 settles near 0.6 with a claimed std of 0.011, because the car's "
    "effective axle cornering stiffness (camber, compliance, roll) differs from the tire's; the "
    "calibration of the stiffness from ordinary driving is still to come"))
def test_step_steer_on_high_friction():
    est = estimates(drive("step_steer", 0.035, 1.0, duration=4.0, seed=5))
    late = est[est[:, 0] >= 3.0]
    assert len(late) and np.all(np.abs(late[:, 1] - 1.0) < 0.1)
    assert np.mean(np.abs(est[:, 1] - 1.0) <= 3 * est[:, 2]) >= 0.95


def test_a_body_fixed_accelerometer_needs_saying_so():
    """The observer told that the accelerations come from a body-fixed sensor predicts what such a
    sensor reads: the gravity component of roll and pitch, by the car's gradients."""
    from sensors.observer import measure

    params = roadbn_params()
    sig = np.zeros((1, 12))
    sig[0, 2:6] = 20.0 / params.wheel_radius
    sig[0, 6] = 20.0
    sig[0, 7] = 1.0
    sig[0, 0] = 0.3          # yaw rate: a left turn
    sig[0, 1] = -0.01
    level, body = np.empty((1, 11)), np.empty((1, 11))
    sens = np.empty(1)
    u = np.array([0.04])
    measure(sig, u, params.array(), level, sens, False)
    measure(sig, u, params.array(), body, sens, True)
    ay = level[0, 10]
    roll = params.roll_gradient * ay
    assert ay > 1.0 and body[0, 10] == pytest.approx(ay * math.cos(roll) + 9.81 * math.sin(roll), rel=1e-12)
    assert ObserverSettings(body_accelerometer=True).body_accelerometer

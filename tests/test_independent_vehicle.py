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


SEEDS = (5, 11)


def problems(est, mu, accurate=True) -> list[str]:
    """What is wrong with estimates of ``mu``: too few; under 95 % within 3 of their claimed std of the
    truth; with ``accurate``, one from 2 s after the manoeuvre's start more than 0.1 off."""
    if len(est) <= 10:
        return [f"only {len(est)} estimates"]
    found = []
    honest = np.mean(np.abs(est[:, 1] - mu) <= 3 * est[:, 2])
    if honest < 0.95:
        found.append(f"{100 * honest:.0f} % within 3 std")
    late = est[est[:, 0] >= 3.0]
    if accurate and not (len(late) and np.all(np.abs(late[:, 1] - mu) < 0.1)):
        found.append(f"late error up to {np.abs(late[:, 1] - mu).max() if len(late) else math.nan:.3f}")
    return found


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("kind, amount, mu", [("step_steer", 0.015, 0.3), ("step_steer", 0.025, 0.6),
                                              ("sine_steer", 0.03, 0.6)])
def test_cornering_is_estimated_honestly(kind, amount, mu, seed):
    assert not problems(estimates(drive(kind, amount, mu, duration=4.0, seed=seed)), mu)


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("mu, decel", [(0.3, 2.45), (0.6, 4.9)])
def test_braking_near_the_limit_is_estimated_honestly(mu, decel, seed):
    """Braking at 0.25 g on mu_max 0.3 and at 0.5 g on 0.6 (80 % of the friction)."""
    assert not problems(estimates(drive("brake", decel, mu, duration=4.0, seed=seed)), mu)


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("kind, amount, mu", [("constant", 0.0, 0.6), ("brake", 2.94, 1.0)])
def test_nothing_is_emitted_without_excitation(kind, amount, mu, seed):
    """At constant speed, and braking at 0.3 g on mu_max 1.0 (30 % of the friction)."""
    assert len(estimates(drive(kind, amount, mu, duration=4.0, seed=seed))) == 0


def test_a_wrong_cornering_stiffness_withholds_the_cornering_estimates():
    """roadbn's default tire (cornering stiffness 12 per unit load against the car's 21.9): no estimate
    rather than a wrong one."""
    assert len(estimates(drive("step_steer", 0.025, 0.6, duration=4.0, seed=5), params=roadbn_params(tire=False))) == 0


@pytest.mark.xfail(strict=True, reason=(
    "on mu_max 1.0 the estimates are honest but low: step steer and sine steer settle at 0.88-0.93, "
    "0.12-0.15 low at worst, within 3 of their claimed std of 0.08-0.1. At half the friction the data "
    "hardly bound mu_max from above: started from 0.4 or 1.0 instead of 0.7 (all +- 0.3) the sine steer "
    "ends at 0.83 or 0.92, twice the spread the claimed std implies"))
def test_cornering_on_high_friction_within_0_1():
    assert not problems(estimates(drive("sine_steer", 0.04, 1.0, duration=4.0, seed=5)), 1.0)


@pytest.mark.parametrize("seed", (11, 29))
def test_braking_at_half_a_g_on_high_friction_is_withheld_or_honest(seed):
    """Braking at 0.5 g on mu_max 1.0, a step of the brake torque. While the torque states trailed the
    step, the wheels' deceleration read as mu_max 0.6-0.75, and the weak information of braking at half
    the friction took seconds to undo it: 83 % and 82 % of these seeds' estimates were within 3 std.
    Now what is emitted is honest (at half the friction that is nothing: the estimate's std stays above
    ``max_std``)."""
    est = estimates(drive("brake", 4.9, 1.0, duration=4.0, seed=seed))
    assert len(est) == 0 or np.mean(np.abs(est[:, 1] - 1.0) <= 3 * est[:, 2]) >= 0.95


def test_the_torque_states_follow_a_brake_step():
    """Within three samples of a brake step of 530 N m the front torque states are within twice their
    noise (15.6 N m) of the applied torque, where a random walk of 10 N m per 10 ms alone trails it for
    tens of milliseconds."""
    bus = drive("brake", 4.9, 1.0, duration=1.2, seed=5, noise=False)
    obs = FrictionObserver(roadbn_params())
    onset = int(np.argmax(np.abs(bus.torques[:, 0]) > 100.0))
    for i, s in enumerate(bus.samples()):
        obs.step(*s)
        if i == onset + 2:
            break
    assert np.abs(obs.ukf.x[8:10] - bus.torques[onset + 2, :2]).max() < 2 * (0.02 * 530 + 5.0)


@pytest.mark.parametrize("kind, amount", [("step_steer", 0.025), ("brake", 4.9)])
def test_a_body_fixed_accelerometer_is_compensated_when_the_observer_is_told(kind, amount):
    """A sensor fixed to the body reads the gravity that roll and pitch tilt into its axes: read as level
    it makes the step steer on mu_max 0.6 0.1 high and braking at 0.5 g over-confident; with
    ``body_accelerometer`` and the car's roll and pitch gradients the estimates are honest again."""
    bus = drive(kind, amount, 0.6, duration=4.0, seed=5, body_accelerometer=True)
    assert problems(estimates(bus), 0.6)
    assert not problems(estimates(bus, settings=ObserverSettings(body_accelerometer=True)), 0.6)


def test_the_body_fixed_measurement_model_adds_the_tilted_gravity():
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


def test_calibration_finds_a_slip_stiffness_half_the_cars_from_ordinary_driving(tmp_path):
    """Configured with half the car's slip stiffness, braking on mu_max 0.3 reads 0.49 and on 0.6 emits
    nothing; ``roadbn calibrate`` on 16 s of ordinary driving finds the stiffness, and with it both are
    honest and within 0.1."""
    import dataclasses

    import pyarrow as pa
    import pyarrow.parquet as pq

    from streams.cli import main
    from streams.config import Config, load_config, to_toml

    calm = drive("ordinary", 0.012, 1.0, duration=16.0, frequency=0.25, seed=7)
    columns = {"t": calm.t, "steering": calm.steering, "yaw_rate": calm.yaw_rate, "ax": calm.ax, "ay": calm.ay}
    for i, w in enumerate(("fl", "fr", "rl", "rr")):
        columns[f"torque_{w}"], columns[f"omega_{w}"] = calm.torques[:, i], calm.omegas[:, i]
    pq.write_table(pa.table(columns), tmp_path / "bus.parquet")
    true = roadbn_params()
    start = dataclasses.replace(true, slip_stiffness=true.slip_stiffness / 2)
    (tmp_path / "start.toml").write_text(to_toml(Config(vehicle=start)))
    low = estimates(drive("brake", 2.45, 0.3, duration=4.0, seed=5), params=start)
    assert abs(np.median(low[:, 1]) - 0.3) > 0.1
    assert len(estimates(drive("brake", 4.9, 0.6, duration=4.0, seed=5), params=start)) == 0
    assert main(["calibrate", "--bus", str(tmp_path / "bus.parquet"), "--config", str(tmp_path / "start.toml"),
                 "-o", str(tmp_path / "car.toml")]) == 0
    car = load_config(tmp_path / "car.toml").vehicle
    assert car.slip_stiffness == pytest.approx(true.slip_stiffness, rel=0.05)
    assert dataclasses.replace(car, slip_stiffness=true.slip_stiffness) == true   # nothing else moved
    for mu, decel in ((0.3, 2.45), (0.6, 4.9)):
        assert not problems(estimates(drive("brake", decel, mu, duration=4.0, seed=5), params=car), mu)

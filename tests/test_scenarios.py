"""Scenarios, roadbn simulate, and the dynamic filter on the simulated test-track drive."""
import numpy as np
import pyarrow.parquet as pq
import pytest

from streams.cli import main
from streams.replay import replay
from streams.scenarios import SCENARIOS, scenario, simulate_scenario


def test_list_names_every_scenario(capsys):
    assert main(["simulate", "--list"]) == 0
    out = capsys.readouterr().out
    for name in ("test-track", "winter", "rain", "dropouts"):
        assert out.count(f"{name}:") == 1
    with pytest.raises(ValueError, match="unknown scenario 'moon'"):
        scenario("moon")
    assert main(["simulate", "--scenario", "moon", "-o", "x.parquet"]) == 2


@pytest.fixture(scope="module")
def test_track(tmp_path_factory):
    folder = tmp_path_factory.mktemp("tt")
    log, truth = folder / "log.parquet", folder / "truth.parquet"
    assert main(["simulate", "--scenario", "test-track", "-o", str(log), "--truth", str(truth),
                 "--seed", "7"]) == 0
    est = folder / "est.parquet"
    replay(log, est, progress=False)
    return pq.read_table(log), pq.read_table(truth), pq.read_table(est)


def test_event_log_and_truth_follow_the_spec(test_track):
    log, truth, _ = test_track
    assert log.column_names == ["drive", "t", "sensor", "value", "scores"]
    assert set(log.column("sensor").to_pylist()) == {"camera", "rcs_left", "rcs_right", "air_temperature",
                                                     "friction_observer", "speed"}
    assert np.all(np.diff(log.column("t").to_numpy()) >= 0)
    assert truth.column_names[:5] == ["drive", "t", "R", "W", "mu_max"]
    assert set(truth.column("W").to_pylist()) == {"dry", "wet"}
    air = np.array([v for s, v in zip(log.column("sensor").to_pylist(), log.column("value").to_pylist())
                    if s == "air_temperature"])
    assert abs(air.mean() - 8.0) < 0.5


def test_the_camera_reads_wet_concrete_as_snow(test_track):
    log, truth, _ = test_track
    cam = [(t, v) for t, s, v in zip(log.column("t").to_pylist(), log.column("sensor").to_pylist(),
                                     log.column("value").to_pylist()) if s == "camera"]
    snow = np.mean([v == 6 for _, v in cam])
    assert 0.1 < snow < 0.4  # the wet-concrete stretch, a fifth of the lap


def test_dynamic_filter_on_the_test_track(test_track):
    _, truth, est = test_track
    k = np.clip(np.round(est.column("t").to_numpy() * 100).astype(int), 0, truth.num_rows - 1)
    w_true = np.array(truth.column("W").to_pylist())[k]
    r_true = np.array(truth.column("R").to_pylist())[k]
    pw = np.stack([est.column(f"p_W_{s}").to_numpy() for s in ("dry", "wet", "snow")], axis=1)
    pr = np.stack([est.column(f"p_R_{s}").to_numpy() for s in ("asphalt", "concrete", "cobblestone")], axis=1)
    acc_w = np.mean(np.array(["dry", "wet", "snow"])[pw.argmax(1)] == w_true)
    acc_r = np.mean(np.array(["asphalt", "concrete", "cobblestone"])[pr.argmax(1)] == r_true)
    mu = truth.column("mu_max").to_numpy()[k]
    covered = np.mean((mu >= est.column("mu_lo90").to_numpy()) & (mu <= est.column("mu_hi90").to_numpy()))
    assert acc_w > 0.95, acc_w   # the paper's static network: 71.25 %
    assert acc_r > 0.93, acc_r   # the paper's camera: 98.34 %, its static network 90.79 %
    assert covered > 0.9, covered


def test_scenarios_are_data():
    for name, sc in SCENARIOS.items():
        assert {"segments", "laps", "speed", "air_temperature", "manoeuvres", "camera_faults",
                "rcs_latency", "dropouts"} <= set(sc), name


def test_dropouts_silence_their_sensors():
    log, _ = simulate_scenario("dropouts", seed=3)
    t = log.column("t").to_numpy()
    sensors = np.array(log.column("sensor").to_pylist())
    assert not np.any((sensors == "camera") & (t >= 20.0) & (t < 35.0))
    assert not np.any((sensors == "speed") & (t >= 50.0) & (t < 54.0))
    assert np.any((sensors == "camera") & (t >= 35.0))

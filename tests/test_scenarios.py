"""Scenarios, roadbn simulate, and the dynamic filter on the simulated test-track drive."""
import json

import numpy as np
import pyarrow.parquet as pq
import pytest

from streams.baseline import CameraOnly, StaticBaseline
from streams.cli import main
from streams import RoadFilter
from streams.demo import format_table, score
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


def test_dynamic_filter_on_the_test_track(test_track, tmp_path):
    """The issue's targets on a seed the defaults were not tuned on (they were tuned on 0 and 1)."""
    log, truth, est = test_track
    pq.write_table(log, tmp_path / "log.parquet")
    tables = {"dynamic": est}
    for name, factory in (("camera", CameraOnly), ("static", StaticBaseline)):
        replay(tmp_path / "log.parquet", tmp_path / f"{name}.parquet", make_filter=factory, progress=False)
        tables[name] = pq.read_table(tmp_path / f"{name}.parquet")
    m = score(truth, {k: tables[k] for k in ("camera", "static", "dynamic")})
    dyn, static, camera = m["dynamic"], m["static"], m["camera"]
    assert dyn["acc_W"] >= 0.95, m            # the paper's static network: 71.25 %
    assert dyn["acc_R"] >= camera["acc_R"], m  # the paper's camera: 98.34 %, its network 90.79 %
    assert dyn["acc_W"] > static["acc_W"] and dyn["acc_R"] > static["acc_R"], m
    assert dyn["hellinger_R"] < static["hellinger_R"], m
    assert dyn["hellinger_W"] < static["hellinger_W"] < camera["hellinger_W"], m
    assert dyn["coverage_mu90"] >= 0.9, m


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


def test_roadbn_demo(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path), "--seed", "3", "--no-plot"]) == 0
    out = capsys.readouterr().out
    rows = {line[:22].strip(): line[22:].split() for line in out.splitlines()
            if line.startswith(("Camera alone", "Static BN", "Dynamic BN"))}
    assert set(rows) == {"Camera alone", "Static BN (paper)", "Dynamic BN (roadbn)", "Dynamic BN, smoothed"}
    acc_w = {k: float(v[1].rstrip("%")) for k, v in rows.items()}
    # bands around the figures of this seed (72.1, 88.9, 89.4 and 94.7 %), so that a regression shows
    assert 25.0 < acc_w["Camera alone"] < 85.0
    assert 80.0 < acc_w["Static BN (paper)"] < 95.0
    assert acc_w["Dynamic BN (roadbn)"] > acc_w["Static BN (paper)"]
    assert acc_w["Dynamic BN, smoothed"] >= acc_w["Dynamic BN (roadbn)"] + 3.0
    names = ["test-track-3.parquet", "test-track-3-truth.parquet", "test-track-3-bus.parquet",
             "test-track-3-estimates-camera.parquet", "test-track-3-estimates-static.parquet",
             "test-track-3-estimates-dynamic.parquet", "test-track-3-estimates-smoothed.parquet"]
    assert [line.split("/")[-1] for line in out.splitlines() if line.startswith("wrote ")] == names  # only these
    for name in names:
        assert (tmp_path / name).exists(), name
    # the demo's table is roadbn evaluate's on the demo's files
    figures = {}
    for method in ("camera", "static", "dynamic", "smoothed"):
        assert main(["evaluate", str(tmp_path / f"test-track-3-estimates-{method}.parquet"),
                     str(tmp_path / "test-track-3-truth.parquet"), "--format", "json"]) == 0
        figures[method] = json.loads(capsys.readouterr().out)["pooled"]
    assert format_table(figures) in out


@pytest.mark.parametrize("name", ["winter", "rain", "dropouts"])
def test_dynamic_beats_the_static_network_on_every_scenario(name, tmp_path):
    """The filter beats the paper's static network on pavement and friction everywhere; on weather, with
    camera errors in episodes, only where sensors drop out (winter and rain at this seed: 93.0 against
    93.5 %, 95.1 against 95.9 %, the price of its detection delay). The 5 s smoother beats it on all."""
    log, truth = simulate_scenario(name, seed=5)
    pq.write_table(log, tmp_path / "log.parquet")
    tables = {}
    for method, factory, smooth in (("static", StaticBaseline, None), ("dynamic", RoadFilter, None),
                                    ("lag5", RoadFilter, 5.0)):
        replay(tmp_path / "log.parquet", tmp_path / f"{method}.parquet", make_filter=factory, progress=False,
               smooth=smooth)
        tables[method] = pq.read_table(tmp_path / f"{method}.parquet")
    m = score(truth, tables)
    for method in ("dynamic", "lag5"):
        assert m[method]["acc_R"] > m["static"]["acc_R"], m
        assert m[method]["wasserstein_mu"] < m["static"]["wasserstein_mu"], m
        assert m[method]["coverage_mu90"] >= 0.9, m
    assert m["dynamic"]["acc_W"] > m["static"]["acc_W"] - 0.015, m
    assert m["lag5"]["acc_W"] > m["static"]["acc_W"] + 0.01, m
    assert m["lag5"]["ece_W"] < m["static"]["ece_W"], m


def test_simulate_refuses_one_file_for_two_outputs_and_a_bad_seed(tmp_path, capsys):
    """-o s.parquet --truth s.parquet had written the truth over the event log and exited 0."""
    out = str(tmp_path / "s.parquet")
    assert main(["simulate", "--scenario", "rain", "-o", out, "--truth", out]) == 2
    assert f"--truth {out}: is also -o; give each output its own file" in capsys.readouterr().err
    assert not (tmp_path / "s.parquet").exists()
    for seed, message in (("x", "'x' is not a whole number"), ("-1", "-1 must be within 0..2^63-1")):
        with pytest.raises(SystemExit):
            main(["simulate", "--scenario", "rain", "-o", out, "--seed", seed])
        assert message in capsys.readouterr().err

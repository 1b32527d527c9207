"""The car's configuration file: defaults printed and read back, validation, and its use by the filter."""
import json
import tomllib

import numpy as np
import pytest

import dbn
from dbn.paper import ILLUSTRATIVE_CAMERA, load_confusion_matrix
from sensors import Camera
from streams import RoadFilter
from streams.cli import main
from streams.config import Config, ConfigError, default_toml, load_config

SEED = 7331


def test_the_printed_defaults_read_back_exactly(capsys, tmp_path):
    assert main(["config"]) == 0
    text = capsys.readouterr().out
    assert text == default_toml()
    back = load_config(tomllib.loads(text))
    assert back.as_dict() == Config().as_dict() and back.digest() == Config().digest()
    # every key is documented with a comment line right above it (a per-channel table: above the table)
    lines = text.splitlines()
    section = ""
    for i, line in enumerate(lines):
        if line.startswith("["):
            section = line
            assert section.count(".") == 0 or lines[i + 1].startswith("#"), line
        elif " = " in line and not line.startswith(("#", " ")) and section.count(".") == 0:
            assert lines[i - 1].startswith("#"), line
    path = tmp_path / "car.toml"
    path.write_text(text)
    assert load_config(path).digest() == Config().digest()
    assert main(["config", "--check", str(path)]) == 0
    assert Config().digest() in capsys.readouterr().out


def write(tmp_path, text: str):
    path = tmp_path / "car.toml"
    path.write_text(text)
    return path


@pytest.mark.parametrize("text, message", [
    ("[vehicel]\nmass = 1500\n", r"unknown table \[vehicel\]; the tables are \[vehicle\]"),
    ("[vehicle]\nmas = 1500\n", r"unknown key vehicle.mas; the keys of \[vehicle\] are mass, lf"),
    ("[vehicle]\nmass = \"heavy\"\n", r"vehicle.mass = 'heavy' must be a number \(kg\)"),
    ("[vehicle]\nmass = -5\n", r"vehicle.mass = -5.0 must be a number within 100..100000 kg"),
    ("[observer]\nsubsteps = 2.5\n", r"observer.substeps = 2.5 must be an integer"),
    ("[observer]\nmax_dt = 0.005\n", r"observer.max_dt = 0.005 must be a number within 0.01..10 s"),
    ("[bus]\ntorque = 0\n", r"bus.torque = 0.0 must be a number within 1..1e\+06 N m"),
    ("[bus]\ngrade = 0.1\n", r"unknown key bus.grade; the keys of \[bus\] are steering, torque"),
    ("[rcs]\nthresholds = [8000, 1500]\n", r"rcs.thresholds = \[8000, 1500\] must be two integers"),
    ("[camera]\nmatrix = [[1, 0, 0, 0, 0, 0, 0]]\n", r"camera.matrix .* has shape \(1, 7\), needs \(7, 7\)"),
    ("[model]\nsegment_length = 0\n", r"model.segment_length = 0 must be within 0.001..1e\+09 m"),
    ("[model]\ntempering = 1\n", r"model.tempering = 1 must be true or false"),
    ("[model.outlier]\nlidar = 0.1\n", r"unknown key model.outlier.lidar"),
    ("[model.outlier]\ncamera = 0.9\n", r"model.outlier.camera = 0.9 must be within 0..0.5"),
    ("[filter]\nreorder_window = 120\n", r"filter.reorder_window = 120 must be within 0..60 s"),
    ("[filter]\nframes_ahead = 2.5\n", r"filter.frames_ahead = 2.5 must be a whole number of frames, 0..1024"),
    ("[filter]\nframes_ahead = -1\n", r"filter.frames_ahead = -1 must be a whole number"),
    ("[filter]\nframes_ahead = true\n", r"filter.frames_ahead = True must be a whole number"),
    ("[tables.S_FO]\nmu1 = [1, 0, 0, 0, 0, 0, 0, 0]\n", r"tables.S_FO: row 'mu2' is missing"),
    ("[tables.S_C]\n", r"unknown key tables.S_C"),
    ("[vehicle\n", r"not a valid TOML file"),
])
def test_bad_configurations_name_the_file_the_key_and_what_is_allowed(tmp_path, text, message):
    path = write(tmp_path, text)
    with pytest.raises(ConfigError, match=message) as err:
        load_config(path)
    assert str(err.value).startswith(f"{path}: ")


def test_a_matrix_whose_rows_do_not_sum_to_one_is_refused(tmp_path, capsys):
    matrix = np.eye(7)
    matrix[3, 3] = 0.9
    path = write(tmp_path, f"[camera]\nmatrix = {json.dumps(matrix.tolist())}\n")
    with pytest.raises(ConfigError, match=r"camera.matrix .*: row 3 sums to 0.9, not 1 \(within 1e-06\)"):
        load_config(path)
    # on the command line: exit 2 and one line naming the file, no traceback
    log = tmp_path / "log.parquet"
    assert main(["simulate", "--scenario", "test-track", "-o", str(log), "--config", str(path)]) == 2
    err = capsys.readouterr().err
    assert str(path) in err and "row 3 sums to 0.9" in err and "Traceback" not in err and not log.exists()


def test_a_config_sets_the_model_the_sensors_and_the_observer(tmp_path):
    rng = np.random.default_rng(SEED)
    matrix = rng.dirichlet(np.ones(7) * 0.5, size=7) * 0.5 + np.eye(7) * 0.5
    degraded = rng.dirichlet(np.ones(7), size=7)
    s_fo = rng.dirichlet(np.ones(8), size=8)
    (tmp_path / "camera.json").write_text(json.dumps({"units": "probability", "matrix": matrix.tolist()}))
    rows = "\n".join(f"mu{i + 1} = {json.dumps(r.tolist())}" for i, r in enumerate(s_fo))
    path = write(tmp_path, f"""
[vehicle]
mass = 1800
cornering_stiffness = 21.9
[camera]
matrix = "camera.json"
degraded_matrix = {json.dumps(degraded.tolist())}
[rcs]
thresholds = [1000, 5000]
[air_temperature]
noise = 1.5
[model]
segment_length = 80.0
[model.outlier]
camera = 0.05
[tables.S_FO]
{rows}
[filter]
reorder_window = 1.5
look_ahead = 4.0
[bus]
torque = 20000
""")
    cfg = load_config(path)
    np.testing.assert_allclose(cfg.camera_matrix, matrix / matrix.sum(axis=1, keepdims=True), rtol=1e-12)
    f = RoadFilter(config=path)
    assert (f.reorder_window, f.look_ahead) == (1.5, 4.0)
    assert f.readers["rcs_left"].thresholds == (1000, 5000) and f.readers["air_temperature"].noise == 1.5
    # the same model built directly through dbn, without the configuration
    direct = dbn.road_model(camera=cfg.camera_matrix, degraded_camera=degraded, tables={"S_FO": s_fo},
                            segment_length=80.0, outlier={"camera": 0.05})
    g = RoadFilter(model=direct, camera=Camera(cfg.camera_matrix, degraded), reorder_window=1.5, look_ahead=4.0,
                   rcs=(f.readers["rcs_left"], f.readers["rcs_right"]), air=f.readers["air_temperature"])
    default = RoadFilter()
    events = [(0.1 * i, s, v) for i, (s, v) in enumerate(
        [("speed", 10.0), ("camera", 2), ("rcs_left", 3000), ("friction_observer", 0.35), ("air_temperature", 1.0),
         ("camera", 6), ("rcs_right", 6000), ("friction_observer", 0.5)] * 3)]
    for t, s, v in events:
        a, b, c = f.update(t, s, v), g.update(t, s, v), default.update(t, s, v)
    np.testing.assert_allclose(np.concatenate([a.R, a.W, a.mu]), np.concatenate([b.R, b.W, b.mu]), atol=1e-12)
    assert np.abs(a.mu - c.mu).max() > 0.01  # the replaced Table 5 and matrices matter
    f.update_bus(3.0, 0.0, [50.0] * 4, [30.0] * 4, 0.0, 0.1, 0.0)
    f.update_bus(3.01, 0.0, [15000.0] * 4, [30.0] * 4, 0.0, 0.1, 0.0)  # a truck's torques: within its [bus]
    with pytest.raises(ValueError, match=r"torques \[15000.0, .*\] must be finite and within \+-10000"):
        default.update_bus(3.0, 0.0, [15000.0] * 4, [30.0] * 4, 0.0, 0.1, 0.0)
    assert f.observer.params.mass == 1800.0 and f.observer.params.cornering_stiffness == 21.9
    # the snapshot keeps the configuration
    assert RoadFilter.restore(f.snapshot()).config.digest() == cfg.digest()


def test_the_default_config_is_the_default_filter():
    assert Config().camera_matrix.tolist() == load_confusion_matrix(ILLUSTRATIVE_CAMERA).tolist()
    f, g = RoadFilter(), RoadFilter(model=dbn.road_model())
    for t, s, v in [(0.0, "speed", 10.0), (0.1, "camera", 3), (0.2, "rcs_left", 9000), (1.0, "camera", 6)]:
        a, b = f.update(t, s, v), g.update(t, s, v)
    np.testing.assert_array_equal(np.concatenate([a.R, a.W, a.T, a.mu]), np.concatenate([b.R, b.W, b.T, b.mu]))


def test_a_mapping_is_a_configuration_too():
    cfg = load_config({"vehicle": {"steering_ratio": 16.0}, "model": {"rcs_lag": False}})
    assert cfg.vehicle.steering_ratio == 16.0 and "W_RCS" not in cfg.road_model().slice.variables
    with pytest.raises(ConfigError, match=r"^configuration: unknown key vehicle.steering"):
        load_config({"vehicle": {"steering": 16.0}})


def test_the_documented_default_file_is_the_printed_one():
    from pathlib import Path

    page = (Path(__file__).parent.parent / "docs" / "configuration.md").read_text()
    assert "```toml\n" + default_toml() + "```" in page, "regenerate docs/configuration.md from roadbn config"
    readme = (Path(__file__).parent.parent / "README.md").read_text()
    start = page.index("| table | what it sets |")
    tables = page[start:page.index("\n\n", start)]
    assert tables in readme, "the README's table of configuration tables is the one of docs/configuration.md"

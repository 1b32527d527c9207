"""roadbn import: measurement files written by the field's own libraries (asammdf, python-can, cantools,
pyarrow's CSV writer) from a simulated drive whose events and bus table are known; importing them and
replaying must give the estimates of replaying the drive directly.

The rounding each format and conversion brings, as the tests state it:
- CSV and MDF4 with decoded channels store float64: times and values come back within 1e-9 (the unit
  conversions, the split file's start time added back);
- CAN frames carry scaled integers: the known drive is first put through the DBC (encoded and decoded
  by cantools), so that the direct replay sees what the bus carries; the import then gives it back within
  1e-9, and times within 1e-9 (MDF4 bus logging), 2.5e-7 s (BLF: float64 epoch seconds) and 1e-6 s
  (ASC: text with 6 decimals).
"""
import math
import re
import sys
from datetime import datetime, timezone

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.csv as pcsv
import pyarrow.parquet as pq
import pytest

from streams.bus import SIGNALS
from streams.cli import main
from streams.importing import EXAMPLE_MAP, ImportFileError, import_files, load_map
from streams.recording import MAP, MESSAGES, vehicle_dbc, write_mdf_bus_logging
from streams.replay import PROB_COLUMNS, replay
from streams.scenarios import simulate_drive

asammdf = pytest.importorskip("asammdf")
can = pytest.importorskip("can")
cantools = pytest.importorskip("cantools")

DURATION = 30.0
SPLIT = 15.0
START = datetime(2024, 5, 17, 8, 30, 0, tzinfo=timezone.utc)
SENSOR_ORDER = ("camera", "rcs_left", "rcs_right", "air_temperature", "speed")
RATIO = 15.6
CLASS_CODES = [10, 11, 12, 13, 14, 15, 16]
SCORE_NAMES = ("AD", "AW", "CD", "CW", "CbD", "CbW", "S")


@pytest.fixture(scope="module")
def drive():
    """The first 30 s of a simulated test-track drive (seed 11, one the model was not tuned on), its camera
    frames with scores, its times on a microsecond grid (as loggers write them: two samples are then at
    the same time or at least 1 us apart, whatever a format's rounding); the event log in the order an
    import writes it."""
    sim = simulate_drive("test-track", seed=11, observer_events=False)
    log = sim.log.filter(pc.less(sim.log.column("t"), DURATION))
    bus = sim.bus.filter(pc.less(sim.bus.column("t"), DURATION))
    log, bus = (x.set_column(x.column_names.index("t"), "t", pa.array(np.round(x.column("t").to_numpy() * 1e6) / 1e6))
                for x in (log, bus))
    sensors = log.column("sensor").to_pylist()
    values = log.column("value").to_numpy(zero_copy_only=False)
    scores = [[0.82 if j == int(v) else 0.03 for j in range(7)] if s == "camera" else None
              for s, v in zip(sensors, values)]
    log = log.set_column(log.column_names.index("scores"), "scores", pa.array(scores, pa.list_(pa.float32())))
    # a frame is a label or scores: with scores, the label is left empty (import writes it so)
    camera = np.array([s == "camera" for s in sensors])
    log = log.set_column(log.column_names.index("value"), "value",
                         pa.array(np.where(camera, np.nan, values), mask=camera))
    return ordered(log), bus


def ordered(log: pa.Table) -> pa.Table:
    """The log sorted by time, events at the same time in the map's order of sensors (as import writes)."""
    rank = np.array([SENSOR_ORDER.index(s) for s in log.column("sensor").to_pylist()])
    return log.take(np.lexsort((rank, log.column("t").to_numpy())))


def columns(log: pa.Table, sensor: str):
    keep = np.array([s == sensor for s in log.column("sensor").to_pylist()])
    t = log.column("t").to_numpy()[keep]
    v = log.column("value").to_numpy(zero_copy_only=False)[keep]
    sc = [x for x, k in zip(log.column("scores").to_pylist(), keep) if k]
    return t, v, sc


def estimates(log: pa.Table, bus: pa.Table, folder, name: str) -> pa.Table:
    pq.write_table(log, folder / f"{name}-log.parquet")
    pq.write_table(bus, folder / f"{name}-bus.parquet")
    replay(folder / f"{name}-log.parquet", folder / f"{name}-est.parquet", progress=False,
           bus=folder / f"{name}-bus.parquet")
    return pq.read_table(folder / f"{name}-est.parquet")


def assert_same_events(got: pa.Table, want: pa.Table, t_tol: float):
    assert got.num_rows == want.num_rows
    assert got.column("sensor").to_pylist() == want.column("sensor").to_pylist()
    np.testing.assert_allclose(got.column("t").to_numpy(), want.column("t").to_numpy(), rtol=0, atol=t_tol)
    np.testing.assert_allclose(got.column("value").to_numpy(zero_copy_only=False),
                               want.column("value").to_numpy(zero_copy_only=False), rtol=1e-9, atol=1e-9)
    a = [x for x in got.column("scores").to_pylist() if x is not None]
    b = [x for x in want.column("scores").to_pylist() if x is not None]
    np.testing.assert_allclose(np.array(a), np.array(b), rtol=0, atol=1e-6)  # float32 scores


def assert_same_bus(got: pa.Table, want: pa.Table, t_tol: float):
    assert got.num_rows == want.num_rows
    np.testing.assert_allclose(got.column("t").to_numpy(), want.column("t").to_numpy(), rtol=0, atol=t_tol)
    for name in ("steering_wheel" if n == "steering" and "steering" not in want.column_names else n
                 for n in SIGNALS):
        np.testing.assert_allclose(got.column(name).to_numpy(), want.column(name).to_numpy(), rtol=1e-9,
                                   atol=1e-9, err_msg=name)


def assert_same_estimates(got: pa.Table, want: pa.Table, t_tol: float, p_tol: float):
    assert got.num_rows == want.num_rows
    camera = np.array([s == "camera" for s in got.column("sensor").to_pylist()])
    assert "rejected" not in set(np.array(got.column("status").to_pylist())[camera])  # the frames were read
    assert got.column("sensor").to_pylist() == want.column("sensor").to_pylist()
    assert got.column("status").to_pylist() == want.column("status").to_pylist()
    np.testing.assert_allclose(got.column("t").to_numpy(), want.column("t").to_numpy(), rtol=0, atol=t_tol)
    for name in PROB_COLUMNS:
        np.testing.assert_allclose(got.column(name).to_numpy(), want.column(name).to_numpy(), rtol=0, atol=p_tol,
                                   err_msg=name)


# --- decoded channels: CSV and MDF4 -------------------------------------------------------------------

DECODED_MAP = f"""
[csv]
time = "time_ms"
time_unit = "ms"

[sensors.camera]
channel = "RoadClass"
classes = {CLASS_CODES}
scores = {[f"Score{n}" for n in SCORE_NAMES]}
unit = "%"
[sensors.rcs_left]
channel = "WetLeft"
[sensors.rcs_right]
channel = "WetRight"
[sensors.air_temperature]
channel = "OutsideTemp"
unit = "K"
[sensors.speed]
channel = "VehSpd"
unit = "km/h"

[bus.steering]
channel = "SteerWheelAngle"
unit = "deg"
ratio = {RATIO}
{"".join(f'[bus.torque_{w}]{chr(10)}channel = "Torque{w.upper()}"{chr(10)}' for w in ("fl", "fr", "rl", "rr"))}
{"".join(f'[bus.omega_{w}]{chr(10)}channel = "WheelSpeed{w.upper()}"{chr(10)}unit = "rpm"{chr(10)}'
         for w in ("fl", "fr", "rl", "rr"))}
[bus.yaw_rate]
channel = "YawRate"
unit = "deg/s"
[bus.ax]
channel = "AccelX"
unit = "g"
[bus.ay]
channel = "AccelY"
unit = "m/s^2"
scale = -1.0
"""


def raw_channels(log: pa.Table, bus: pa.Table) -> dict:
    """Every channel of the decoded-channel recordings: name -> (times, raw values), in the map's units."""
    out = {}
    t, _, sc = columns(log, "camera")
    out["RoadClass"] = (t, np.array(CLASS_CODES, float)[np.argmax(sc, axis=1)])
    for j, n in enumerate(SCORE_NAMES):
        out[f"Score{n}"] = (t, np.array([s[j] for s in sc], np.float64) * 100)
    for sensor, name, f in (("rcs_left", "WetLeft", lambda x: x), ("rcs_right", "WetRight", lambda x: x),
                            ("air_temperature", "OutsideTemp", lambda x: x + 273.15),
                            ("speed", "VehSpd", lambda x: x * 3.6)):
        t, v, _ = columns(log, sensor)
        out[name] = (t, f(v))
    tb = bus.column("t").to_numpy()
    col = {n: bus.column(n).to_numpy() for n in SIGNALS}
    out["SteerWheelAngle"] = (tb, np.degrees(col["steering"]) * RATIO)
    for w in ("fl", "fr", "rl", "rr"):
        out[f"Torque{w.upper()}"] = (tb, col[f"torque_{w}"])
        out[f"WheelSpeed{w.upper()}"] = (tb, col[f"omega_{w}"] * 60 / (2 * math.pi))
    out["YawRate"] = (tb, np.degrees(col["yaw_rate"]))
    out["AccelX"] = (tb, col["ax"] / 9.80665)
    out["AccelY"] = (tb, -col["ay"])
    return out


def write_csv(path, chans: dict):
    times = np.unique(np.concatenate([t for t, _ in chans.values()]))
    table = {"time_ms": times * 1000.0}
    for name, (t, v) in chans.items():
        k = np.searchsorted(times, t)
        assert np.array_equal(times[k], t)
        full = np.full(len(times), np.nan)
        full[k] = v
        table[name] = pa.array(full, mask=np.isnan(full))  # an empty cell where the channel has no sample
    pcsv.write_csv(pa.table(table), path)


GROUPS = {"camera": ["RoadClass"] + [f"Score{n}" for n in SCORE_NAMES], "rcs_l": ["WetLeft"], "rcs_r": ["WetRight"],
          "air": ["OutsideTemp"], "speed": ["VehSpd"],
          "chassis": ["SteerWheelAngle", "YawRate", "AccelX", "AccelY"]
          + [f"{k}{w.upper()}" for k in ("Torque", "WheelSpeed") for w in ("fl", "fr", "rl", "rr")]}


def write_mdf_split(folder, chans: dict) -> list:
    """Two MDF4 files of one recording, split at 15 s; the second starts 15 s after the first."""
    paths = []
    for part, (lo, hi) in enumerate(((0.0, SPLIT), (SPLIT, math.inf))):
        mdf = asammdf.MDF(version="4.10")
        mdf.header.start_time = START.replace(second=int(lo))
        for group, names in GROUPS.items():
            sigs = []
            for name in names:
                t, v = chans[name]
                keep = (t >= lo) & (t < hi)
                sigs.append(asammdf.Signal(v[keep], t[keep] - lo, name=name))
            mdf.append(sigs, acq_name=group)
        path = folder / f"drive_part{part}.mf4"
        mdf.save(path, overwrite=True)
        mdf.close()
        paths.append(path)
    return paths[::-1]  # given out of order: the start times put them in place


@pytest.fixture(scope="module")
def direct(drive, tmp_path_factory):
    folder = tmp_path_factory.mktemp("direct")
    log, bus = drive
    return estimates(log, bus, folder, "direct")


@pytest.mark.parametrize("kind", ["csv", "mdf"])
def test_decoded_channels_import_to_the_same_estimates(kind, drive, direct, tmp_path):
    log, bus = drive
    chans = raw_channels(log, bus)
    (tmp_path / "map.toml").write_text(DECODED_MAP)
    if kind == "csv":
        write_csv(tmp_path / "drive.csv", chans)
        files = [tmp_path / "drive.csv"]
    else:
        files = write_mdf_split(tmp_path, chans)
    assert main(["import", *map(str, files), "--map", str(tmp_path / "map.toml"), "-o", str(tmp_path / "ev.parquet"),
                 "--bus", str(tmp_path / "bus.parquet"), "--drive", log.column("drive")[0].as_py()]) == 0
    events, got_bus = pq.read_table(tmp_path / "ev.parquet"), pq.read_table(tmp_path / "bus.parquet")
    assert_same_events(events, log, 1e-9)
    assert_same_bus(got_bus, bus, 1e-9)
    assert_same_estimates(estimates(events, got_bus, tmp_path, "imported"), direct, 1e-9, 1e-7)


# --- raw CAN: MDF4 bus logging, BLF, ASC, through a DBC --------------------------------------------------

#: The test's own DBC: the recording's messages, the camera with its 7 scores in per cent.
TEST_MESSAGES = [(0x120, "RoadCam", 8, False, [("Class", 0, 8, 1, 0, False, "")]
                  + [(f"Score{n}", 8 + 8 * j, 8, 1, 0, False, "%") for j, n in enumerate(SCORE_NAMES)])] + [
    m for m in MESSAGES if m[1] != "RoadCam"]


def build_dbc(path):
    """The DBC written by cantools and read back, as an import reads it."""
    cantools.database.dump_file(vehicle_dbc(TEST_MESSAGES), str(path))
    return cantools.database.load_file(str(path))


#: The recording's map, the camera with its scores.
CAN_MAP = MAP.replace('channel = "RoadCam.Class"\nclasses = [0, 1, 2, 3, 4, 5, 6]\n', """channel = "RoadCam.Class"
scores = ["RoadCam.ScoreAD", "RoadCam.ScoreAW", "RoadCam.ScoreCD", "RoadCam.ScoreCW", "RoadCam.ScoreCbD",
          "RoadCam.ScoreCbW", "RoadCam.ScoreS"]
unit = "%"
""")


def can_frames(db, log: pa.Table, bus: pa.Table):
    """The drive as CAN frames [(t, message, data)] in time order, and the drive as the bus carries it
    (every value put through the DBC), which is what an import gives back."""
    frames = []
    decoded = {}

    def send(t, name, values):
        msg = db.get_message_by_name(name)
        data = msg.encode(values, scaling=True, strict=False)
        frames.append((float(t), name, data))
        return msg.decode(data, decode_choices=False)

    for sensor in SENSOR_ORDER:
        t, v, sc = columns(log, sensor)
        out = []
        for i in range(len(t)):
            if sensor == "camera":
                send(t[i], "RoadCam", {"Class": int(np.argmax(sc[i])), **{f"Score{n}": round(100 * sc[i][j])
                                                                           for j, n in enumerate(SCORE_NAMES)}})
                out.append(math.nan)  # the scores are the reading
            elif sensor.startswith("rcs"):
                out.append(send(t[i], "RcsLeft" if sensor == "rcs_left" else "RcsRight", {"Level": v[i]})["Level"])
            elif sensor == "air_temperature":
                out.append(send(t[i], "Climate", {"OutsideTemp": v[i]})["OutsideTemp"])
            else:
                out.append(send(t[i], "Esp", {"VehSpd": v[i] * 3.6})["VehSpd"] / 3.6)
        decoded[sensor] = np.array(out, float)
    tb = bus.column("t").to_numpy()
    col = {n: bus.column(n).to_numpy() for n in SIGNALS}
    carried = {n: np.empty(len(tb)) for n in SIGNALS}
    for i, t in enumerate(tb):
        carried["steering"][i] = math.radians(send(t, "Steering", {"SteerWheelAngle": math.degrees(
            col["steering"][i]) * RATIO})["SteerWheelAngle"])  # steering_wheel in rad, as written
        d = send(t, "Torques", {f"T{w.upper()}": col[f"torque_{w}"][i] for w in ("fl", "fr", "rl", "rr")})
        for w in ("fl", "fr", "rl", "rr"):
            carried[f"torque_{w}"][i] = d[f"T{w.upper()}"]
        d = send(t, "WheelSpeeds", {f"W{w.upper()}": col[f"omega_{w}"][i] for w in ("fl", "fr", "rl", "rr")})
        for w in ("fl", "fr", "rl", "rr"):
            carried[f"omega_{w}"][i] = d[f"W{w.upper()}"]
        d = send(t, "Inertial", {"YawRate": col["yaw_rate"][i], "AccelX": col["ax"][i], "AccelY": col["ay"][i]})
        carried["yaw_rate"][i], carried["ax"][i], carried["ay"][i] = d["YawRate"], d["AccelX"], d["AccelY"]
    # the known drive as carried
    sensors = log.column("sensor").to_pylist()
    values = log.column("value").to_numpy(zero_copy_only=False).copy()
    for sensor in SENSOR_ORDER:
        values[np.array([s == sensor for s in sensors])] = decoded[sensor]
    log_carried = log.set_column(log.column_names.index("value"), "value", pa.array(values))
    bus_cols = {"drive": bus.column("drive"), "t": bus.column("t"),
                "steering_wheel": pa.array(carried.pop("steering")), **{n: pa.array(v) for n, v in carried.items()}}
    frames.sort(key=lambda f: f[0])  # stable: same-time frames keep the map's order
    return frames, log_carried, pa.table(bus_cols)


def write_can_log(path, db, frames, writer):
    t0 = START.timestamp()
    with writer(str(path)) as w:
        for t, name, data in frames:
            msg = db.get_message_by_name(name)
            w.on_message_received(can.Message(timestamp=t0 + t, arbitration_id=msg.frame_id,
                                              is_extended_id=msg.is_extended_frame, data=data, channel=0))


@pytest.fixture(scope="module")
def can_drive(drive, tmp_path_factory):
    folder = tmp_path_factory.mktemp("can")
    log, bus = drive
    db = build_dbc(folder / "vehicle.dbc")
    frames, log_c, bus_c = can_frames(db, log, bus)
    return folder, db, frames, log_c, bus_c, estimates(log_c, bus_c, folder, "carried")


@pytest.mark.parametrize("kind, t_tol, p_tol", [("mf4", 1e-9, 1e-7), ("blf", 2.5e-7, 1e-5), ("asc", 1e-6, 1e-5)])
def test_can_logs_import_through_the_dbc_to_the_same_estimates(kind, t_tol, p_tol, can_drive, tmp_path):
    folder, db, frames, log_c, bus_c, est_c = can_drive
    assert frames[0][0] == 0.0  # an ASC file's times count from its first frame
    path = tmp_path / f"drive.{kind}"
    if kind == "mf4":
        write_mdf_bus_logging(path, db, frames, START)
    else:
        write_can_log(path, db, frames, can.BLFWriter if kind == "blf" else can.ASCWriter)
    (tmp_path / "vehicle.dbc").write_bytes((folder / "vehicle.dbc").read_bytes())
    (tmp_path / "map.toml").write_text(CAN_MAP)
    assert main(["import", str(path), "--map", str(tmp_path / "map.toml"), "-o", str(tmp_path / "ev.parquet"),
                 "--bus", str(tmp_path / "bus.parquet"), "--drive", log_c.column("drive")[0].as_py()]) == 0
    events, got_bus = pq.read_table(tmp_path / "ev.parquet"), pq.read_table(tmp_path / "bus.parquet")
    assert_same_events(events, log_c, t_tol)
    assert_same_bus(got_bus, bus_c, t_tol)
    assert_same_estimates(estimates(events, got_bus, tmp_path, "imported"), est_c, t_tol, p_tol)


# --- errors -------------------------------------------------------------------------------------------------

def small_csv(folder, speed=(50.0, 54.0, 58.0)):
    pcsv.write_csv(pa.table({"t": [0.0, 0.1, 0.2], "VehSpd": list(speed), "Temp": [8.0, None, 8.5]}),
                   folder / "d.csv")
    return folder / "d.csv"


def run_import(folder, map_text, *files, extra=()):
    (folder / "map.toml").write_text(map_text)
    return main(["import", *map(str, files), "--map", str(folder / "map.toml"), "-o", str(folder / "ev.parquet"),
                 *extra])


@pytest.mark.parametrize("map_text, message", [
    ('[sensors.speed]\nchannel = "VehSpeed"\nunit = "km/h"\n',
     "map key sensors.speed: channel 'VehSpeed': no channel 'VehSpeed' in .*d.csv \\(close: VehSpd\\)"),
    ('[sensors.speed]\nchannel = "VehSpd"\nunit = "degC"\n',
     r"\[sensors.speed\] unit: 'degC' is a temperature, not a speed; use one of m/s, km/h, kph, mph, kn"),
    ('[sensors.speed]\nchannel = "VehSpd"\nunit = "furlong/fortnight"\n', "'furlong/fortnight' is not known"),
    ('[sensors.lidar]\nchannel = "VehSpd"\n', r"\[sensors.lidar\]: unknown sensor"),
    ('[sensors.speed]\nchannel = "VehSpd"\ngain = 2\n', "unknown key 'gain'"),
    ('[bus.omega_fl]\nchannel = "VehSpd"\n', "names no channel for steering, torque_fl"),
    ('[sensors.camera]\nchannel = "VehSpd"\nclasses = [1, 2, 3]\n', "must be 7 different raw values"),
    ('[sensors.camera]\nchannel = "VehSpd"\nclasses = [0, 1, 2, 3, 4, 5, inf]\n', "must be 7 different raw values"),
    ('[sensors.speed]\nchannel = "VehSpd"\nscale = 0.0\n', "scale: 0 would make every sample the offset"),
])
def test_map_and_channel_errors_name_the_key_and_leave_no_output(map_text, message, tmp_path, capsys):
    path = small_csv(tmp_path)
    assert run_import(tmp_path, map_text, path) == 2
    err = capsys.readouterr().err
    assert err.startswith("roadbn import: error: ") and len(err.splitlines()) == 1
    assert re.search(message, err), err
    assert not (tmp_path / "ev.parquet").exists()


def test_out_of_range_samples_are_written_and_rejected_by_replay(tmp_path, capsys):
    path = small_csv(tmp_path, speed=(50.0, -30.0, 58.0))
    assert run_import(tmp_path, '[sensors.speed]\nchannel = "VehSpd"\nunit = "km/h"\n'
                                '[sensors.air_temperature]\nchannel = "Temp"\n', path) == 0
    events = pq.read_table(tmp_path / "ev.parquet")
    assert events.column("sensor").to_pylist() == ["speed", "air_temperature", "speed", "speed", "air_temperature"]
    replay(tmp_path / "ev.parquet", tmp_path / "est.parquet", progress=False)
    est = pq.read_table(tmp_path / "est.parquet")
    status, detail = est.column("status").to_pylist(), est.column("detail").to_pylist()
    assert status[2] == "rejected" and detail[2].startswith("speed: "), detail
    assert [s for i, s in enumerate(status) if i != 2] == ["ok"] * 4


def test_a_frame_the_dbc_cannot_decode_is_an_error(can_drive, tmp_path, capsys):
    folder, db, frames, *_ = can_drive
    bad = list(frames)
    i = next(k for k, f in enumerate(bad) if f[1] == "WheelSpeeds")
    bad[i] = (bad[i][0], bad[i][1], bad[i][2][:5])  # a frame cut short
    write_can_log(tmp_path / "cut.blf", db, bad, can.BLFWriter)
    (tmp_path / "vehicle.dbc").write_bytes((folder / "vehicle.dbc").read_bytes())
    assert run_import(tmp_path, CAN_MAP, tmp_path / "cut.blf", extra=["--bus", str(tmp_path / "bus.parquet")]) == 2
    err = capsys.readouterr().err
    assert "map key bus.omega_fl: channel 'WheelSpeeds.WFL'" in err and f"frame {i} at" in err, err
    assert "5 data bytes" in err and "cannot decode it" in err, err
    assert not (tmp_path / "ev.parquet").exists() and not (tmp_path / "bus.parquet").exists()
    # a signal the DBC's message lacks, and a raw log without a DBC
    write_can_log(tmp_path / "ok.blf", db, frames[:3000], can.BLFWriter)
    assert run_import(tmp_path, CAN_MAP.replace("Inertial.AccelY", "Inertial.AccelZ"), tmp_path / "ok.blf",
                      extra=["--bus", str(tmp_path / "bus.parquet")]) == 2
    assert "the DBC's message Inertial has no signal AccelZ" in capsys.readouterr().err
    assert run_import(tmp_path, CAN_MAP.replace('dbc = "vehicle.dbc"', ""), tmp_path / "ok.blf") == 2
    assert 'the map needs dbc = "FILE.dbc"' in capsys.readouterr().err


def test_camera_codes_outside_the_map_are_counted_and_rejected(tmp_path, capsys):
    pcsv.write_csv(pa.table({"t": [0.0, 0.1], "Cls": [3, 9]}), tmp_path / "c.csv")
    assert run_import(tmp_path, '[sensors.camera]\nchannel = "Cls"\n', tmp_path / "c.csv") == 0
    out = capsys.readouterr().out
    assert "sensors.camera: 1 samples with a value that is none of the map's classes (9.0)" in out
    assert pq.read_table(tmp_path / "ev.parquet").column("value").to_pylist() == [3.0, None]


def test_a_text_cell_in_a_csv_camera_column_spoils_no_other_sample(tmp_path, capsys):
    """One label that is none of the classes makes pyarrow read the column as text: the numeric codes
    still match, and an empty cell is still no sample."""
    (tmp_path / "c.csv").write_text("t,Cls\n0.0,X\n0.1,1\n0.2,\n0.3,6\n")
    assert run_import(tmp_path, '[sensors.camera]\nchannel = "Cls"\n', tmp_path / "c.csv") == 0
    assert "1 samples with a value that is none of the map's classes (X)" in capsys.readouterr().out
    events = pq.read_table(tmp_path / "ev.parquet")
    assert events.column("t").to_pylist() == [0.0, 0.1, 0.3]
    assert events.column("value").to_pylist() == [None, 1.0, 6.0]


@pytest.mark.parametrize("content, message", [
    (b"t,VehSpd,VehSpd\n0.0,50,51\n", "the header names column 'VehSpd' twice (columns 2 and 3)"),
    (b"t,VehSpd\n0.0,50\n0.1,\xe9\n", "line 3: column 'VehSpd' holds b'\\xe9', which is not UTF-8 text"),
])
def test_csv_files_that_cannot_be_columns_are_one_line_errors(tmp_path, capsys, content, message):
    (tmp_path / "d.csv").write_bytes(content)
    assert run_import(tmp_path, '[sensors.speed]\nchannel = "VehSpd"\n', tmp_path / "d.csv") == 2
    err = capsys.readouterr().err
    assert err.startswith("roadbn import: error: ") and len(err.splitlines()) == 1 and message in err, err
    assert not (tmp_path / "ev.parquet").exists()


def test_overlapping_split_files_give_each_stretch_once(tmp_path, capsys):
    """A second file that records the last 0.1 s of the first again had given those samples twice."""
    pcsv.write_csv(pa.table({"t": [0.0, 0.1, 0.2], "VehSpd": [50.0, 54.0, 58.0]}), tmp_path / "a.csv")
    pcsv.write_csv(pa.table({"t": [0.1, 0.2, 0.3], "VehSpd": [54.0, 58.0, 62.0]}), tmp_path / "b.csv")
    assert run_import(tmp_path, '[sensors.speed]\nchannel = "VehSpd"\nunit = "km/h"\n', tmp_path / "a.csv",
                      tmp_path / "b.csv") == 0
    events = pq.read_table(tmp_path / "ev.parquet")
    np.testing.assert_allclose(events.column("t").to_numpy(), [0.0, 0.1, 0.2, 0.3])
    np.testing.assert_allclose(events.column("value").to_numpy(), np.array([50.0, 54.0, 58.0, 62.0]) / 3.6)
    assert ("sensors.speed: 2 samples of b.csv at or before the last one of the file before it (0.200 s) are left "
            "out: the files overlap") in capsys.readouterr().out


def test_split_files_are_placed_by_their_first_sample(tmp_path, capsys):
    """CSV files have no start time: given out of order (a shell's drive_10 before drive_2), the files
    that come first in time had been taken for overlaps and left out whole."""
    pcsv.write_csv(pa.table({"t": [0.0, 0.1, 0.2], "VehSpd": [50.0, 54.0, 58.0]}), tmp_path / "a.csv")
    pcsv.write_csv(pa.table({"t": [0.3, 0.4, 0.5], "VehSpd": [62.0, 66.0, 70.0]}), tmp_path / "b.csv")
    assert run_import(tmp_path, '[sensors.speed]\nchannel = "VehSpd"\n', tmp_path / "b.csv", tmp_path / "a.csv") == 0
    np.testing.assert_allclose(pq.read_table(tmp_path / "ev.parquet").column("t").to_numpy(),
                               [0.0, 0.1, 0.2, 0.3, 0.4, 0.5])
    assert "overlap" not in capsys.readouterr().out


def test_a_file_given_twice_is_refused(tmp_path, capsys):
    path = small_csv(tmp_path)
    assert run_import(tmp_path, '[sensors.speed]\nchannel = "VehSpd"\n', path, tmp_path / "." / path.name) == 2
    assert "given twice" in capsys.readouterr().err and not (tmp_path / "ev.parquet").exists()


def test_acoustic_level_codes_become_levels_in_their_band(tmp_path):
    pcsv.write_csv(pa.table({"t": [0.0, 0.1, 0.2], "Wet": [2, 0, 1]}), tmp_path / "r.csv")
    imap = load_map({"sensors": {"rcs_left": {"channel": "Wet", "levels": [0, 1, 2]}}})
    got = import_files([tmp_path / "r.csv"], imap, config={"rcs": {"thresholds": [1000, 9000]}})
    assert got.events.column("value").to_pylist() == [9000.0, 0.0, 1000.0]


def test_the_missing_extra_is_named(tmp_path, capsys, monkeypatch):
    (tmp_path / "x.mf4").write_bytes(b"\0" * 64)
    monkeypatch.setitem(sys.modules, "asammdf", None)
    assert run_import(tmp_path, '[sensors.speed]\nchannel = "VehSpd"\n', tmp_path / "x.mf4") == 2
    assert "reading this file needs asammdf: pip install 'roadbn[import]'" in capsys.readouterr().err


def test_the_example_map_is_complete_and_documented():
    imap = load_map(__import__("tomllib").loads(EXAMPLE_MAP))
    assert {e.name for e in imap.sensors} == set(SENSOR_ORDER)
    assert {e.name for e in imap.bus} == set(SIGNALS)
    docs = open(__file__.replace("tests/test_import.py", "docs/import.md")).read()
    assert EXAMPLE_MAP in docs
    with pytest.raises(ImportFileError, match="names no sensor and no bus column"):
        load_map({})


def test_the_readme_walkthrough(tmp_path, monkeypatch, capsys):
    """The README's commands from a simulated recording to the paper's table: the import gives back the drive
    as the bus carries it (each signal within half its resolution in the recording's DBC)."""
    import shlex
    from pathlib import Path

    readme = (Path(__file__).parent.parent / "README.md").read_text()
    block = re.search(r"<!-- walkthrough -->\s*```sh\n(.+?)\n```", readme, re.S).group(1)
    monkeypatch.chdir(tmp_path)
    for line in block.splitlines():
        argv = shlex.split(line)
        assert argv[0] == "roadbn"
        assert main(argv[1:]) == 0, line
    out = capsys.readouterr().out
    assert "Table 7" in out and "test-track-0" in out
    sim = simulate_drive("test-track", seed=0, observer_events=False)
    log = ordered(sim.log)  # events at the same time in the map's order of sensors
    events, bus = pq.read_table("events.parquet"), pq.read_table("bus.parquet")
    resolution = {name: scale for _, _, _, _, sigs in MESSAGES for name, _, _, scale, *_ in sigs}
    half = {"speed": resolution["VehSpd"] / 3.6 / 2, "air_temperature": resolution["OutsideTemp"] / 2,
            "rcs_left": 0.0, "rcs_right": 0.0, "camera": 0.0}
    assert events.column("sensor").to_pylist() == log.column("sensor").to_pylist()
    np.testing.assert_array_equal(events.column("t").to_numpy(), log.column("t").to_numpy())
    sensors = np.array(events.column("sensor").to_pylist())
    err = np.abs(events.column("value").to_numpy() - log.column("value").to_numpy())
    for sensor, tol in half.items():
        assert err[sensors == sensor].max() <= tol * (1 + 1e-9), sensor
    assert bus.num_rows == sim.bus.num_rows
    from sensors.vehicle import VehicleParams

    ratio = VehicleParams().steering_ratio  # the default car's, with which the recording was written
    checks = {"steering_wheel": ("steering", math.radians(resolution["SteerWheelAngle"]) / 2, ratio),
              "yaw_rate": ("yaw_rate", resolution["YawRate"] / 2, 1), "ax": ("ax", resolution["AccelX"] / 2, 1),
              **{f"torque_{w}": (f"torque_{w}", resolution[f"T{w.upper()}"] / 2, 1) for w in ("fl", "fr", "rl", "rr")},
              **{f"omega_{w}": (f"omega_{w}", resolution[f"W{w.upper()}"] / 2, 1) for w in ("fl", "fr", "rl", "rr")}}
    for ours, (theirs, tol, factor) in checks.items():
        diff = np.abs(bus.column(ours).to_numpy() - sim.bus.column(theirs).to_numpy() * factor)
        assert diff.max() <= tol * (1 + 1e-6), ours


def test_damaged_and_foreign_files_are_one_line_errors(can_drive, tmp_path, capsys):
    folder, db, frames, *_ = can_drive
    write_mdf_bus_logging(tmp_path / "whole.mf4", db, frames[:2000])
    (tmp_path / "cut.mf4").write_bytes((tmp_path / "whole.mf4").read_bytes()[:5000])
    (tmp_path / "junk.blf").write_bytes(b"not a log at all")
    (tmp_path / "t.csv").write_text("t,VehSpd\n0.0,50\nsoon,51\n")
    (tmp_path / "drive.parquet").write_bytes(b"")
    for name, message in (("cut.mf4", "cut.mf4: not an MDF file asammdf can read"),
                          ("junk.blf", "junk.blf: not a BLF file python-can can read"),
                          ("t.csv", "t.csv: line 3: the time column 't' holds 'soon', not a number of s"),
                          ("drive.parquet", "drive.parquet: unknown kind of file; roadbn import reads .mf4")):
        assert run_import(tmp_path, '[sensors.speed]\nchannel = "VehSpd"\n', tmp_path / name) == 2
        err = capsys.readouterr().err
        assert message in err and len(err.splitlines()) == 1, err  # no traceback from the readers
        assert not (tmp_path / "ev.parquet").exists()


def test_a_damaged_asc_line_is_named(can_drive, tmp_path, capsys):
    """python-can raises on a bad data byte without saying where, reads a frame cut short as a shorter
    frame, and skips a frame whose time is damaged: each is an error naming its line."""
    folder, db, frames, *_ = can_drive
    write_can_log(tmp_path / "whole.asc", db, frames[:40], can.ASCWriter)
    (tmp_path / "vehicle.dbc").write_bytes((folder / "vehicle.dbc").read_bytes())
    lines = (tmp_path / "whole.asc").read_text().splitlines()
    at = [i for i, line in enumerate(lines) if " Rx " in line][20]   # the 21st frame
    fields = lines[at].split()
    for damage, message in (
            (" ".join(fields[:-1] + ["GG"]), "not a CAN frame python-can can read (invalid literal for int() "
                                            "with base 16: 'GG')"),
            (" ".join(fields[:-2]), f"a CAN frame of length {fields[5]} with {int(fields[5]) - 2} data bytes"),
            ("0.0x" + lines[at].strip()[4:], "a CAN frame that python-can skips: the line is damaged")):
        (tmp_path / "bad.asc").write_text("\n".join(lines[:at] + [damage] + lines[at + 1:]) + "\n")
        assert run_import(tmp_path, CAN_MAP, tmp_path / "bad.asc") == 2
        err = capsys.readouterr().err
        assert f"bad.asc: line {at + 1}: {message}" in err and len(err.splitlines()) == 1, err
        assert not (tmp_path / "ev.parquet").exists()
    # what python-can skips on purpose (a J1939 transport-protocol line), a classic length code of 9 (8 bytes),
    # and a CAN FD frame read whole are no errors; a CAN FD frame cut short is one
    j1939 = "   0.010500 1  J1939TP FEE3p 6 0 0 - Rx d 23 A0 0F A6 60 3B D1 40 1F DE 80 25 DF C0 2B E1 00 4B FF"
    fd = "   0.010600 CANFD   1 Rx        7f1                                   1 0 8  8 01 02 03 04 05 06 07 08"
    for extra, message in ((j1939, None), (fd, None), (fd[:-12], "a CAN frame of length 8 with 4 data bytes"),
                           ("   0.010700 1  7f2             Rx   d 9 01 02 03 04 05 06 07 08", None)):
        (tmp_path / "more.asc").write_text("\n".join(lines[:at] + [extra] + lines[at:]) + "\n")
        code = run_import(tmp_path, 'dbc = "vehicle.dbc"\n[sensors.speed]\nchannel = "Esp.VehSpd"\nunit = "km/h"\n',
                          tmp_path / "more.asc")
        err = capsys.readouterr().err
        if message is None:
            assert code == 0, (extra, err)
        else:
            assert code == 2 and f"more.asc: line {at + 1}: {message}" in err, (extra, err)


def test_multiplexed_signals_are_sampled_only_in_their_frames(tmp_path):
    from cantools.database import Database
    from cantools.database.can import Message, Signal

    mux = Signal("Page", 0, 8, is_multiplexer=True)
    speed = Signal("Speed", 8, 16, multiplexer_ids=[0], multiplexer_signal="Page", unit="km/h")
    temp = Signal("Temp", 8, 16, multiplexer_ids=[1], multiplexer_signal="Page")
    cantools.database.dump_file(Database(messages=[Message(0x200, "Body", 3, [mux, speed, temp])]),
                                str(tmp_path / "body.dbc"))
    msg = cantools.database.load_file(str(tmp_path / "body.dbc")).get_message_by_name("Body")
    pages = [(0.0, {"Page": 0, "Speed": 36}), (0.05, {"Page": 1, "Temp": 8}), (0.1, {"Page": 0, "Speed": 72})]
    write_can_log(tmp_path / "body.asc", cantools.database.load_file(str(tmp_path / "body.dbc")),
                  [(t, "Body", msg.encode(v)) for t, v in pages], can.ASCWriter)
    imap = load_map({"dbc": str(tmp_path / "body.dbc"), "sensors": {
        "speed": {"channel": "Body.Speed", "unit": "km/h"}, "air_temperature": {"channel": "Body.Temp"}}})
    got = import_files([tmp_path / "body.asc"], imap).events
    assert got.column("sensor").to_pylist() == ["speed", "air_temperature", "speed"]
    np.testing.assert_allclose(got.column("t").to_numpy(), [0.0, 0.05, 0.1], atol=1e-6)
    np.testing.assert_allclose(got.column("value").to_numpy(), [10.0, 8.0, 20.0])


def test_one_id_on_two_buses_needs_its_can_channel(tmp_path, capsys):
    from cantools.database import Database
    from cantools.database.can import Message, Signal

    cantools.database.dump_file(Database(messages=[Message(0x300, "Esp", 2, [Signal("VehSpd", 0, 16, unit="km/h")])]),
                                str(tmp_path / "two.dbc"))
    msg = cantools.database.load_file(str(tmp_path / "two.dbc")).get_message_by_name("Esp")
    with can.BLFWriter(str(tmp_path / "two.blf")) as w:
        for i in range(4):  # the same id on CAN1 (python-can's channel 0) and on CAN2, meaning different things
            t0 = START.timestamp() + 0.1 * i
            w.on_message_received(can.Message(timestamp=t0, arbitration_id=0x300, is_extended_id=False,
                                              data=msg.encode({"VehSpd": 36}), channel=0))
            w.on_message_received(can.Message(timestamp=t0 + 0.01, arbitration_id=0x300, is_extended_id=False,
                                              data=msg.encode({"VehSpd": 999}), channel=1))
    entry = 'dbc = "two.dbc"\n[sensors.speed]\nchannel = "Esp.VehSpd"\nunit = "km/h"\n'
    assert run_import(tmp_path, entry, tmp_path / "two.blf") == 2
    assert "come from CAN channels 1, 2; say which one carries Esp with can_channel = N" in capsys.readouterr().err
    assert run_import(tmp_path, entry + "can_channel = 1\n", tmp_path / "two.blf") == 0
    assert pq.read_table(tmp_path / "ev.parquet").column("value").to_pylist() == [10.0] * 4

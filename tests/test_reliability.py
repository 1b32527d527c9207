"""Hostile input, faults and load: no hang, no lost or overwritten data, no silent corruption."""
import dataclasses
import math
import os
import pickle
import signal
import stat
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from naive import same_dynamic

import dbn
from streams import RoadFilter
from streams.cli import main

NAN = float("nan")


def assert_sane(f: RoadFilter):
    b = f._filter.belief
    assert np.all(np.isfinite(b)) and np.all(b >= 0) and abs(b.sum() - 1) < 1e-9


def same_filter(f: RoadFilter, snap: dict):
    np.testing.assert_array_equal(f._filter.state, snap["state"])
    assert same_dynamic(f._dyn, snap["dynamic"])
    assert len(f._history) == len(snap["history"])
    for (e, s, d), (e2, s2, d2) in zip(f._history, snap["history"]):
        assert e.t == e2.t and e.sensor == e2.sensor and same_dynamic(d, d2)
        np.testing.assert_array_equal(s, s2)


# -- the filter -----------------------------------------------------------------
def test_huge_time_steps_neither_hang_nor_corrupt():
    f = RoadFilter()
    with pytest.raises(ValueError, match="event time -1.7e\\+308 is outside"):
        f.update(-1.7e308, "air_temperature", 8)
    f.update(-1e10, "air_temperature", 8)
    f.update(1e10, "air_temperature", 8)  # 2e10 s in one step: the chains reach their stationary law
    assert_sane(f)
    model = dbn.road_model()
    k = model.filter()
    k.step(0.0, 0.0, "air_temperature", scores=[1, 0, 0, 0])
    assert k.step(1.7e308, 1.7e308, "camera", scores=[1e308] * 7) == 0  # finite, however large
    assert k.step(math.inf, 2e308, "camera", 3) == 4                     # not finite: refused
    assert abs(k.belief.sum() - 1) < 1e-9


def test_wild_speed_and_standstill_division():
    f = RoadFilter()
    with pytest.raises(ValueError, match="outside the valid range"):
        f.update(0.0, "speed", 1e308)
    f.update(0.0, "speed", 100.0)
    f.update(10.0, "speed", 0.0)
    f.update(10.5, "camera", 3)   # due 6.3 m on, at a standstill: waits
    f.update(11.0, "speed", 0.0)
    p = f.predict(12.0)
    assert p.status == "ok" and f._dyn.pending == 1
    assert_sane(f)


def test_standstill_camera_frames_cost_the_same_per_frame():
    def run(n):
        f = RoadFilter()
        f.update(0.0, "speed", 0.0)
        start = time.perf_counter()
        for i in range(n):
            f.update(0.01 + i / 30, "camera", 3)
        return time.perf_counter() - start, f

    # the best of three runs of each size: a shared machine's pauses slow single runs by several times
    small = min(run(2000)[0] for _ in range(3))
    large, f = min((run(8000) for _ in range(3)), key=lambda r: r[0])
    assert f._dyn.pending == 8000
    assert large < 8 * small  # linear (4x) with room for noise, not quadratic (16x)
    f.update(300.0, "speed", 20.0)
    f.predict(301.0)  # every frame falls due and is applied
    assert f._dyn.pending == 0
    assert_sane(f)


def test_update_many_with_only_invalid_readings_keeps_history():
    f = RoadFilter()
    f.update_many([0.0, 0.1], ["speed", "speed"], [10.0, 10.0])
    snap = f.snapshot()
    posts = f.update_many([0.2, 0.3, 0.4], ["speed"] * 3, [NAN] * 3)
    assert all(s.startswith("rejected: speed") for s in posts.status)
    np.testing.assert_array_equal(posts.t, [0.2, 0.3, 0.4])
    same_filter(f, snap)


def test_late_event_after_a_batch_ending_in_a_refused_reading():
    f = RoadFilter()
    f.update_many([0, 1, 2, 3], ["speed"] * 4, [10, 10, 10, NAN])
    p = f.update(1.8, "rcs_left", 30000)  # within the window of the latest valid event (2 s)
    assert p.status == "reordered: ok"
    g = RoadFilter()
    for t, s, v in [(0, "speed", 10), (1, "speed", 10), (1.8, "rcs_left", 30000), (2, "speed", 10)]:
        g.update(t, s, v)
    np.testing.assert_array_equal(f._filter.state, g._filter.state)


@pytest.mark.parametrize("call, message", [
    (lambda f: f.update(None, "speed", 1.0), "event time None is not a number"),
    (lambda f: f.update([1.0], "speed", 1.0), "is not a number"),
    (lambda f: f.update("1.0", "speed", 1.0), "event time '1.0' is not a number"),
    (lambda f: f.update(True, "speed", 1.0), "is not a number"),
    (lambda f: f.update(1.0, None, 1.0), "unknown sensor None"),
    (lambda f: f.update(1.0, ["camera"], 1.0), "unknown sensor"),
    (lambda f: f.update_many(1.0, ["speed"], [1.0]), "times must be a 1-d sequence"),
    (lambda f: f.update_many(["1.0"], ["speed"], [1.0]), "times must be a 1-d sequence"),
    (lambda f: f.update_many([1.0, 2.0], "speed", [1.0, 1.0]), "sensors must be a sequence"),
    (lambda f: f.update_many([1.0, 2.0], ["speed"], [1.0, 1.0]), "one entry per event"),
    (lambda f: f.update_bus(1.0, 0.0, 0.0, [60.0] * 4, 0.0, 0.0, 0.0), "torques needs 4 numbers"),
    (lambda f: f.update_bus(1.0, 0.0, [0.0] * 4, [60.0] * 4, 0.0, 1e300, 0.0), "ax 1e\\+300"),
    (lambda f: f.update_bus(1.0, 0.0, [0.0] * 5, [60.0] * 3, 0.0, 0.0, 0.0), "torques needs 4"),
    (lambda f: f.update(10 ** 400, "speed", 1.0), "event time \\(an integer of 1329 bits\\) is outside"),
    (lambda f: f.update(1.0, "speed", 10 ** 400), "speed: the speed \\(an integer of 1329 bits\\)"),
    (lambda f: f.update(1.0, "rcs_left", -10 ** 5000), "an integer of 16610 bits"),
    (lambda f: f.update_bus(1.0, 10 ** 400, [0.0] * 4, [60.0] * 4, 0.0, 0.0, 0.0),
     "steering 1000.*\\.\\.\\. is not a number a float can hold"),
    (lambda f: f.update_bus(1.0, 0.0, [0.0] * 4, [60.0] * 4, "0", 0.0, 0.0), "yaw_rate '0' is not a number"),
    (lambda f: f.update_bus(1.0, 0.0, ["1"] * 4, [60.0] * 4, 0.0, 0.0, 0.0), "torques \\['1', .* is not a number"),
])
def test_bad_calls_raise_value_error_and_change_nothing(call, message):
    f = RoadFilter()
    f.update(0.0, "speed", 10.0)
    f.update(0.2, "camera", 3)
    snap = f.snapshot()
    with pytest.raises(ValueError, match=message):
        call(f)
    same_filter(f, snap)


@pytest.mark.parametrize("kwargs, message", [
    (dict(reorder_window="x"), "reorder_window \\[s\\] 'x' is not a number"),
    (dict(reorder_window=math.inf), "is not finite"),
    (dict(reorder_window=1e6), "outside 0..60"),
    (dict(look_ahead=math.inf), "look_ahead \\[m\\] inf is not finite"),
    (dict(look_ahead=-1), "outside 0..1000"),
    (dict(model="road"), "model must be a dbn.DynamicNetwork"),
])
def test_bad_settings(kwargs, message):
    with pytest.raises(ValueError, match=message):
        RoadFilter(**kwargs)


def test_restore_refuses_broken_snapshots():
    f = RoadFilter()
    f.update(0.0, "speed", 10.0)
    snap = f.snapshot()
    for key in ("state", "dynamic", "model", "history", "config"):
        broken = dict(snap)
        del broken[key]
        with pytest.raises(ValueError, match=f"missing {key}"):
            RoadFilter.restore(broken)
    nan_state = dict(snap, state=np.full_like(snap["state"], np.nan))
    with pytest.raises(ValueError, match="belief must be finite, non-negative and sum to 1"):
        RoadFilter.restore(nan_state)
    with pytest.raises(ValueError, match="state is a list"):
        RoadFilter.restore(dict(snap, state=[0.0]))
    with pytest.raises(ValueError, match="not a RoadFilter snapshot"):
        RoadFilter.restore({"version": 1})
    with pytest.raises(ValueError, match="readers\\['camera'\\] is a int, not a Camera"):
        RoadFilter.restore(dict(snap, readers=dict(snap["readers"], camera=5)))
    with pytest.raises(ValueError, match="observer is a int, not a FrictionObserver or None"):
        RoadFilter.restore(dict(snap, observer=5))
    with pytest.raises(ValueError, match="state is float32, not float64"):
        RoadFilter.restore(dict(snap, state=snap["state"].astype(np.float32)))
    for bad in ({"last_t": math.nan}, {"speed": -1.0}, {"head": 5}):
        with pytest.raises(ValueError, match="dynamic .* is not a state the filter can be in"):
            RoadFilter.restore(dict(snap, dynamic=dataclasses.replace(snap["dynamic"], **bad)))
    g = RoadFilter.restore(pickle.loads(pickle.dumps(snap)))
    np.testing.assert_array_equal(g._filter.state, f._filter.state)


def test_late_beyond_window_rows_keep_their_own_time_and_short_numbers():
    f = RoadFilter()
    f.update(1e9, "speed", 10.0)
    p = f.update(-1e9, "speed", 10.0)
    assert p.t == -1e9 and len(p.status) < 120 and "2e+09 s before" in p.status


def test_observer_reset_is_reported_by_update_bus():
    f = RoadFilter()
    for i in range(3):
        f.update_bus(0.01 * i, 0.0, [50.0] * 4, [60.0] * 4, 0.0, 0.1, 0.0)
    f.observer.ukf.x[:] = np.nan  # what an overflow inside the model would leave
    p = f.update_bus(0.03, 0.0, [50.0] * 4, [60.0] * 4, 0.0, 0.1, 0.0)
    assert p.status.startswith("friction observer reset") and f.status.observer_resets == 1
    f.update_bus(0.04, 0.0, [50.0] * 4, [60.0] * 4, 0.0, 0.1, 0.0)
    assert np.all(np.isfinite(f.observer.ukf.x))
    assert_sane(f)


# -- files and the command line ----------------------------------------------
def write(path, **cols):
    pq.write_table(pa.table(cols), path)
    return path


GOOD = dict(t=[0.0, 0.1, 0.2, 0.3], sensor=["speed", "camera", "rcs_left", "air_temperature"],
            value=[10.0, 3.0, 30000.0, 4.0])


def one_line_error(args, capsys, code=2):
    got = main(args)
    err = capsys.readouterr().err
    assert got == code, err
    assert "Traceback" not in err and err.count("\n") == 1, err
    return err


def no_leftovers(folder: Path):
    return not [p for p in folder.iterdir() if p.name.endswith(".part")]


@pytest.mark.parametrize("args, message", [
    (["--every", "1e-20"], "--every must be at least 0.001 seconds"),
    (["--every", "inf"], "--every must be at least"),
    (["--every", "0.5", "--max-gap", "0"], "--max-gap must be > 0"),
])
def test_bad_replay_arguments(tmp_path, capsys, args, message):
    log = write(tmp_path / "log.parquet", **GOOD)
    assert message in one_line_error(["replay", str(log), "-o", str(tmp_path / "o.parquet"), *args], capsys)
    assert no_leftovers(tmp_path) and not (tmp_path / "o.parquet").exists()


def test_wild_times_give_a_bounded_grid(tmp_path):
    log = write(tmp_path / "log.parquet", t=[-1e9, 0.0, 0.5, 1.0, 1e9, NAN], sensor=["speed"] * 6,
                value=[10.0] * 6)
    out = tmp_path / "grid.parquet"
    assert main(["replay", str(log), "-o", str(out), "--every", "0.5", "-q"]) == 0
    t = pq.read_table(out).column("t").to_numpy()
    assert len(t) < 300 and t[0] == -1e9  # the pause gets no rows; the late wild event is rejected
    log = write(tmp_path / "nan.parquet", t=[NAN, 0.0, 1.0], sensor=["speed"] * 3, value=[10.0] * 3)
    assert main(["replay", str(log), "-o", str(out), "--every", "0.5", "-q"]) == 0
    np.testing.assert_array_equal(pq.read_table(out).column("t").to_numpy(), [0.0, 0.5, 1.0])


def test_null_and_empty_values(tmp_path):
    log = tmp_path / "log.parquet"
    pq.write_table(pa.table({"t": [0.0, 0.1, 0.2], "sensor": ["speed"] * 3,
                             "value": pa.nulls(3, pa.null())}), log)
    out = tmp_path / "o.parquet"
    assert main(["replay", str(log), "-o", str(out), "-q"]) == 0
    assert all(s.startswith("rejected") for s in pq.read_table(out).column("status").to_pylist())


def test_file_errors(tmp_path, capsys):
    out = tmp_path / "o.parquet"
    write(tmp_path / "log.parquet", **GOOD)  # a folder of logs replays into a folder, not a file
    assert "replay into a folder" in one_line_error(["replay", str(tmp_path), "-o", str(out)], capsys)
    big = write(tmp_path / "ns.parquet", t=pa.array([1_700_000_000_000_000_000] * 4, pa.int64()),
                sensor=GOOD["sensor"], value=GOOD["value"])
    assert "say their unit with --time-unit" in one_line_error(["replay", str(big), "-o", str(out)], capsys)
    assert main(["replay", str(big), "-o", str(out), "--time-unit", "ns", "-q"]) == 0
    assert pq.read_table(out).column("t").to_pylist() == [1.7e9] * 4
    nulls = write(tmp_path / "nulldrive.parquet", drive=["a", None, "a", "a"], **GOOD)
    assert "row 1: column 'drive' is empty" in one_line_error(["replay", str(nulls), "-o", str(out)], capsys)
    numbered = write(tmp_path / "intdrive.parquet", drive=[7, 7, 7, 7], **GOOD)  # as a fleet takes them
    assert main(["replay", str(numbered), "-o", str(out), "-q"]) == 0
    assert pq.read_table(out).column("drive").to_pylist() == ["7"] * 4
    # a damaged data page of the second row group
    damaged = tmp_path / "damaged.parquet"
    pq.write_table(pa.table({"t": np.arange(4000.0), "sensor": ["speed"] * 4000, "value": np.ones(4000)}),
                   damaged, row_group_size=2000, compression="NONE")
    meta = pq.ParquetFile(damaged).metadata
    start = meta.row_group(1).column(0).data_page_offset
    data = bytearray(damaged.read_bytes())
    data[start:start + 64] = b"\xff" * 64
    damaged.write_bytes(bytes(data))
    err = one_line_error(["replay", str(damaged), "-o", str(out), "-q"], capsys)
    assert "damaged" in err and "rows from 2000 on" in err
    # an Arrow IPC stream cut in the middle of a body
    stream = tmp_path / "cut.arrow"
    table = pa.table({"t": np.arange(50000.0), "sensor": ["speed"] * 50000, "value": np.ones(50000)})
    with pa.ipc.new_stream(stream, table.schema) as w:
        for b in table.to_batches(max_chunksize=10000):
            w.write_batch(b)
    stream.write_bytes(stream.read_bytes()[:len(stream.read_bytes()) // 2])
    assert "damaged" in one_line_error(["replay", str(stream), "-o", str(out), "-q"], capsys)
    assert no_leftovers(tmp_path)


def test_output_paths(tmp_path, capsys):
    log = write(tmp_path / "log.parquet", **GOOD)
    # a folder is a dataset's output, but not one that holds the input
    assert "is inside the output folder" in one_line_error(["replay", str(log), "-o", str(tmp_path)], capsys)
    (tmp_path / "d.parquet").mkdir()  # an existing folder, whatever its name, takes a dataset
    assert main(["replay", str(log), "-o", str(tmp_path / "d.parquet"), "-q"]) == 0
    assert [p.name for p in (tmp_path / "d.parquet").iterdir()] == ["drive=log"]
    assert "is not a folder" in one_line_error(["replay", str(log), "-o", str(log / "x.parquet")], capsys)
    assert "is the input" in one_line_error(["replay", str(log), "-o", str(log)], capsys)
    assert pq.read_table(log).num_rows == 4  # the input is untouched
    assert "cannot create a file" in one_line_error(["replay", str(log), "-o", "/proc/x.parquet"], capsys)
    assert no_leftovers(tmp_path)


def test_outputs_follow_the_umask(tmp_path):
    log = write(tmp_path / "log.parquet", **GOOD)
    old = os.umask(0o022)
    try:
        assert main(["replay", str(log), "-o", str(tmp_path / "o.parquet"), "-q"]) == 0
        assert main(["simulate", "--scenario", "rain", "-o", str(tmp_path / "s.parquet")]) == 0
    finally:
        os.umask(old)
    for name in ("o.parquet", "s.parquet"):
        assert stat.S_IMODE((tmp_path / name).stat().st_mode) == 0o644


def test_stale_temporary_files_of_killed_runs_are_removed(tmp_path):
    log = write(tmp_path / "log.parquet", **GOOD)
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True,
                          text=True).stdout.strip()
    stale = tmp_path / f".o.parquet.{dead}.abcd1234.part"
    stale.write_bytes(b"half a file")
    live = tmp_path / f".o.parquet.{os.getppid()}.abcd1234.part"  # a process that still runs
    live.write_bytes(b"being written")
    assert main(["replay", str(log), "-o", str(tmp_path / "o.parquet"), "-q"]) == 0
    assert not stale.exists() and live.exists()


# -- faults injected into real processes -------------------------------------------
def big_log(path: Path, n=400_000):
    rng = np.random.default_rng(7)
    sensors = rng.choice(["speed", "camera", "rcs_left", "rcs_right"], n)
    values = np.where(sensors == "camera", rng.integers(0, 7, n), rng.uniform(5, 20, n))
    pq.write_table(pa.table({"t": np.arange(n) * 0.01, "sensor": sensors, "value": values}), path)
    return path


def roadbn(*args, **kw):
    return subprocess.Popen([sys.executable, "-m", "streams", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, **kw)


@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143), (signal.SIGHUP, 129)])
def test_signals_mid_replay_clean_up(tmp_path, sig, code):
    log = big_log(tmp_path / "log.parquet")
    out = tmp_path / "o.parquet"
    out.write_bytes(b"the previous output")
    proc = roadbn("replay", str(log), "-o", str(out), "-q")
    deadline = time.monotonic() + 120
    while not [p for p in tmp_path.iterdir() if p.name.endswith(".part")] and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(0.5)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == code, err
    assert "Traceback" not in err and err.count("\n") == 1, err
    assert out.read_bytes() == b"the previous output" and no_leftovers(tmp_path)


def test_full_disk_keeps_the_previous_output(tmp_path):
    import resource

    log = big_log(tmp_path / "log.parquet", n=100_000)
    out = tmp_path / "o.parquet"
    out.write_bytes(b"the previous output")

    def limit():
        resource.setrlimit(resource.RLIMIT_FSIZE, (200_000, 200_000))

    proc = roadbn("replay", str(log), "-o", str(out), "-q", preexec_fn=limit)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 1, err
    assert "cannot be written" in err and "Traceback" not in err and err.count("\n") == 1, err
    assert out.read_bytes() == b"the previous output" and no_leftovers(tmp_path)


def test_errors_in_an_interleaved_log_name_the_input_row(tmp_path, capsys):
    log = write(tmp_path / "log.parquet", drive=["a", "b", "a", "b"], t=[0.0, 0.0, 0.1, 0.1],
                sensor=["speed", "speed", "speed", "lidar"], value=[10.0] * 4)
    err = one_line_error(["replay", str(log), "-o", str(tmp_path / "o.parquet")], capsys)
    assert "row 3: unknown sensor 'lidar'" in err

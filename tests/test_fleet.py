"""Fleet replay: datasets in (files, folders, hive partitions, globs), a dataset partitioned by drive out,
drives in several processes, resume after a kill; every drive's rows those of replay_table on it alone."""
import logging
import os
import re
import signal
import subprocess
import sys
import time

import numpy as np
import pyarrow as pa
import pyarrow.dataset as ds
import pyarrow.parquet as pq
import pytest

from streams.cli import main
from streams.fleet import Piece, plan, replay_dataset
from streams.replay import LogError, replay_table
from streams.scenarios import simulate_drive
from tables import assert_same_rows


def short_drive(scenario, seed, drive, seconds=20.0):
    log = simulate_drive(scenario, seed=seed, observer_events=True, seconds=seconds).log
    return log.set_column(0, "drive", pa.array([drive] * log.num_rows))


@pytest.fixture(scope="module")
def fleet(tmp_path_factory):
    """A folder of logs: a file per drive, a file of two drives interleaved row by row, an integer drive id,
    and a hive partition whose files have no drive column."""
    root = tmp_path_factory.mktemp("fleet")
    logs = root / "logs"
    (logs / "more" / "drive=x 7").mkdir(parents=True)
    drives = {}
    for i, (sc, name) in enumerate((("rain", "r1"), ("winter", "w1"), ("test-track", "t1"))):
        drives[name] = short_drive(sc, i, name)
        pq.write_table(drives[name], logs / f"{name}.parquet", row_group_size=700)
    a, b = short_drive("rain", 11, "ia"), short_drive("dropouts", 12, "ib")
    both = pa.concat_tables([a, b])
    order = np.argsort(np.concatenate([np.arange(a.num_rows), np.arange(b.num_rows)]), kind="stable")
    pq.write_table(both.take(order), logs / "interleaved.parquet", row_group_size=500)
    drives["ia"], drives["ib"] = a, b
    n = short_drive("winter", 13, "17")
    pq.write_table(n.set_column(0, "drive", pa.array([17] * n.num_rows, pa.int64())), logs / "numbered.parquet")
    drives["17"] = n
    h = short_drive("rain", 14, "x 7")
    pq.write_table(h.drop_columns(["drive"]), logs / "more" / "drive=x 7" / "part.parquet")
    drives["x 7"] = h
    return root, logs, drives


def read_drive(out, drive):
    import urllib.parse

    return pq.read_table(out / f"drive={urllib.parse.quote(drive, safe='')}" / "part-0.parquet")


def test_every_drive_equals_replay_table_on_it_alone_with_one_and_two_jobs(fleet, tmp_path):
    root, logs, drives = fleet
    for jobs in (1, 2):
        out = tmp_path / f"est{jobs}"
        counts = replay_dataset([logs], out, jobs=jobs, progress=False)
        assert counts["drives"] == len(drives) and counts["events"] == sum(t.num_rows for t in drives.values())
        for name, log in drives.items():
            alone = replay_table(log.set_column(0, "drive", pa.array([name] * log.num_rows)))
            assert_same_rows(read_drive(out, name), alone.drop_columns(["drive"]))
    whole = ds.dataset(tmp_path / "est2", format="parquet", partitioning="hive").to_table()
    assert sorted(set(whole.column("drive").to_pylist())) == sorted(drives)


def test_interleaved_drives_are_read_together_and_sorted_ones_apart():
    p = [Piece(f"f{i}", "parquet", 0) for i in range(4)]
    units = plan([(p[0], ["a"]), (p[1], ["a", "b"]), (p[2], ["c"]), (p[3], ["b"])])
    assert [(u.drives, [x.path for x in u.pieces]) for u in units] == [
        (["a", "b"], ["f0", "f1", "f3"]), (["c"], ["f2"])]


def test_resume_redoes_only_the_missing_drives(fleet, tmp_path):
    root, logs, drives = fleet
    out = tmp_path / "est"
    replay_dataset([logs / "r1.parquet", logs / "w1.parquet", logs / "t1.parquet"], out, jobs=1, progress=False)
    kept = (out / "drive=r1" / "part-0.parquet").stat().st_mtime_ns
    import shutil

    shutil.rmtree(out / "drive=w1")
    stale = out / ".drive=w1.999999999.tmp"  # left by a process that was killed
    stale.mkdir()
    (stale / "part-0.parquet").write_bytes(b"half")
    counts = replay_dataset([str(logs / "*1.parquet")], out, jobs=1, resume=True, progress=False)
    assert counts == {"drives": 1, "skipped": 2, "rows": counts["rows"], "events": drives["w1"].num_rows}
    assert (out / "drive=r1" / "part-0.parquet").stat().st_mtime_ns == kept
    assert not stale.exists()
    assert_same_rows(read_drive(out, "w1"), replay_table(drives["w1"]).drop_columns(["drive"]))


def test_resume_replays_a_drive_whose_file_is_damaged(fleet, tmp_path, caplog):
    """A damaged part-0 (a disk that filled, a copy cut short) had counted as done: the drive was never
    replayed again."""
    root, logs, drives = fleet
    out = tmp_path / "est"
    replay_dataset([logs / "r1.parquet", logs / "w1.parquet"], out, jobs=1, progress=False)
    (out / "drive=w1" / "part-0.parquet").write_bytes(b"PAR1 cut short")
    with caplog.at_level(logging.WARNING, logger="streams"):
        counts = replay_dataset([logs / "r1.parquet", logs / "w1.parquet"], out, jobs=1, resume=True, progress=False)
    assert counts["drives"] == 1 and counts["skipped"] == 1
    assert "drive=w1/part-0.parquet: not a Parquet file roadbn can read" in caplog.text
    assert "drive 'w1' is replayed again" in caplog.text
    assert_same_rows(read_drive(out, "w1"), replay_table(drives["w1"]).drop_columns(["drive"]))
    # a damaged drive that is not among the inputs is named, not said to be replayed
    (out / "drive=w1" / "part-0.parquet").write_bytes(b"PAR1 cut short")
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="streams"):
        replay_dataset([logs / "r1.parquet"], out, jobs=1, resume=True, progress=False)
    assert "drive 'w1' is not in the inputs and is left as it is" in caplog.text


def test_a_killed_replay_leaves_whole_drives_and_resumes(tmp_path):
    logs = tmp_path / "logs"
    logs.mkdir()
    for i in range(12):
        pq.write_table(short_drive("rain", 30 + i, f"d{i:02}", seconds=30.0), logs / f"d{i:02}.parquet")
    out = tmp_path / "est"
    cmd = [sys.executable, "-m", "streams", "replay", str(logs), "-o", str(out), "--jobs", "1", "-q"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and len(list(out.glob("drive=*"))) < 2:
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    written = sorted(out.glob("drive=*"))
    assert 2 <= len(written) < 12
    for folder in written:   # never a half-written drive
        assert pq.read_table(folder / "part-0.parquet").num_rows > 0
    assert main(["replay", str(logs), "-o", str(out), "--resume", "--jobs", "1", "-q"]) == 0
    assert len(list(out.glob("drive=*"))) == 12 and not list(out.glob(".drive=*"))


def test_dataset_errors(fleet, tmp_path, capsys):
    root, logs, _ = fleet
    assert main(["replay", str(logs), "-o", str(tmp_path / "est.parquet"), "-q"]) == 2
    assert "replay into a folder" in capsys.readouterr().err
    for out in ("est", "est.parquet"):   # named whatever the output
        assert main(["replay", str(tmp_path / "nothing*.parquet"), "-o", str(tmp_path / out), "-q"]) == 2
        assert "nothing*.parquet: no file matches" in capsys.readouterr().err
    assert main(["replay", str(logs / "r1.parquet"), "-o", str(tmp_path / "one.parquet"), "--jobs", "2"]) == 2
    assert "--jobs, --resume, --engine and --address are for a dataset folder" in capsys.readouterr().err
    os.makedirs(tmp_path / "empty")
    assert main(["replay", str(tmp_path / "empty"), "-o", str(tmp_path / "est"), "-q"]) == 2
    assert "a folder without Parquet or Arrow files" in capsys.readouterr().err


def test_a_file_with_bad_columns_stops_the_fleet_before_any_drive(tmp_path, capsys):
    """Each file's columns are checked as the replay of that file alone checks them, files of one drive
    whose column types cannot be joined are named (they had been named only when their drive was read,
    after the drives before it were written), and a drive id too long for a folder's name is named,
    all before any drive is replayed. Exit code 2 and no traceback."""
    good = {"t": [0.0, 1.0], "sensor": ["speed", "speed"], "value": [1.0, 2.0]}
    (tmp_path / "in").mkdir()
    pq.write_table(pa.table({"drive": ["x", "x"], **good}), tmp_path / "in" / "a.parquet")
    pq.write_table(pa.table({"drive": ["y", "y"], **good, "value": ["1", "2"]}), tmp_path / "in" / "b.parquet")
    assert main(["replay", str(tmp_path / "in"), "-o", str(tmp_path / "est"), "--jobs", "1", "-q"]) == 2
    assert capsys.readouterr().err.strip().endswith(
        f"{tmp_path / 'in' / 'b.parquet'}: column 'value' has type string; it must be float64 (nullable)")
    assert not (tmp_path / "est").exists()
    stamps = pa.array([0, 1], pa.timestamp("s"))
    pq.write_table(pa.table({"drive": ["w", "w"], **good}), tmp_path / "in" / "0.parquet")  # replayed first
    pq.write_table(pa.table({"drive": ["x", "x"], **good, "t": stamps}), tmp_path / "in" / "b.parquet")
    assert main(["replay", str(tmp_path / "in"), "-o", str(tmp_path / "est"), "--jobs", "1", "-q"]) == 2
    assert "b.parquet: column 't' has type timestamp[ms], but " in capsys.readouterr().err  # (Parquet's unit)
    assert not (tmp_path / "est").exists()
    (tmp_path / "in" / "0.parquet").unlink()
    (tmp_path / "in" / "b.parquet").unlink()
    pq.write_table(pa.table({"drive": ["é" * 60] * 2, **good}), tmp_path / "in" / "b.parquet")
    assert main(["replay", str(tmp_path / "in"), "-o", str(tmp_path / "est"), "--jobs", "1", "-q"]) == 2
    assert re.search(r"its folder's name, percent-encoded, would be 3\d\d bytes, more than the 255",
                     capsys.readouterr().err)   # 60 x 6 bytes and the temporary name's
    assert not list((tmp_path / "est").glob("*drive=*"))


def test_a_local_ray_cluster_gives_the_same_rows_and_the_same_fit(tmp_path):
    """50 drives on a local Ray cluster of two workers, row for row those of one local process; on the
    same cluster, `roadbn fit`'s EM over six of them gives the fit of one local process."""
    ray = pytest.importorskip("ray", reason="Ray is not installed (pip install 'roadbn[ray]')")
    from streams.fit import fit

    logs = tmp_path / "logs"
    logs.mkdir()
    base = short_drive("rain", 40, "x", seconds=8.0)
    n = base.num_rows
    table = pa.concat_tables([base.set_column(0, "drive", pa.array([f"car{i:02}"] * n)) for i in range(50)])
    pq.write_table(table, logs / "day.parquet", row_group_size=n)
    pq.write_table(table.slice(0, 6 * n), tmp_path / "six.parquet")  # six drives to fit
    local = replay_dataset([logs], tmp_path / "local", jobs=1, progress=False)
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, logging_level="ERROR")
    try:  # one cluster for both: the engines use a cluster already running and leave it running
        on_ray = replay_dataset([logs], tmp_path / "ray", jobs=2, engine="ray", progress=False)
        fits = [fit([tmp_path / "six.parquet"], iterations=2, rates=("segment_length",), engine=engine)
                for engine in ("ray", "local")]
        assert ray.is_initialized()
    finally:
        ray.shutdown()
    assert on_ray == local and local["drives"] == 50
    for i in range(50):
        assert_same_rows(read_drive(tmp_path / "ray", f"car{i:02}"), read_drive(tmp_path / "local", f"car{i:02}"))
    assert fits[0].log_posterior == fits[1].log_posterior and fits[0].drives == 6
    assert fits[0].config.digest() == fits[1].config.digest()


def test_the_spark_recipe(tmp_path, monkeypatch):
    """The README's recipe: replay_table as the function of Spark's groupBy("drive").applyInArrow."""
    pytest.importorskip("pyspark", reason="pyspark is not installed: the Spark recipe is not run")
    import shutil

    if shutil.which("java") is None:
        pytest.skip("no Java runtime: the Spark recipe is not run")
    from pyspark.sql import SparkSession

    from streams import Replayer

    monkeypatch.setenv("PYSPARK_PYTHON", sys.executable)  # Spark's Python workers: this environment's
    log = pa.concat_tables([short_drive("rain", 41, "a", 5.0), short_drive("winter", 42, "b", 5.0)])
    pq.write_table(log, tmp_path / "logs.parquet")
    spark = SparkSession.builder.master("local[2]").getOrCreate()
    try:
        replayer = Replayer(float32=True)

        def estimates(events: pa.Table) -> pa.Table:   # as in the README
            table = replayer(events)
            return table.set_column(3, "status", table.column("status").cast(pa.string()))

        kinds = {"string": "string", "double": "double", "float": "float"}
        schema = ", ".join(f"{f.name} {kinds.get(str(f.type), 'string')}" for f in replayer.schema)
        rows = (spark.read.parquet(str(tmp_path / "logs.parquet")).groupBy("drive")
                .applyInArrow(estimates, schema=schema).toArrow())
    finally:
        spark.stop()
    assert sorted(set(rows.column("drive").to_pylist())) == ["a", "b"]
    for d in ("a", "b"):
        got = rows.filter(pa.compute.equal(rows.column("drive"), d))
        want = replay_table(log.filter(pa.compute.equal(log.column("drive"), d)), float32=True)
        assert_same_rows(got, want.set_column(3, "status", want.column("status").cast(pa.string())))



def test_bus_datasets_run_the_observer_per_drive(tmp_path):
    logs, buses = tmp_path / "logs", tmp_path / "bus"
    logs.mkdir()
    buses.mkdir()
    want = {}
    for i, name in enumerate(("p", "q")):
        sim = simulate_drive("test-track", seed=50 + i, observer_events=False)
        log = sim.log.filter(pa.compute.less(sim.log.column("t"), 25.0))
        bus = sim.bus.filter(pa.compute.less(sim.bus.column("t"), 25.0))
        log = log.set_column(0, "drive", pa.array([name] * log.num_rows))
        bus = bus.set_column(0, "drive", pa.array([name] * bus.num_rows))
        pq.write_table(log, logs / f"{name}.parquet")
        pq.write_table(bus, buses / f"{name}.parquet", row_group_size=1000)
        want[name] = replay_table(log, bus=bus)
    assert main(["replay", str(logs), "--bus", str(buses), "-o", str(tmp_path / "est"), "--jobs", "1", "-q"]) == 0
    for name, table in want.items():
        got = read_drive(tmp_path / "est", name)
        assert "friction_observer" in got.column("sensor").to_pylist()
        assert_same_rows(got, table.drop_columns(["drive"]))


def test_drive_folders_named_files_and_overlaps(fleet, tmp_path, capsys):
    root, logs, drives = fleet
    # a glob into a hive partition keeps the partition's drive
    counts = replay_dataset([str(logs / "more" / "*" / "*.parquet")], tmp_path / "a", jobs=1, progress=False)
    assert counts["drives"] == 1 and (tmp_path / "a" / "drive=x%207" / "part-0.parquet").exists()
    # two files of one name, neither with a drive id, would be one drive: refused
    for sub in ("one", "two"):
        (tmp_path / sub).mkdir()
        pq.write_table(drives["r1"].drop_columns(["drive"]), tmp_path / sub / "log.parquet")
    with pytest.raises(LogError, match="both would be drive 'log'"):
        replay_dataset([tmp_path / "one", tmp_path / "two"], tmp_path / "b", jobs=1, progress=False)
    # a file given twice is read once
    twice = replay_dataset([logs / "r1.parquet", str(logs / "r*.parquet")], tmp_path / "c", jobs=1, progress=False)
    assert twice["events"] == drives["r1"].num_rows
    # an output folder inside the inputs is refused
    with pytest.raises(LogError, match="the output folder is inside the input folder"):
        replay_dataset([tmp_path / "c"], tmp_path / "c" / "x", jobs=1, progress=False)
    # resuming with other settings is refused
    for other in ({"float32": True}, {"smooth": "drive"}, {"every": 1.0}):
        with pytest.raises(LogError, match="computed with another configuration, other columns, other smoothing or "
                                           "other rows"):
            replay_dataset([logs / "r1.parquet", logs / "w1.parquet"], tmp_path / "c", jobs=1, resume=True,
                           progress=False, **other)


def test_a_log_without_drive_ids_in_memory():
    log = short_drive("rain", 60, "x", seconds=5.0).drop_columns(["drive"])
    est = replay_table(log)
    assert est.num_rows == log.num_rows and set(est.column("drive").to_pylist()) == {""}


def test_evaluate_reads_a_dataset_folder(fleet, tmp_path):
    from streams.evaluation import evaluate

    root, logs, drives = fleet
    replay_dataset([logs / "r1.parquet", logs / "numbered.parquet"], tmp_path / "est", jobs=1, progress=False)
    truth = pa.table({"drive": ["r1", "17"], "t": [5.0, 5.0], "W": ["wet", "dry"]})
    ev = evaluate(tmp_path / "est", truth)
    assert set(ev.drives) == {"r1", "17"} and ev.pooled["samples"] == 2


def test_arrow_ipc_files_and_streams(tmp_path):
    logs = tmp_path / "logs"
    logs.mkdir()
    a, b = short_drive("rain", 70, "f", 5.0), short_drive("winter", 71, "s", 5.0)
    with pa.ipc.new_file(logs / "f.arrow", a.schema) as w:
        w.write_table(a)
    with pa.ipc.new_stream(logs / "s.arrow", b.schema) as w:
        w.write_table(b)
    replay_dataset([logs], tmp_path / "est", jobs=1, progress=False)
    for log in (a, b):
        name = log.column("drive")[0].as_py()
        assert_same_rows(read_drive(tmp_path / "est", name), replay_table(log).drop_columns(["drive"]))


def test_a_full_disk_leaves_no_half_drive(fleet, tmp_path, monkeypatch, capsys):
    """The disk fills up while the third drive is written: exit 1, the drives before it whole, no trace of
    the third, and --resume finishes the job once there is room."""
    import errno

    import streams.fleet as fleet_module

    root, logs, drives = fleet
    inputs = [logs / "r1.parquet", logs / "w1.parquet", logs / "t1.parquet"]
    real = fleet_module.pq.write_table
    calls = []

    def full(table, where, **kw):
        calls.append(where)
        if len(calls) == 3:
            real(table.slice(0, 10), where, **kw)  # part of the file reaches the disk, then it is full
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(table, where, **kw)

    monkeypatch.setattr(fleet_module.pq, "write_table", full)
    out = tmp_path / "est"
    assert main(["replay", *map(str, inputs), "-o", str(out), "--jobs", "1", "-q"]) == 1
    err = capsys.readouterr().err
    assert "cannot be written (No space left on device)" in err and len(err.splitlines()) == 1
    assert sorted(p.name for p in out.iterdir()) == ["drive=r1", "drive=w1"]  # no temporary folder either
    monkeypatch.setattr(fleet_module.pq, "write_table", real)
    assert main(["replay", *map(str, inputs), "-o", str(out), "--jobs", "1", "--resume", "-q"]) == 0
    assert_same_rows(read_drive(out, "t1"), replay_table(drives["t1"]).drop_columns(["drive"]))


def test_version_and_verbosity(fleet, tmp_path, capsys):
    from streams import __version__

    with pytest.raises(SystemExit) as done:
        main(["--version"])
    assert done.value.code == 0 and capsys.readouterr().out.strip() == f"roadbn {__version__}"
    root, logs, _ = fleet
    assert main(["replay", str(logs / "r1.parquet"), "-o", str(tmp_path / "est"), "--jobs", "1", "-v"]) == 0
    err = capsys.readouterr().err
    assert "roadbn: 1 drives replayed into" in err
    assert main(["replay", str(logs / "r1.parquet"), "-o", str(tmp_path / "est2"), "--jobs", "1", "-q"]) == 0
    assert capsys.readouterr().err == ""


def test_inputs_given_as_a_generator_are_all_replayed(fleet, tmp_path):
    """``replay_dataset`` reads its inputs once: a generator of paths replays every drive (it had been used
    up by the first check, and nothing was replayed)."""
    _, logs, drives = fleet
    counts = replay_dataset((p for p in [logs / "r1.parquet", logs / "w1.parquet"]), tmp_path / "est", jobs=1,
                            progress=False)
    assert counts["drives"] == 2
    assert_same_rows(read_drive(tmp_path / "est", "w1"), replay_table(drives["w1"]).drop_columns(["drive"]))

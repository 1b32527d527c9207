"""Replay of event logs, against the streaming API, and its errors."""
import logging

import numpy as np
import pyarrow as pa
import pyarrow.ipc as ipc
import pyarrow.parquet as pq
import pytest

from streams import RoadFilter
from streams.cli import main
from streams.filter import apply_event
from streams.replay import ESTIMATE_SCHEMA, LogError, replay
from streams.statuses import split_status
from tables import assert_same_rows

SEED = 1414


def make_log(rng, n=400, drives=("a", "b")):
    rows = []
    t = {d: 0.0 for d in drives}
    for _ in range(n):
        d = str(rng.choice(drives))
        t[d] += float(rng.exponential(0.04))
        sensor = str(rng.choice(["camera", "rcs_left", "rcs_right", "air_temperature", "friction_observer",
                                 "speed"]))
        value = {"camera": float(rng.integers(7)), "rcs_left": float(rng.integers(65536)),
                 "rcs_right": float(rng.integers(65536)), "air_temperature": float(rng.normal(5, 4)),
                 "friction_observer": float(rng.uniform(0.1, 1.1)), "speed": float(rng.uniform(5, 20))}[sensor]
        scores = None
        if sensor == "camera" and rng.random() < 0.3:
            scores, value = rng.dirichlet(np.ones(7)).tolist(), None
        rows.append((d, t[d], sensor, value, scores))
    rows.append(("a", t["a"] + 0.1, "rcs_left", float("nan"), None))  # an unusable reading
    return rows


def row_of(drive, sensor, post):
    lo, hi = post.mu_interval(0.9)
    return (drive, post.t, sensor, *split_status(post.status), *post.R, *post.W, *post.T, *post.P, *post.mu,
            post.mu_mean, lo, hi, post.log_evidence)


def write_log(path, rows, fmt="parquet"):
    table = pa.table({"drive": [r[0] for r in rows], "t": [r[1] for r in rows],
                      "sensor": pa.array([r[2] for r in rows]).dictionary_encode(),
                      "value": pa.array([r[3] for r in rows], type=pa.float64()),
                      "scores": pa.array([r[4] for r in rows], type=pa.list_(pa.float32()))})
    if fmt == "parquet":
        pq.write_table(table, path, row_group_size=97)
    else:
        with ipc.new_file(path, table.schema) as w:
            for batch in table.to_batches(max_chunksize=97):
                w.write_batch(batch)
    return path


@pytest.mark.parametrize("fmt", ["parquet", "arrow"])
def test_streaming_equals_replay(tmp_path, fmt):
    rows = make_log(np.random.default_rng(SEED))
    log = write_log(tmp_path / f"log.{fmt}", rows, fmt)
    out = tmp_path / "est.parquet"
    assert replay(log, out, progress=False) == len(rows)
    table = pq.read_table(out)
    assert table.schema.equals(ESTIMATE_SCHEMA)
    filters = {}
    expected = {}
    for d, t, sensor, value, scores in rows:
        f = filters.setdefault(d, RoadFilter())
        sc = None if scores is None else np.asarray(scores, dtype=np.float32).astype(np.float64)
        expected.setdefault(d, []).append(row_of(d, sensor, apply_event(f, t, sensor, value, sc)))
    got = list(zip(*[table.column(c).to_pylist() for c in table.column_names]))
    # the drives come out one after another, in order of first appearance, each in input order
    flat = [row for d in dict.fromkeys(r[0] for r in rows) for row in expected[d]]
    assert len(got) == len(flat)
    for g, e in zip(got, flat):
        assert g[:5] == e[:5]
        np.testing.assert_array_equal(np.array(g[5:], dtype=float), np.array(e[5:], dtype=float))
    last = [g for g in got if g[0] == "a"][-1]
    assert last[3] == "rejected" and last[4].startswith("rcs_left: the level nan is not finite")


def test_late_events_get_the_statuses_update_gives_them(tmp_path):
    """Events that arrive late (inside the reorder window, and one beyond it) in a replayed log: each row's
    status and detail are those ``update`` gives the same event in the same arrival order (reordered, with
    what it then was: a deferred frame's odometer too; rejected, with why)."""
    rows = [r for r in make_log(np.random.default_rng(SEED + 7), n=300, drives=("a",)) if r[4] is None]
    rng = np.random.default_rng(SEED + 8)
    late = sorted(rng.choice(np.arange(20, len(rows) - 10), 25, replace=False).tolist())
    arrival = list(rows)
    for i in reversed(late):  # each arrives a few events (well inside the 0.5 s window) after its time
        arrival.insert(i + int(rng.integers(2, 6)), arrival.pop(i))
    arrival.insert(len(arrival) - 2, ("a", arrival[-1][1] - 2.0, "rcs_left", 900.0, None))  # 2 s late: refused
    out = tmp_path / "est.parquet"
    replay(write_log(tmp_path / "log.parquet", arrival), out, progress=False)
    table = pq.read_table(out)
    f = RoadFilter()
    want = [split_status(apply_event(f, t, s, v, None).status) for _, t, s, v, _ in arrival]
    got = list(zip(table.column("status").to_pylist(), table.column("detail").to_pylist()))
    assert got == want
    kinds = {w[0] for w in want}
    assert {"reordered", "rejected", "deferred"} <= kinds
    assert any(w[0] == "reordered" and w[1] and w[1].startswith("deferred by the look-ahead") for w in want)


def test_drives_are_independent(tmp_path):
    rows = make_log(np.random.default_rng(SEED + 1), drives=("a", "b"))
    both = tmp_path / "both.parquet"
    replay(write_log(tmp_path / "log.parquet", rows), both, progress=False)
    only_b = [r for r in rows if r[0] == "b"]
    alone = tmp_path / "b.parquet"
    replay(write_log(tmp_path / "b_log.parquet", only_b), alone, progress=False)
    t_both = pq.read_table(both).filter(pa.compute.equal(pq.read_table(both).column("drive"), "b"))
    t_alone = pq.read_table(alone)
    for c in ("p_W_wet", "p_R_cobblestone", "mu_mean"):
        np.testing.assert_array_equal(t_both.column(c).to_numpy(), t_alone.column(c).to_numpy())


def test_every_writes_a_time_grid(tmp_path):
    rows = [("", 0.1 * i, "speed" if i % 2 else "rcs_left", 10.0 if i % 2 else 30000.0, None) for i in range(50)]
    out = tmp_path / "grid.parquet"
    replay(write_log(tmp_path / "log.parquet", rows), out, every=0.5, progress=False)
    t = pq.read_table(out).column("t").to_numpy()
    np.testing.assert_allclose(np.diff(t), 0.5, atol=1e-9)
    assert set(pq.read_table(out).column("sensor").to_pylist()) == {"grid"}


def test_a_grid_says_how_many_events_were_rejected(tmp_path, caplog):
    """A grid row carries no status: a drive whose events were refused says so on stderr."""
    rows = [("d", 1e9 if i == 0 else 0.1 * i, "rcs_left", 30000.0, None) for i in range(20)]
    with caplog.at_level(logging.WARNING, logger="streams"):  # (a command run before may have set it quieter)
        replay(write_log(tmp_path / "log.parquet", rows), tmp_path / "grid.parquet", every=0.5, progress=False)
    assert "drive 'd': 19 of its events were rejected; the grid rows do not show them" in caplog.text


def cli_error(args, capsys):
    code = main(args)
    err = capsys.readouterr().err
    assert code == 2 and "Traceback" not in err and err.count("\n") == 1
    return err


def test_cli_errors_name_the_column_or_row_and_leave_no_output(tmp_path, capsys):
    out = tmp_path / "est.parquet"
    good = {"t": [0.0, 0.1, 0.2], "sensor": ["speed", "camera", "rcs_left"], "value": [10.0, 3.0, 1.0]}

    def table(**change):
        cols = {**good, **change}
        return pa.table({k: v for k, v in cols.items() if v is not None})

    cases = [
        (table(value=None), "column 'value' is missing"),
        (table(t=["0", "1", "2"]), "column 't' has type string"),
        (table(sensor=["speed", "lidar", "camera"]), "row 1: unknown sensor 'lidar' in column 'sensor'"),
        (table(value=["a", "b", "c"]), "column 'value' has type string"),
    ]
    for i, (tab, message) in enumerate(cases):
        log = tmp_path / f"bad{i}.parquet"
        pq.write_table(tab, log)
        assert message in cli_error(["replay", str(log), "-o", str(out)], capsys)
        assert not out.exists() and not list(tmp_path.glob(".est.parquet.*"))
    text = tmp_path / "notes.parquet"
    text.write_text("not a table\n")
    assert "not a Parquet or Arrow IPC file" in cli_error(["replay", str(text), "-o", str(out)], capsys)
    assert not out.exists()
    log = tmp_path / "ok.parquet"
    pq.write_table(table(), log)
    assert "must end in .parquet or .arrow" in cli_error(["replay", str(log), "-o", str(tmp_path / "x.csv")],
                                                         capsys)
    assert main(["replay", str(log), "-o", str(out), "-q"]) == 0
    assert pq.read_table(out).num_rows == 3


def test_replay_table_is_the_file_replay_in_memory(tmp_path):
    """The unit every engine calls: the same rows as the file replay, for a log of several drives (interleaved)
    with a bus table; its settings bound once in a Replayer, which pickles."""
    import pickle

    from streams.replay import Replayer, replay_table
    from streams.scenarios import simulate_drive

    sim = simulate_drive("rain", seed=4, observer_events=False)
    n = sim.log.num_rows // 2
    log = pa.concat_tables([sim.log.slice(0, n), sim.log.slice(n).set_column(0, "drive", pa.array(["b"] * (
        sim.log.num_rows - n)))])
    bus = pa.concat_tables([sim.bus, sim.bus.set_column(0, "drive", pa.array(["b"] * sim.bus.num_rows))])
    log = log.take(np.argsort(np.tile([0, 1], log.num_rows)[:log.num_rows], kind="stable"))  # interleave
    pq.write_table(log, tmp_path / "log.parquet")
    pq.write_table(bus, tmp_path / "bus.parquet")
    replay(tmp_path / "log.parquet", tmp_path / "est.parquet", bus=tmp_path / "bus.parquet", progress=False)
    from_file = pq.read_table(tmp_path / "est.parquet")
    in_memory = replay_table(log, bus=bus)
    assert_same_rows(in_memory, from_file, metadata=True)
    assert set(in_memory.column("drive").to_pylist()) == {sim.log.column("drive")[0].as_py(), "b"}
    worker = pickle.loads(pickle.dumps(Replayer()))
    assert_same_rows(worker(log, bus=bus), in_memory, metadata=True)


def test_estimate_table_version_two(tmp_path):
    from streams import __version__
    from streams.config import load_config
    from streams.replay import VALUE_COLUMNS, parse_columns, replay_table
    from streams.statuses import STATUSES

    rows = make_log(np.random.default_rng(SEED + 2), n=200, drives=("a",))
    log = pq.read_table(write_log(tmp_path / "log.parquet", rows))
    full = replay_table(log)
    meta = full.schema.metadata
    assert meta[b"roadbn.version"].decode() == __version__ and meta[b"roadbn.schema"] == b"2"
    assert meta[b"roadbn.config"].decode() == load_config(None).digest()
    assert full.schema.field("status").type == pa.dictionary(pa.int8(), pa.string())
    assert set(full.column("status").to_pylist()) <= set(STATUSES)
    # each row's own input time, a rejected row's too
    np.testing.assert_array_equal(full.column("t").to_numpy(), [r[1] for r in rows])
    rejected = full.filter(pa.compute.equal(full.column("status"), "rejected"))
    assert rejected.num_rows == 1 and rejected.column("detail")[0].as_py().startswith("rcs_left: the level nan")
    assert full.filter(pa.compute.equal(full.column("status"), "ok")).column("detail").null_count > 0
    small = replay_table(log, float32=True, columns="W,mu_stats,p_R_asphalt")
    assert small.column_names == ["drive", "t", "sensor", "status", "detail", "p_R_asphalt", "p_W_dry", "p_W_wet",
                                  "p_W_snow", "mu_mean", "mu_lo90", "mu_hi90"]
    assert all(small.schema.field(c).type == pa.float32() for c in small.column_names[5:])
    for c in small.column_names[5:]:
        np.testing.assert_array_equal(small.column(c).to_numpy(), full.column(c).to_numpy().astype(np.float32))
    assert parse_columns(["log_evidence", "R"]) == ("p_R_asphalt", "p_R_concrete", "p_R_cobblestone", "log_evidence")
    assert parse_columns("mu")[0] == "p_mu_1" and len(VALUE_COLUMNS) == 24
    with pytest.raises(LogError, match="unknown column 'p_W_slush'"):
        replay_table(log, columns="p_W_slush")


@pytest.mark.parametrize("text, status, detail", [
    ("ok", "ok", None),
    ("rejected: rcs_left: the level nan is not finite", "rejected", "rcs_left: the level nan is not finite"),
    ("deferred by the look-ahead to odometer 7.01 m", "deferred", "odometer 7.01 m"),
    ("applied at once: no speed known for the look-ahead", "applied_at_once", "no speed known for the look-ahead"),
    ("reordered: ok", "reordered", None),
    ("reordered: deferred by the look-ahead to odometer 3.00 m", "reordered",
     "deferred by the look-ahead to odometer 3.00 m"),
])
def test_statuses_split_into_code_and_detail(text, status, detail):
    from streams.statuses import Statuses

    assert split_status(text) == (status, detail)
    kept = Statuses.of(["ok", text])  # kept as code and detail, read back as the same text
    assert kept[1] == text and kept == ["ok", text] and list(kept[[1]]) == [text]


LEAN = """
import sys
import pyarrow.parquet as pq
if sys.argv[3] == "command":  # the program's own process, as streams.cli.run has it
    from streams.cli import main
    assert main(["replay", "-q", sys.argv[1], "-o", sys.argv[2]], own_process=True) == 0
elif sys.argv[3] == "worker":  # a local pool's worker at its start, then a drive
    from streams.fleet import _init_pool_worker, _WORKER
    _init_pool_worker({})
    pq.write_table(_WORKER["replayer"](pq.read_table(sys.argv[1])), sys.argv[2])
else:  # main() called by a Python program, whose process is not the replay's own
    from streams.cli import main
    assert main(["replay", "-q", sys.argv[1], "-o", sys.argv[2]]) == 0
left_out = [m for m in ("pandas", "scipy.linalg") if m in sys.modules]
import pandas, scipy.linalg  # still there for whoever asks later
from dbn import road_model
dense = road_model().dense_transition(0.1, 1.0, at=(0.0, 0.1))
print(",".join(left_out) or "-", pq.read_table(sys.argv[2]).to_pandas().shape[0], dense.shape)
"""


@pytest.mark.parametrize("process, lean", [("command", True), ("worker", True), ("caller", False)])
def test_a_replay_process_leaves_out_pandas_and_scipy_linalg(tmp_path, process, lean):
    """The ``roadbn replay`` program and its local workers do not import pandas (pyarrow's check for its
    types) nor scipy.linalg (numba's for BLAS), which cost a replay process 46 MB; both can still be
    imported, and the rows are those of a replay in a process that has them. A Python program that calls
    ``main`` keeps both."""
    import subprocess
    import sys

    pytest.importorskip("pandas")  # the reference replay's process has pandas

    from streams.replay import replay as replay_here

    log = write_log(tmp_path / "log.parquet", make_log(np.random.default_rng(SEED)))
    out = tmp_path / "est.parquet"
    proc = subprocess.run([sys.executable, "-c", LEAN, str(log), str(out), process], capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    left_out, rows, _ = proc.stdout.splitlines()[-1].split(maxsplit=2)
    assert left_out == ("-" if lean else "pandas,scipy.linalg")
    assert int(rows) == pq.read_metadata(out).num_rows == 401
    replay_here(log, tmp_path / "here.parquet", progress=False)
    there, here = pq.read_table(out), pq.read_table(tmp_path / "here.parquet")
    assert there.drop_columns(["log_evidence"]).equals(here.drop_columns(["log_evidence"]))
    np.testing.assert_array_equal(there["log_evidence"], here["log_evidence"])  # NaN where rejected


def test_detail_column_writes_odometers_as_python_does():
    """The deferred frames' odometers are written in bulk; each must read as Python's own ``f"{v:.2f}"``
    (ties, values next to a half, negatives, -0.0, values beyond 2^40 included), beside other details."""
    from streams.replay import _detail_column
    from streams.statuses import Statuses

    rng = np.random.default_rng(SEED + 9)
    x = np.concatenate([rng.uniform(0, 5e4, 3000), rng.uniform(-10, 10, 500), np.round(rng.uniform(0, 1e3, 500), 3),
                        np.arange(0, 20, 0.005), [0.125, 0.375, 2.675, 1.005, 0.0, -0.0, -0.001, 0.005, 2.0 ** 40,
                                                  1e15, -3e14, 7.0149999999999997, 999.995]])
    status = Statuses.ok(len(x) + 2)
    status.code[:len(x)], status.due[:len(x)] = 1, x   # deferred frames, their details kept as numbers
    status[len(x)] = "rejected: rcs_left: the level nan is not finite"
    got = _detail_column(status).to_pylist()
    assert got[:len(x)] == [f"odometer {v:.2f} m" for v in x.tolist()]
    assert got[len(x):] == ["rcs_left: the level nan is not finite", None]
    assert [split_status(t)[1] for t in status] == got

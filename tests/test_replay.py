"""Replay of event logs, against the streaming API, and its errors."""
import numpy as np
import pyarrow as pa
import pyarrow.ipc as ipc
import pyarrow.parquet as pq
import pytest

from streams import RoadFilter
from streams.cli import main
from streams.filter import apply_event
from streams.replay import ESTIMATE_SCHEMA, replay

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
    return (drive, post.t, sensor, post.status, *post.R, *post.W, *post.T, *post.P, *post.mu,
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
        assert g[:4] == e[:4]
        np.testing.assert_array_equal(np.array(g[4:], dtype=float), np.array(e[4:], dtype=float))
    assert [g for g in got if g[0] == "a"][-1][3].startswith("rejected: rcs_left: the level nan is not finite")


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

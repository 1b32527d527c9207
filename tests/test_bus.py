"""Bus tables in replay: the friction observer inside, equal to streaming through update_bus, and bad input."""
import logging
import math

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
import pytest

from streams import RoadFilter
from streams.bus import SIGNALS, WHEELS
from streams.cli import main
from streams.config import load_config
from streams.replay import LogError, replay
from streams.statuses import split_status
from streams.scenarios import simulate_drive

PROBS = [f"p_R_{s}" for s in ("asphalt", "concrete", "cobblestone")] + [f"p_W_{s}" for s in ("dry", "wet", "snow")] \
    + [f"p_mu_{i}" for i in range(1, 9)]


@pytest.fixture(scope="module")
def drive():
    """The first 25 s of the test track (braking at 12 s): events without observer rows, and the bus."""
    sim = simulate_drive("test-track", seed=21, drive="track", observer_events=False)
    cut = lambda table: table.filter(pc.less(table.column("t"), 25.0))  # noqa: E731
    return cut(sim.log), cut(sim.bus)


def streamed(log: pa.Table, bus: pa.Table, config=None):
    """Events and bus samples through one RoadFilter in time order (an event before a bus sample at
    its time): the posterior of every event, and of every bus sample by its time."""
    f = RoadFilter(config=config)
    ev, samples = log.to_pylist(), bus.to_pylist()
    i = j = 0
    events, by_time = [], {}
    while i < len(ev) or j < len(samples):
        if j == len(samples) or (i < len(ev) and ev[i]["t"] <= samples[j]["t"]):
            e = ev[i]
            i += 1
            events.append(f.update(e["t"], e["sensor"], e["value"] if e["scores"] is None else None, e["scores"]))
        else:
            b = samples[j]
            j += 1
            by_time[b["t"]] = f.update_bus(b["t"], b["steering"], [b[f"torque_{w}"] for w in WHEELS],
                                           [b[f"omega_{w}"] for w in WHEELS], b["yaw_rate"], b["ax"], b["ay"],
                                           b.get("speed"))
    return events, by_time, f


@pytest.mark.parametrize("gnss", [False, True])
def test_replay_with_a_bus_table_equals_update_bus(drive, tmp_path, gnss):
    log, bus = drive
    if gnss:   # a speed over ground, missing on every fifth sample
        v = (bus.column("omega_rl").to_numpy() + bus.column("omega_rr").to_numpy()) * 0.158
        bus = bus.append_column("speed", pa.array(v, mask=np.arange(len(v)) % 5 == 0))
    pq.write_table(log, tmp_path / "log.parquet")
    pq.write_table(bus, tmp_path / "bus.parquet")
    n = replay(tmp_path / "log.parquet", tmp_path / "est.parquet", bus=tmp_path / "bus.parquet", progress=False)
    est = pq.read_table(tmp_path / "est.parquet")
    assert n == est.num_rows
    fo = est.filter(pc.equal(est.column("sensor"), "friction_observer"))
    assert fo.num_rows > 100   # the braking at 12 s excites the observer
    assert est.num_rows == log.num_rows + fo.num_rows   # silent bus samples write no row
    events, by_time, f = streamed(log, bus)
    k = 0
    for row in est.to_pylist():
        post = by_time[row["t"]] if row["sensor"] == "friction_observer" else events[k]
        k += row["sensor"] != "friction_observer"
        got = np.array([row[c] for c in PROBS])
        np.testing.assert_array_equal(got, np.concatenate([post.R, post.W, post.mu]))
        assert (row["status"], row["detail"]) == split_status(post.status)
    assert k == len(events)


def test_a_bus_sample_without_an_estimate_takes_no_slice(drive):
    """Before the braking the observer is silent: its samples change neither the filter's state nor its
    belief, but their time counts as the latest event's (a later event older than the window is refused)."""
    _, bus = drive
    f = RoadFilter()
    samples = bus.slice(0, 50).to_pylist()
    f.update(samples[0]["t"] - 0.02, "speed", 10.0)
    first = f.update(samples[0]["t"] - 0.01, "rcs_left", 30000)
    for b in samples:
        before = f._filter.state.copy()
        p = f.update_bus(b["t"], b["steering"], [b[f"torque_{w}"] for w in WHEELS],
                         [b[f"omega_{w}"] for w in WHEELS], b["yaw_rate"], b["ax"], b["ay"])
        assert p.status == "ok" and f.latest == b["t"]
        np.testing.assert_array_equal(f._filter.state, before)
        np.testing.assert_array_equal(p.W, first.W)
    late = f.update(f.latest - f.reorder_window - 0.01, "rcs_left", 1000)
    assert late.status.startswith("rejected: older than the reorder window")


def test_steering_wheel_angle_through_the_steering_ratio(drive, tmp_path):
    log, bus = drive
    ratio = 15.5
    wheel = bus.drop_columns(["steering"]).append_column("steering_wheel", pc.multiply(bus.column("steering"), ratio))
    pq.write_table(log, tmp_path / "log.parquet")
    pq.write_table(bus, tmp_path / "bus.parquet")
    pq.write_table(wheel, tmp_path / "wheel.parquet")
    (tmp_path / "car.toml").write_text(f"[vehicle]\nsteering_ratio = {ratio}\n")
    replay(tmp_path / "log.parquet", tmp_path / "a.parquet", bus=tmp_path / "bus.parquet", progress=False)
    replay(tmp_path / "log.parquet", tmp_path / "b.parquet", bus=tmp_path / "wheel.parquet", progress=False,
           config=tmp_path / "car.toml")
    a, b = pq.read_table(tmp_path / "a.parquet"), pq.read_table(tmp_path / "b.parquet")
    assert a.num_rows == b.num_rows
    np.testing.assert_allclose(np.array([a.column(c).to_numpy() for c in PROBS]),
                               np.array([b.column(c).to_numpy() for c in PROBS]), atol=1e-9)


def test_many_drives_one_observer_each(drive, tmp_path):
    log, bus = drive
    tables = {}
    for name, shift in (("x", 0.0), ("y", 1000.0)):
        tables[name] = tuple(t.set_column(t.schema.get_field_index("drive"), "drive", pa.array([name] * t.num_rows))
                             .set_column(t.schema.get_field_index("t"), "t", pc.add(t.column("t"), shift))
                             for t in (log, bus))
        pq.write_table(tables[name][0], tmp_path / f"log-{name}.parquet")
        pq.write_table(tables[name][1], tmp_path / f"bus-{name}.parquet")
        replay(tmp_path / f"log-{name}.parquet", tmp_path / f"est-{name}.parquet",
               bus=tmp_path / f"bus-{name}.parquet", progress=False)
    pq.write_table(pa.concat_tables([tables["x"][0], tables["y"][0]]), tmp_path / "log.parquet")
    # bus rows of the two drives interleaved: each drive's observer still sees only its own, in order
    both = pa.concat_tables([tables["x"][1], tables["y"][1]])
    pq.write_table(both.take(np.argsort(np.tile(np.arange(bus.num_rows), 2), kind="stable")), tmp_path / "bus.parquet")
    replay(tmp_path / "log.parquet", tmp_path / "est.parquet", bus=tmp_path / "bus.parquet", progress=False)
    together = pq.read_table(tmp_path / "est.parquet")
    apart = pa.concat_tables([pq.read_table(tmp_path / f"est-{n}.parquet") for n in "xy"])
    assert together.equals(apart)


def test_bus_drives_without_events_are_named_not_replayed(drive, tmp_path, caplog):
    log, bus = drive
    pq.write_table(log, tmp_path / "log.parquet")
    i = bus.schema.get_field_index("drive")
    other = bus.set_column(i, "drive", pa.array(["elsewhere"] * bus.num_rows))
    pq.write_table(other, tmp_path / "other.parquet")
    with pytest.raises(LogError, match="none of the bus table's drives \\(elsewhere\\) is a drive of the log"):
        replay(tmp_path / "log.parquet", tmp_path / "est.parquet", bus=tmp_path / "other.parquet", progress=False)
    assert not (tmp_path / "est.parquet").exists()
    pq.write_table(pa.concat_tables([bus, other]), tmp_path / "both.parquet")
    with caplog.at_level(logging.WARNING, logger="streams"):  # (a command run before may have set it quieter)
        replay(tmp_path / "log.parquet", tmp_path / "est.parquet", bus=tmp_path / "both.parquet", progress=False)
    assert pq.read_table(tmp_path / "est.parquet").column("drive").unique().to_pylist() == ["track"]
    assert "bus samples of 1 drive(s) without events are not replayed: elsewhere" in caplog.text
    # a fleet's replay, by the same rule
    from streams.fleet import replay_dataset

    with pytest.raises(LogError, match="none of the bus table's drives \\(elsewhere\\) is a drive of the events"):
        replay_dataset([tmp_path / "log.parquet"], tmp_path / "fleet", bus=tmp_path / "other.parquet", jobs=1,
                       progress=False)
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="streams"):
        replay_dataset([tmp_path / "log.parquet"], tmp_path / "fleet", bus=tmp_path / "both.parquet", jobs=1,
                       progress=False)
    assert "bus samples of 1 drive(s) without events are not replayed: elsewhere" in caplog.text


def test_bad_bus_samples_become_rejected_rows_and_the_observer_goes_on(drive, tmp_path):
    log, bus = drive
    cols = {name: bus.column(name).to_numpy().copy() for name in bus.column_names if name != "drive"}
    cols["omega_rl"][1300] = math.nan          # a NaN signal
    cols["ax"][1310] = 1e300                   # an overflowing one
    cols["t"][1320] = cols["t"][1300]          # time going backwards
    broken = pa.table({"drive": bus.column("drive"), **cols})
    pq.write_table(log, tmp_path / "log.parquet")
    pq.write_table(broken, tmp_path / "bus.parquet")
    replay(tmp_path / "log.parquet", tmp_path / "est.parquet", bus=tmp_path / "bus.parquet", progress=False)
    est = pq.read_table(tmp_path / "est.parquet")
    bad = est.filter(pc.equal(est.column("sensor"), "bus")).to_pylist()
    assert [r["status"] for r in bad] == ["rejected"] * 3
    assert [r["detail"] for r in bad] == [
        "bus row 1300: omega_rl nan must be finite and within +-3000",
        "bus row 1310: ax 1e+300 must be finite and within +-30",
        "bus row 1320: not after the previous sample (at 13 s, previous 13.19 s)"]
    assert [r["t"] for r in bad] == [cols["t"][1300], cols["t"][1310], cols["t"][1300]]
    fo = est.filter(pc.equal(est.column("sensor"), "friction_observer")).column("t").to_numpy()
    assert (fo > 13.3).sum() > 50   # the observer kept going after the bad samples


@pytest.mark.parametrize("change, message", [
    (lambda t: t.drop_columns(["yaw_rate"]), "bus column 'yaw_rate' is missing"),
    (lambda t: t.drop_columns(["steering"]), "bus column 'steering' is missing"),
    (lambda t: t.set_column(t.schema.get_field_index("ax"), "ax", pa.array(["1"] * t.num_rows)),
     "bus column 'ax' has type string; it must be a number"),
    (lambda t: t.set_column(t.schema.get_field_index("t"), "t", pa.array(["0"] * t.num_rows)),
     "bus column 't' has type string"),
])
def test_bus_tables_with_bad_columns_are_refused(drive, tmp_path, capsys, change, message):
    log, bus = drive
    pq.write_table(log, tmp_path / "log.parquet")
    pq.write_table(change(bus), tmp_path / "bus.parquet")
    out = tmp_path / "est.parquet"
    with pytest.raises(LogError, match=message):
        replay(tmp_path / "log.parquet", out, bus=tmp_path / "bus.parquet", progress=False)
    assert main(["replay", str(tmp_path / "log.parquet"), "--bus", str(tmp_path / "bus.parquet"), "-o", str(out),
                 "-q"]) == 2
    assert message in capsys.readouterr().err and not out.exists()


def test_a_bus_table_without_drive_ids_serves_one_drive_only(drive, tmp_path):
    log, bus = drive
    two = pa.concat_tables([log, log.set_column(0, "drive", pa.array(["other"] * log.num_rows))])
    pq.write_table(two, tmp_path / "log.parquet")
    pq.write_table(bus.drop_columns(["drive"]), tmp_path / "bus.parquet")
    with pytest.raises(LogError, match="the bus table has no 'drive' column, but the log has more than one drive"):
        replay(tmp_path / "log.parquet", tmp_path / "est.parquet", bus=tmp_path / "bus.parquet", progress=False)


def test_simulate_writes_the_bus_table_and_replay_runs_the_observer(tmp_path, capsys):
    log, bus, out = tmp_path / "log.parquet", tmp_path / "bus.parquet", tmp_path / "est.parquet"
    assert main(["simulate", "--scenario", "winter", "--seed", "4", "-o", str(log), "--bus", str(bus)]) == 0
    events = pq.read_table(log)
    assert "friction_observer" not in events.column("sensor").to_pylist()
    assert set(SIGNALS) <= set(pq.read_table(bus).column_names)
    assert main(["replay", str(log), "--bus", str(bus), "-o", str(out), "-q"]) == 0
    est = pq.read_table(out)
    assert est.filter(pc.equal(est.column("sensor"), "friction_observer")).num_rows > 100


def test_calibrate_refuses_a_bad_bus_table(drive, tmp_path, capsys):
    log, bus = drive
    pq.write_table(bus.drop_columns(["omega_rr"]), tmp_path / "bus.parquet")
    out = tmp_path / "car.toml"
    assert main(["calibrate", "--bus", str(tmp_path / "bus.parquet"), "-o", str(out)]) == 2
    assert "bus column 'omega_rr' is missing" in capsys.readouterr().err and not out.exists()
    pq.write_table(bus, tmp_path / "good.parquet")
    assert main(["calibrate", "--bus", str(tmp_path / "good.parquet"), "-o", str(out), "--mu", "3"]) == 2
    assert "--mu 3 must be within" in capsys.readouterr().err
    pq.write_table(bus.slice(1100, 30), tmp_path / "short.parquet")  # 0.3 s of braking: too little to go on
    assert main(["calibrate", "--bus", str(tmp_path / "short.parquet"), "-o", str(out)]) == 2
    assert "determine the slip stiffness only to a factor of" in capsys.readouterr().err and not out.exists()


def test_calibrate_checks_the_bus_with_the_configured_limits(drive):
    """A vehicle whose wheel torques pass the default limit of 10,000 N m: its [bus] table lets calibrate
    use the samples, as replay does."""
    from streams.calibration import calibrate
    from streams.replay import read_bus

    _, bus = drive
    cols = {name: bus.column(name) for name in bus.column_names}
    for w in WHEELS:  # a heavy truck: the same drive with 30 times the torques, up to 17,700 N m
        cols[f"torque_{w}"] = pc.multiply(bus.column(f"torque_{w}"), 30.0)
    truck = pa.table(cols)
    big = {"bus": {"torque": 20000.0}}
    used, default = calibrate(read_bus(truck, load_config(big)), big), calibrate(read_bus(truck, None))
    assert used.samples == truck.num_rows and default.samples < 0.9 * truck.num_rows


@pytest.mark.parametrize("bad_time", [math.inf, 1e11])
def test_an_event_with_a_bad_time_changes_no_other_row(drive, tmp_path, bad_time):
    log, bus = drive
    pq.write_table(log, tmp_path / "log.parquet")
    pq.write_table(bus, tmp_path / "bus.parquet")
    t = log.column("t").to_numpy().copy()
    t[300] = bad_time
    pq.write_table(log.set_column(log.schema.get_field_index("t"), "t", pa.array(t)), tmp_path / "bad.parquet")
    for name in ("log", "bad"):
        replay(tmp_path / f"{name}.parquet", tmp_path / f"est-{name}.parquet", bus=tmp_path / "bus.parquet",
               progress=False)
    good, bad = pq.read_table(tmp_path / "est-log.parquet"), pq.read_table(tmp_path / "est-bad.parquet")
    assert good.num_rows == bad.num_rows
    statuses = bad.column("status").to_pylist()
    assert statuses.count("rejected") == 1
    keep = np.array([s != "rejected" for s in statuses])
    for c in PROBS:
        a, b = good.column(c).to_numpy()[keep], bad.column(c).to_numpy()[keep]
        assert np.abs(a - b).max() < 0.05   # one camera frame fewer, nothing else


@pytest.mark.parametrize("bad_time", [math.inf, 1e300])
def test_a_bus_sample_with_a_bad_time_changes_no_other_row(drive, tmp_path, bad_time):
    """A rejected sample's time does not place the samples after it: their estimates are those of the
    table without it (none is pushed to the drive's end and rejected as too late)."""
    log, bus = drive
    pq.write_table(log, tmp_path / "log.parquet")
    t = bus.column("t").to_numpy().copy()
    t[500:505] = bad_time
    i = bus.schema.get_field_index("t")
    pq.write_table(bus.set_column(i, "t", pa.array(t)), tmp_path / "bad.parquet")
    keep = np.ones(bus.num_rows, bool)
    keep[500:505] = False
    pq.write_table(bus.filter(pa.array(keep)), tmp_path / "without.parquet")
    for name in ("bad", "without"):
        replay(tmp_path / "log.parquet", tmp_path / f"est-{name}.parquet", bus=tmp_path / f"{name}.parquet",
               progress=False)
    bad, without = pq.read_table(tmp_path / "est-bad.parquet"), pq.read_table(tmp_path / "est-without.parquet")
    rejected = bad.filter(pc.equal(bad.column("status"), "rejected"))
    assert rejected.column("detail").to_pylist() == [
        f"bus row {k}: time {bad_time:g} is not finite or beyond +-1e+10 s" for k in range(500, 505)]
    rest = bad.filter(pc.not_equal(bad.column("status"), "rejected"))
    assert rest.column("t").to_pylist() == without.column("t").to_pylist()
    for c in PROBS:
        np.testing.assert_array_equal(rest.column(c).to_numpy(), without.column(c).to_numpy())


def test_a_log_without_drive_ids_needs_a_bus_table_of_one_drive(drive, tmp_path):
    log, bus = drive
    pq.write_table(log.drop_columns(["drive"]), tmp_path / "log.parquet")
    two = pa.concat_tables([bus, bus.set_column(0, "drive", pa.array(["other"] * bus.num_rows))])
    pq.write_table(two, tmp_path / "bus.parquet")
    with pytest.raises(LogError, match="the log has no 'drive' column, but the bus table .* holds 2 drives"):
        replay(tmp_path / "log.parquet", tmp_path / "est.parquet", bus=tmp_path / "bus.parquet", progress=False)


def test_a_log_without_drive_ids_replays_with_and_without_a_bus_table(drive, tmp_path):
    log, bus = drive
    pq.write_table(log.drop_columns(["drive"]), tmp_path / "log.parquet")
    pq.write_table(bus.drop_columns(["drive"]), tmp_path / "bus.parquet")
    assert replay(tmp_path / "log.parquet", tmp_path / "a.parquet", progress=False) == log.num_rows
    with_bus = replay(tmp_path / "log.parquet", tmp_path / "b.parquet", bus=tmp_path / "bus.parquet",
                      progress=False)
    assert with_bus > log.num_rows


def test_a_bad_steering_wheel_angle_is_named_as_given(drive, tmp_path):
    log, bus = drive
    wheel = (bus.column("steering").to_numpy() * 14.0).copy()
    wheel[500] = 20.0
    pq.write_table(log, tmp_path / "log.parquet")
    pq.write_table(bus.drop_columns(["steering"]).append_column("steering_wheel", pa.array(wheel)),
                   tmp_path / "bus.parquet")
    replay(tmp_path / "log.parquet", tmp_path / "est.parquet", bus=tmp_path / "bus.parquet", progress=False)
    est = pq.read_table(tmp_path / "est.parquet")
    bad = est.filter(pc.equal(est.column("sensor"), "bus"))
    assert bad.column("status").to_pylist() == ["rejected"]
    assert bad.column("detail").to_pylist() == ["bus row 500: steering_wheel 20 rad must be finite and within +-14 "
                                                "(+-1 rad at the wheels, steering ratio 14)"]


def test_the_bus_table_may_count_time_in_its_own_unit(drive, tmp_path, capsys):
    log, bus = drive
    ns = (bus.column("t").to_numpy() * 1e9).round().astype(np.int64)
    whole, frac = np.divmod(ns, 10 ** 9)   # the same seconds as replay reads from the nanoseconds
    seconds = whole.astype(np.float64) + frac.astype(np.float64) / 1e9
    pq.write_table(log, tmp_path / "log.parquet")
    pq.write_table(bus.set_column(bus.schema.get_field_index("t"), "t", pa.array(seconds)), tmp_path / "bus.parquet")
    pq.write_table(bus.set_column(bus.schema.get_field_index("t"), "t", pa.array(ns)), tmp_path / "bus-ns.parquet")
    replay(tmp_path / "log.parquet", tmp_path / "a.parquet", bus=tmp_path / "bus.parquet", progress=False)
    assert main(["replay", str(tmp_path / "log.parquet"), "--bus", str(tmp_path / "bus-ns.parquet"),
                 "--bus-time-unit", "ns", "-o", str(tmp_path / "b.parquet"), "-q"]) == 0
    a, b = pq.read_table(tmp_path / "a.parquet"), pq.read_table(tmp_path / "b.parquet")
    assert a.num_rows == b.num_rows
    assert a.equals(b)
    assert main(["replay", str(tmp_path / "log.parquet"), "--bus", str(tmp_path / "bus-ns.parquet"),
                 "-o", str(tmp_path / "c.parquet"), "-q"]) == 2
    assert "bus column 't' holds integers" in capsys.readouterr().err

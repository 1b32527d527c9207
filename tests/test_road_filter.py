"""RoadFilter: ordering, look-ahead, snapshots, bad input."""
import pickle

import numpy as np
import pytest

import dbn
from sensors import AcousticSensor, AirTemperature, Camera
from streams import Posterior, RoadFilter
from streams.filter import SENSORS

SEED = 2718


def drive_events(rng, n=300):
    """A stream of mixed events with increasing times: (t, sensor, value, scores)."""
    events = []
    t = 0.0
    for _ in range(n):
        t += float(rng.exponential(0.03))
        sensor = str(rng.choice(["camera", "rcs_left", "rcs_right", "air_temperature", "friction_observer",
                                 "speed"], p=[0.25, 0.15, 0.15, 0.05, 0.1, 0.3]))
        value, scores = {
            "camera": lambda: (int(rng.integers(7)), None),
            "rcs_left": lambda: (int(rng.integers(0, 65536)), None),
            "rcs_right": lambda: (int(rng.integers(0, 65536)), None),
            "air_temperature": lambda: (float(rng.normal(6, 3)), None),
            "friction_observer": lambda: (float(rng.uniform(0.1, 1.1)), None),
            "speed": lambda: (float(rng.uniform(8, 20)), None),
        }[sensor]()
        if sensor == "camera" and rng.random() < 0.3:
            scores, value = rng.dirichlet(np.ones(7)), None
        events.append((t, sensor, value, scores))
    return events


def final(f: RoadFilter, t: float) -> Posterior:
    return f.predict(t)


def assert_same_posterior(a: Posterior, b: Posterior):
    for name in ("R", "W", "T", "P", "mu"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


def test_reordering_within_the_window_equals_sorted_input():
    rng = np.random.default_rng(SEED)
    for trial in range(5):
        events = drive_events(rng)
        sorted_f = RoadFilter()
        for e in events:
            sorted_f.update(*e)
        # each event delayed by up to 0.4 s, within the 0.5 s window
        arrival = np.array([e[0] for e in events]) + rng.uniform(0, 0.4, len(events))
        late_f = RoadFilter(reorder_window=0.5)
        for i in np.argsort(arrival, kind="stable"):
            late_f.update(*events[i])
        assert late_f.status.rejected == 0
        assert late_f.status.reordered > 0
        end = events[-1][0] + 1.0
        assert_same_posterior(final(late_f, end), final(sorted_f, end))
        np.testing.assert_array_equal(late_f._filter.state, sorted_f._filter.state)


def test_events_older_than_the_window_are_rejected_and_change_nothing():
    f = RoadFilter(reorder_window=0.2)
    f.update(0.0, "speed", 10.0)
    f.update(1.0, "camera", 3)
    before = f.snapshot()["state"]
    p = f.update(0.5, "rcs_left", 30000)
    assert p.status == ("rejected: older than the reorder window (0.5 s before the latest event; "
                        "the window is 0.2 s)")
    assert p.t == 0.5  # the row keeps its own time
    np.testing.assert_array_equal(f._filter.state, before)
    assert f.status.rejected == 1 and f.status.last == p.status
    assert f.status.reasons == {"rejected: older than the reorder window": 1}


def test_camera_look_ahead_timing():
    """Speed 10 m/s from t = 0; a frame at t = 1 s covers road 6.3 m ahead: due at 1.63 s."""
    f = RoadFilter()
    f.update(0.0, "speed", 10.0)
    p = f.update(1.0, "camera", "CW")
    assert p.status == "deferred by the look-ahead to odometer 16.30 m"
    # by hand: the dbn filter with the frame applied at 1.63 s and 16.3 m; the speed sample and the
    # deferred frame carry no evidence at their time and take no step, so the first step is the prediction's
    ref = dbn.road_model().filter()
    ref.step(1.62, 16.2)
    early = f.predict(1.62)
    # not yet applied: the belief given the frame of the road 0.1 m ahead, due at 1.63 s at 10 m/s
    ahead = ref.marginal_row_ahead("camera", np.array([16.3]), np.array([1.63]), np.array([3]), np.zeros((1, 8)),
                                   np.array([-1]))
    np.testing.assert_allclose(early.W, ahead[ref.compiled.out_slices["W"]], rtol=0, atol=1e-12)
    plain = RoadFilter(config={"filter": {"frames_ahead": 0}})  # without: the prediction alone
    plain.update(0.0, "speed", 10.0)
    plain.update(1.0, "camera", "CW")
    np.testing.assert_allclose(plain.predict(1.62).W, ref.marginals()["W"], rtol=0, atol=1e-12)
    ref.step(1.63, 16.3, "camera", 3)
    ref.step(1.64, 16.4)
    late = f.predict(1.64)
    np.testing.assert_allclose(late.W, ref.marginals()["W"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(late.R, ref.marginals()["R"], rtol=0, atol=1e-12)


def test_camera_without_speed_is_applied_at_once():
    f = RoadFilter()
    p = f.update(0.0, "camera", 1)
    assert p.status == "applied at once: no speed known for the look-ahead"
    assert f.status.without_look_ahead == 1
    ref = dbn.road_model().filter()
    ref.step(0.0, 0.0, "camera", 1)
    np.testing.assert_array_equal(p.W, ref.marginals()["W"])


def test_snapshot_and_restore_resume_exactly():
    rng = np.random.default_rng(SEED + 1)
    events = drive_events(rng, 200)
    whole = RoadFilter()
    for e in events:
        whole.update(*e)
    first = RoadFilter()
    for e in events[:120]:
        first.update(*e)
    resumed = RoadFilter.restore(pickle.loads(pickle.dumps(first.snapshot())))
    for e in events[120:]:
        resumed.update(*e)
    end = events[-1][0] + 0.5
    assert_same_posterior(final(resumed, end), final(whole, end))
    with pytest.raises(ValueError, match="not a RoadFilter snapshot"):
        RoadFilter.restore({"version": 0})


@pytest.mark.parametrize("sensor, value, scores, message", [
    ("lidar", 1.0, None, "unknown sensor 'lidar'"),
    ("camera", 9, None, "camera: class index 9"),
    ("camera", None, [0.5, 0.5], "need 7 entries"),
    ("rcs_left", 70000, None, "rcs_left: level 70000"),
    ("air_temperature", float("nan"), None, "not finite"),
    ("speed", -1.0, None, "speed: -1.0 m/s is outside the valid range 0..100 m/s"),
    ("speed", 1e308, None, r"speed: 1e\+308 m/s is outside the valid range"),
    ("speed", True, None, "speed: the speed True is not a number"),
    ("speed", "12.5", None, "speed: the speed '12.5' is not a number"),
    ("speed", "fast", None, "speed: the speed 'fast' is not a number"),
    ("rcs_left", None, [0.2, 0.8, 0.0], "rcs_left: scores are the camera's only"),
    ("camera", 3, [1 / 7] * 7, "camera: give a label or scores, not both"),
    ("friction_observer", 3.0, None, "outside"),
])
def test_bad_readings_raise_and_change_nothing(sensor, value, scores, message):
    f = RoadFilter()
    f.update(0.0, "speed", 10.0)
    before = f.snapshot()
    with pytest.raises(ValueError, match=message):
        f.update(0.5, sensor, value, scores)
    np.testing.assert_array_equal(f._filter.state, before["state"])
    assert f._dyn.last_t == before["dynamic"].last_t
    with pytest.raises(ValueError, match="not finite"):
        f.update(float("nan"), "speed", 1.0)


def test_posterior_summaries():
    one_hot = np.eye(8)[4]  # mu5 = [0.6, 0.75)
    p = Posterior(0.0, np.ones(3) / 3, np.ones(3) / 3, np.ones(4) / 4, np.ones(2) / 2, one_hot, 0.0)
    assert p.mu_mean == pytest.approx(0.675)
    lo, hi = p.mu_interval(0.9)
    assert lo == pytest.approx(0.6075) and hi == pytest.approx(0.7425)
    with pytest.raises(ValueError, match="mass must be in"):
        p.mu_interval(1.0)


def test_row_wise_intervals_are_numpys_interpolation():
    """The intervals of many rows at once equal np.interp on each row's CDF, ties and empty classes too."""
    from streams.filter import MU_EDGES, mu_intervals

    rng = np.random.default_rng(SEED)
    rows = rng.dirichlet(np.full(8, 0.3), size=2000)
    rows[::3, rng.integers(8, size=3)] = 0.0
    rows[1::7] = np.eye(8)[rng.integers(8, size=len(rows[1::7]))]
    rows /= rows.sum(axis=1, keepdims=True)
    for mass in (0.9, 0.5, 0.99):
        lo, hi = mu_intervals(rows, mass)
        for i, mu in enumerate(rows):
            cdf = np.concatenate([[0.0], np.cumsum(mu)])
            cdf /= cdf[-1]
            assert lo[i] == np.interp((1 - mass) / 2, cdf, MU_EDGES)
            assert hi[i] == np.interp((1 + mass) / 2, cdf, MU_EDGES)


def test_custom_sensor_models_are_used():
    f = RoadFilter(rcs=(AcousticSensor("rcs_left", thresholds=(100, 200)),
                        AcousticSensor("rcs_right", thresholds=(100, 200))),
                   air=AirTemperature(noise=2.0), camera=Camera())
    f.update(0.0, "rcs_left", 300)  # wet under these thresholds
    assert f.predict(0.0).W[1] > 0.5


def test_bus_signals_run_the_friction_observer_inside():
    from sensors.simulator import SIGNALS, Manoeuvre, simulate

    col = {n: i for i, n in enumerate(SIGNALS)}
    drive = simulate(6.0, 20.0, [(0, 0.3)], [Manoeuvre("step_steer", 2.0, 3.0, 0.04)], seed=9)
    f = RoadFilter()
    statuses = []
    for s in drive.signals:
        p = f.update_bus(s[0], s[col["steering"]], s[2:6], s[6:10], s[col["yaw_rate"]], s[col["ax"]],
                         s[col["ay"]])
        statuses.append(p.status)
    assert f.observer is not None and f.status.applied > 0
    mid = f.snapshot()
    resumed = RoadFilter.restore(pickle.loads(pickle.dumps(mid)))
    assert resumed.observer.ukf.x[7] == pytest.approx(f.observer.ukf.x[7])
    # the estimates of mu_max 0.3 pull the friction posterior down
    assert f.current().mu_mean < 0.5
    late = f.update_bus(1.0, 0.0, [0.0] * 4, [60.0] * 4, 0.0, 0.0, 0.0)
    assert late.status.startswith("rejected: bus sample not after the previous one (at 1 s, previous 5.99 s)")


def _apply_one(f: RoadFilter, t, sensor, value, scores) -> Posterior:
    """``update`` with a refused reading turned into its status, as ``update_many`` reports it."""
    try:
        return f.update(t, sensor, value, scores)
    except ValueError as err:
        latest = f.current()
        return Posterior(t, latest.R, latest.W, latest.T, latest.P, latest.mu, float("nan"), f"rejected: {err}")


@pytest.mark.parametrize("chunk", [7, 64, 5000])
def test_update_many_equals_update_one_by_one(chunk):
    """The batch kernel path gives the beliefs, statuses, counts and final state of ``update``, exactly:
    deferred and at-once camera frames, soft scores, refused readings, late events in and out of the
    window, the first events before any speed."""
    rng = np.random.default_rng(SEED + chunk)
    events = drive_events(rng, n=3000)
    events.insert(0, (0.0, "camera", 3, None))                   # before any speed: applied at once
    events[500] = (events[500][0], "rcs_left", float("nan"), None)  # refused reading
    events[900] = (events[899][0] - 0.2, "camera", 1, None)      # late, within the window
    events[1500] = (events[1499][0] - 3.0, "rcs_right", 100, None)  # late, beyond the window
    events[2000] = (events[2000][0], "predict", None, None)      # refused: predict is not a sensor
    one, many = RoadFilter(), RoadFilter()
    expected = [_apply_one(one, *ev) if ev[1] != "predict" else
                _apply_one(one, ev[0], "nope", None, None) for ev in events]
    got = []
    for lo in range(0, len(events), chunk):
        part = events[lo:lo + chunk]
        posts = many.update_many([e[0] for e in part], [e[1] for e in part], [e[2] for e in part],
                                 [e[3] for e in part])
        got += [posts[i] for i in range(len(posts))]
    assert len(got) == len(expected)
    for i, (g, e) in enumerate(zip(got, expected)):
        if events[i][1] == "predict":
            assert g.status == "rejected: unknown sensor 'predict'; use RoadFilter.predict(t)"
            assert e.status.startswith("rejected: unknown sensor 'nope'")
            continue
        assert g.status == e.status, i
        assert g.t == e.t, i
        for name in ("R", "W", "T", "P", "mu"):
            np.testing.assert_array_equal(getattr(g, name), getattr(e, name), err_msg=f"event {i} {name}")
        assert g.log_evidence == e.log_evidence or (np.isnan(g.log_evidence) and np.isnan(e.log_evidence)), i
        assert g.mu_interval() == e.mu_interval() and g.mu_mean == e.mu_mean
    assert many.status == one.status
    assert {"deferred", "without_look_ahead", "reordered", "rejected"} <= {
        k for k, v in many.status.__dict__.items() if isinstance(v, int) and v > 0}
    np.testing.assert_array_equal(many._filter.state, one._filter.state)
    # and both go on alike, a late event included
    t_end = events[-1][0]
    for f in (one, many):
        f.update(t_end + 0.1, "camera", 2)
        f.update(t_end - 0.1, "rcs_left", 9000)
    np.testing.assert_array_equal(many._filter.state, one._filter.state)


def test_update_many_edge_cases():
    f = RoadFilter()
    empty = f.update_many([], [], [])
    assert len(empty) == 0 and f.status.applied == 0
    with pytest.raises(ValueError, match="one entry per event"):
        f.update_many([0.0, 0.1], ["speed"], [10.0])
    posts = f.update_many([0.0, float("nan"), 0.2], ["speed", "camera", "camera"], [10.0, 2, 2])
    assert posts.status[1] == "rejected: event time nan is not finite"
    assert posts.status[2].startswith("deferred") and f.status.applied == 1 and f.status.deferred == 1


def test_posteriors_as_arrow_and_reprs_with_labelled_states():
    import pyarrow as pa

    from streams.replay import ESTIMATE_SCHEMA

    f = RoadFilter()
    assert repr(f).startswith("RoadFilter(reorder window 0.5 s, look-ahead 6.3 m, 0 events applied")
    posts = f.update_many([0.0, 0.1, 0.2], ["speed", "rcs_left", "air_temperature"], [10.0, 30000.0, 4.0])
    table = posts.to_arrow(drive="d", sensors=["speed", "rcs_left", "air_temperature"])
    assert table.schema.equals(ESTIMATE_SCHEMA) and table.num_rows == 3
    assert table.column("drive").to_pylist() == ["d"] * 3 and table.column("status").to_pylist() == ["ok"] * 3
    np.testing.assert_array_equal(table.column("p_W_wet").to_numpy(), posts.W[:, 1])
    np.testing.assert_array_equal(table.column("mu_mean").to_numpy(), posts.mu_mean)
    text = repr(posts[1])
    for label in ("asphalt", "cobblestone", "dry", "wet", "snow", "T1", "T4", "mu_max", "status 'ok'"):
        assert label in text, label
    assert "events applied; t=0.2 s; R: asphalt" in repr(f)
    assert repr(posts) == "Posteriors(3 rows, t 0..0.2 s)" and isinstance(table, pa.Table)


def test_parse_many_equals_parse_one_by_one():
    """The bulk conversion of readings against the one-event path, on every sensor with bad values among good
    ones (the boundaries of each range, NaN, infinities, a label, a bool, a wrong sensor, scores of a non-camera)."""
    rng = np.random.default_rng(SEED + 5)
    f = RoadFilter()
    values = [0.0, 6.0, 6.5, 7.0, -1.0, 3.0, 65535.0, 65535.5, 1500.0, 8000.0, 1499.9, -60.0, 70.0, 70.1, 0.15,
              0.3, 1.2, 1.5, 2.0, 2.1, 100.0, 100.5, float("nan"), float("inf"), -float("inf"), 1e300]
    sensors = ["camera", "rcs_left", "rcs_right", "air_temperature", "friction_observer", "speed", "lidar", 3]
    events = []
    for _ in range(600):
        s = sensors[int(rng.integers(len(sensors)))]
        v = values[int(rng.integers(len(values)))] if rng.random() < 0.8 else float(rng.uniform(-5, 70000))
        sc = None
        if rng.random() < 0.1:
            sc = rng.dirichlet(np.ones(7)) if rng.random() < 0.8 else [0.5, 0.5]
            v = float("nan") if rng.random() < 0.7 else v
        if rng.random() < 0.1:
            v = [None, "AD", "CbW", "glare", True][int(rng.integers(5))]
        t = float(rng.uniform(-10, 10)) if rng.random() < 0.97 else rng.choice([float("nan"), 2e10, -float("inf")])
        events.append((t, s, v, sc))
    times, names, vals, scores = (list(c) for c in zip(*events))
    floats = np.array([v if isinstance(v, float) else float("nan") for v in vals])
    index = np.array([SENSORS.index(s) if isinstance(s, str) and s in SENSORS else 99 for s in names])  # 99: none
    for args in ((times, names, vals, scores), (np.array(times), names, floats, None),
                 (np.array(times), index, floats, None)):  # sensors by name, or by index (as replay reads them)
        bulk = f.parse_many(*args)
        plain = [a.tolist() if isinstance(a, np.ndarray) else a for a in args[:3]]  # as a log's values are shown
        if args[1] is index:
            plain[1] = [SENSORS[i] if i < len(SENSORS) else i for i in index.tolist()]
        one = f.as_readings([f.parse(*e) for e in zip(*plain, args[3] or [None] * len(times))])
        for col in ("chan", "obs"):
            np.testing.assert_array_equal(getattr(bulk, col), getattr(one, col), err_msg=col)
        speed, soft = bulk.chan == -2, bulk.row >= 0
        np.testing.assert_array_equal(bulk.value[speed], one.value[speed])
        np.testing.assert_array_equal(soft, one.row >= 0)
        np.testing.assert_array_equal(bulk.soft[bulk.row[soft]], one.soft[one.row[soft]])
        assert bulk.text == one.text and len(bulk.text) > 50
    assert f.status.applied == 0  # parsing changes nothing


def _log_events(log):
    scores = log.column("scores").to_pylist() if "scores" in log.column_names else [None] * log.num_rows
    return list(zip(log.column("t").to_pylist(), log.column("sensor").to_pylist(),
                    log.column("value").to_pylist(), scores))


def test_events_without_evidence_take_no_slice():
    """A speed sample or a deferred frame takes no slice: against the model with a slice at every event
    (a prediction to each such event's time), the beliefs after the readings stay within 0.01 (the same
    prediction span in one step or in pieces), and a held row's R, W, T, P within 0.01 of the prediction
    to its own time (the drive's rates of change over the gap to the next reading). Without the frames
    ahead, which a row takes as they waited at its slice (test_the_rows_condition_on_the_frames_ahead)."""
    from streams.scenarios import simulate_scenario

    log, _ = simulate_scenario("test-track", seed=61)  # a seed no figure is tuned on
    events = _log_events(log.slice(0, 5000))
    plain = {"filter": {"frames_ahead": 0}}
    held_f, sliced = RoadFilter(config=plain), RoadFilter(config=plain)
    worst = {"reading": 0.0, "held": 0.0}
    held = 0
    for t, sensor, value, scores in events:
        a = held_f.update(t, sensor, value, scores)
        b = sliced.update(t, sensor, value, scores)
        kind = "reading"
        if sensor == "speed" or b.status.startswith("deferred"):
            b, kind = sliced.predict(t), "held"
            held += 1
            assert a.status == b.status or a.status.startswith("deferred")
        names = ("R", "W", "T", "P", "mu") if kind == "reading" else ("R", "W", "T", "P")
        worst[kind] = max(worst[kind], max(np.abs(getattr(a, v) - getattr(b, v)).max() for v in names))
    assert held > len(events) / 2  # most events of the mix carry no evidence
    assert 0.0 < worst["reading"] < 0.01 and worst["held"] < 0.01, worst


def test_the_rows_condition_on_the_frames_ahead():
    """A row's belief is the filter's given also the nearest ``frames_ahead`` frames that waited at its
    slice (dbn's ``marginal_row_ahead``, tested against the dense model there); the filter's own state,
    log-evidence and statuses are those without; a frame's evidence arrives in the rows about half a
    second (the look-ahead at the drive's speed) before it is applied."""
    from streams.scenarios import simulate_scenario

    log, truth = simulate_scenario("winter", seed=63)  # a seed no figure is tuned on
    events = _log_events(log.slice(0, 4000))
    ahead, plain = RoadFilter(), RoadFilter(config={"filter": {"frames_ahead": 0}})
    assert ahead.frames_ahead == 16 and plain.frames_ahead == 0
    moved = 0.0
    for t, sensor, value, scores in events:
        a, p = ahead.update(t, sensor, value, scores), plain.update(t, sensor, value, scores)
        assert a.status == p.status and a.log_evidence == p.log_evidence
        np.testing.assert_array_equal(ahead._filter.state, plain._filter.state)
        dyn = ahead._dyn
        k = min(dyn.step_tail - dyn.head, 16)
        if k == 0:
            np.testing.assert_array_equal(a.W, p.W)
        else:
            frames = dyn.frames[dyn.head:dyn.head + k]
            want = ahead._filter.marginal_row_ahead(
                "camera", np.array([f[0] for f in frames]), np.array([f[1] for f in frames]),
                np.array([f[2] for f in frames]), np.zeros((1, 8)), np.full(k, -1))
            np.testing.assert_array_equal(a.R, want[ahead.model.compiled.out_slices["R"]])
            moved = max(moved, float(np.abs(a.W - p.W).max()))
    assert moved > 0.05  # the frames ahead do move the belief
    assert RoadFilter(look_ahead=0.0).frames_ahead == 0  # no look-ahead, no frames wait


@pytest.mark.parametrize("speed", [2.2e-309, 1e-300, 1e-6, 0.0])
def test_frames_ahead_at_a_crawl(speed):
    """At a crawl a frame's road is far off in time: its expected wait is at most MAX_WAIT (an hour), the
    belief stays finite and normalised, and replay gives the same rows."""
    events = [(0.0, "speed", speed, None)] + [(0.1 * k, "camera", k % 7, None) for k in range(1, 6)] \
        + [(0.55, "rcs_left", 20000.0, None), (0.6, "air_temperature", 3.0, None)]
    f = RoadFilter()
    rows = [f.update(*e) for e in events]
    assert all(np.isclose(p.W.sum(), 1.0) and np.all(np.isfinite(p.W)) for p in rows)
    assert all(0.0 <= fr[1] - 0.1 * k <= 3600.0 for k, fr in enumerate(f._dyn.frames, 1))
    g = RoadFilter()
    got = g.update_many([e[0] for e in events], [e[1] for e in events], [e[2] for e in events])
    np.testing.assert_array_equal(got.W, np.array([p.W for p in rows]))


def test_belief_does_not_depend_on_the_speed_sampling_rate():
    """Twice the speed samples (each held speed repeated halfway to the next event) change no belief
    after a reading beyond rounding: the odometer and the predictions are the same."""
    from streams.scenarios import simulate_scenario

    log, _ = simulate_scenario("test-track", seed=62)
    events = _log_events(log.slice(0, 3000))
    dense = []  # (event, whether it is one of the log's)
    for (t, sensor, value, scores), nxt in zip(events, events[1:] + [None]):
        dense.append(((t, sensor, value, scores), True))
        if sensor == "speed" and nxt is not None and nxt[0] > t:
            dense.append(((0.5 * (t + nxt[0]), "speed", value, None), False))
    a, b = RoadFilter(), RoadFilter()
    pa = [a.update(*e) for e in events]
    pb = [p for p, own in ((b.update(*e), own) for e, own in dense) if own]
    for e, p, q in zip(events, pa, pb):
        if e[1] != "speed":
            for v in ("R", "W", "T", "P", "mu"):
                np.testing.assert_allclose(getattr(p, v), getattr(q, v), rtol=0, atol=1e-9, err_msg=f"{e} {v}")

"""Fitting the observation tables (expected counts from the smoother, MAP, EM) and the rates."""
import dataclasses

import numpy as np
import pytest

import dbn
from dbn.fit import Counts, expected_counts, map_table, with_labels
from dbn.paper import ILLUSTRATIVE_CAMERA, load_confusion_matrix
from dbn.road import fit_sensor_tables, sensor_log_prior
from test_dynamic import small_model

SEED = 4242


def drive_events(model, seconds, rng, speed=12.0):
    """A drive's schedule: camera 15 Hz, both acoustic sensors 10 Hz, the friction observer 5 Hz a
    fifth of the time; readings and the true states drawn from ``model`` itself."""
    parts = [(np.arange(0.02, seconds, 1 / 15), "camera"), (np.arange(0.03, seconds, 0.1), "rcs_left"),
             (np.arange(0.07, seconds, 0.1), "rcs_right")]
    fo = np.arange(0.05, seconds, 0.2)
    parts.append((fo[(fo % 50.0) < 10.0], "friction_observer"))
    times = np.concatenate([p[0] for p in parts])
    names = np.concatenate([[p[1]] * len(p[0]) for p in parts])
    order = np.argsort(times, kind="stable")
    times, names = times[order], names[order].tolist()
    odometer = speed * times
    values, states = model.sample(times, odometer, names, rng)
    index = model.compiled.channel_index
    return times, odometer, np.array([index[n] for n in names]), values, states


def with_label_events(model, labelled, times, odometer, channels, values, states, nodes=("R", "W"), every=1):
    """The events with a label of each node in ``nodes`` (its true state) at every ``every``-th event's instant."""
    extra_t, extra_s, extra_c, extra_v = [times], [odometer], [channels], [values]
    for node in nodes:
        extra_t.append(times[::every])
        extra_s.append(odometer[::every])
        extra_c.append(np.full(len(times[::every]), labelled.compiled.channel_index[f"label_{node}"]))
        extra_v.append(states[::every, model.axis[node]])
    t, s, c, v = (np.concatenate(x) for x in (extra_t, extra_s, extra_c, extra_v))
    order = np.argsort(t, kind="stable")
    return t[order], s[order], c[order], v[order]


def test_counts_of_fully_observed_readings_are_counted_by_hand():
    """With every parent of a node labelled at each reading's instant, no outlier floor and no tempering,
    the expected counts are the histogram of (parents, reading)."""
    model = small_model(outlier=0.0)
    labelled = with_labels(model, ["A", "C"])
    rng = np.random.default_rng(SEED)
    n = 400
    times = np.repeat(np.arange(n) * 0.5, 3)
    odometer = times * 2.0
    a, c = rng.integers(2, size=n), rng.integers(2, size=n)
    e1 = rng.integers(3, size=n)
    idx = labelled.compiled.channel_index
    channels = np.tile([idx["label_A"], idx["label_C"], idx["e1"]], n)
    values = np.column_stack([a, c, e1]).ravel()
    counts = expected_counts(labelled, times, odometer, channels, values)
    by_hand = np.zeros((4, 3))
    np.add.at(by_hand, (a * 2 + c, e1), 1.0)
    np.testing.assert_allclose(counts.tables["e1"], by_hand, rtol=0, atol=1e-9)
    assert counts.readings == n and set(counts.tables) == {"e1", "e2", "direct"}  # labels are not fitted


def test_map_table_is_the_dirichlet_posterior_mode():
    prior = np.array([[0.5, 0.5], [0.9, 0.1]])
    counts = np.array([[10.0, 0.0], [0.0, 0.0]])
    np.testing.assert_allclose(map_table(counts, prior, 10.0), [[0.75, 0.25], [0.9, 0.1]])
    with pytest.raises(ValueError, match="strength must be > 0"):
        map_table(counts, prior, 0.0)
    with pytest.raises(ValueError, match="must have one shape"):
        map_table(counts[:1], prior, 1.0)
    with pytest.raises(ValueError, match=r"outlier probability must lie in \[0, 1\)"):
        map_table(counts, prior, 1.0, outlier=1.0)
    for bad in (-1.0, np.nan, np.inf):   # a negative count had given a row with a negative entry
        with pytest.raises(ValueError, match="counts must be finite and >= 0"):
            map_table(np.array([[10.0, bad], [0.0, 0.0]]), prior, 1.0)
    with pytest.raises(ValueError, match="the prior's entries must be finite and >= 0, each row with some weight"):
        map_table(counts, np.array([[0.5, 0.5], [0.0, 0.0]]), 1.0)
    with pytest.raises(ValueError, match="strength must be > 0"):
        map_table(counts, prior, np.inf)


def test_map_table_under_an_outlier_floor_is_scipys_constrained_optimum():
    """With an outlier floor, each row is the maximiser that scipy's SLSQP finds over the simplex, also
    where the prior holds a structural zero (data give it weight) and where no reading falls (zero stays)."""
    from scipy.optimize import minimize

    rng = np.random.default_rng(SEED)
    counts = rng.integers(0, 50, size=(4, 5)).astype(float)
    counts[0, 2] = 0.0
    counts[1] = 0.0
    prior = rng.dirichlet(np.ones(5), size=4)
    prior[0, 2] = prior[2, 1] = 0.0
    strength, outlier = 7.0, 0.05
    table = map_table(counts, prior, strength, outlier)

    def objective(t, r):
        return (np.sum(counts[r] * np.log((1 - outlier) * t + outlier / 5))
                + strength * np.sum(prior[r] * np.log(np.where(prior[r] > 0, t, 1.0))))

    for r in range(4):
        best = minimize(lambda t: -objective(t, r), np.full(5, 0.2), method="SLSQP", bounds=[(1e-12, 1.0)] * 5,
                        constraints=({"type": "eq", "fun": lambda t: t.sum() - 1.0},),
                        options={"ftol": 1e-14, "maxiter": 1000})
        np.testing.assert_allclose(table[r], best.x, atol=1e-5)
        assert objective(table[r], r) >= objective(best.x, r) - 1e-8
    assert table[0, 2] == 0.0 and table[2, 1] > 0.05


def test_maximise_log_climbs_a_parabola_and_keeps_to_its_bounds():
    from dbn.fit import maximise_log

    calls = []

    def f(x):
        calls.append(x)
        return -(np.log(x) - np.log(3.0)) ** 2

    x, fx, step = maximise_log(f, 1.0, f(1.0), np.log(2.0), 0.01, 100.0)
    assert x == pytest.approx(3.0, rel=1e-9) and fx == pytest.approx(0.0, abs=1e-12)  # exact on a parabola
    assert len(calls) == 4 and step == pytest.approx(np.log(3.0))
    # a maximum beyond the bound: the bound, never a point outside it; a flat function: stay put
    x, fx, _ = maximise_log(f, 1.0, f(1.0), np.log(2.0), 0.5, 1.5)
    assert x == pytest.approx(1.5) and fx == f(1.5)
    x, fx, step = maximise_log(lambda v: 0.0, 2.0, 0.0, 0.5, 0.1, 10.0)
    assert (x, fx, step) == (2.0, 0.0, 0.125)
    x, _, _ = maximise_log(f, 0.5 * (1 - 1e-16), f(0.5), 0.5, 0.5, 1.5)  # a rounding below its bound
    assert 0.5 <= x <= 1.5
    with pytest.raises(ValueError, match="step > 0"):
        maximise_log(f, 1.0, 0.0, 0.0, 0.5, 1.5)


def other_camera():
    """A camera unlike the illustrative one: more dry/wet confusion, a weaker snow class."""
    m = load_confusion_matrix(ILLUSTRATIVE_CAMERA)
    rng = np.random.default_rng(7)
    m = m * 0.75 + 0.25 * rng.dirichlet(np.full(7, 0.7), size=7)
    return m / m.sum(axis=1, keepdims=True)


def other_acoustic_table():
    """Table 6 with a fifth of every row redrawn (seeded): another acoustic sensor."""
    table = dbn.road_model(rcs_lag=False).slice.cpts["S_RCS1"].table
    rng = np.random.default_rng(8)
    return 0.8 * table + 0.2 * rng.dirichlet(np.full(table.shape[-1], 1.0), size=table.shape[:-1])


def supervised_fit(start, drives, options, iterations=4):
    """EM from ``start`` (labelled) on the labelled ``drives``; the last fitted tables and their counts."""
    labelled = start
    for _ in range(iterations):
        counts = Counts()
        for events in drives:
            counts += expected_counts(labelled, *events)
        fitted, behind = fit_sensor_tables(labelled, counts, strength=5.0, centre=start)
        labelled = with_labels(dbn.road_model(camera=fitted["camera"], tables=fitted["tables"], **options),
                               ["R", "W"])
    return fitted, behind


def test_supervised_fit_recovers_the_camera_matrix_and_table_6():
    """Drives (3 x 600 s) sampled with another camera and another left acoustic sensor, labelled with their
    true R and W: EM from the defaults (the outlier floor's share of each reading depends on the table)
    gives every entry of the camera rows that the drives visit more than 2,000 times, and of the Table 6
    rows visited more than 1,000 times, within 0.03 of the truth; and nearer the truth than from the first
    drive alone."""
    options = dict(rcs_lag=False, camera_mode=False, tempering=False)
    truth, rcs = other_camera(), other_acoustic_table()
    sampler = dbn.road_model(camera=truth, tables={"S_RCS1": rcs}, segment_length=60.0, weather_length=80.0,
                             **options)
    start = with_labels(dbn.road_model(**options), ["R", "W"])
    rng = np.random.default_rng(SEED)
    drives = [with_label_events(sampler, start, *drive_events(sampler, 600.0, rng)) for _ in range(3)]
    fitted, behind = supervised_fit(start, drives, options)
    visited = behind["camera"] > 2000
    assert visited.sum() >= 5, behind["camera"]
    err = np.abs(fitted["camera"] - truth)[visited]
    assert err.max() < 0.03, (err.max(), behind["camera"])
    # and no worse than the illustrative matrix anywhere
    assert np.abs(fitted["camera"] - truth).max() <= np.abs(load_confusion_matrix(ILLUSTRATIVE_CAMERA)
                                                            - truth).max()
    rows = behind["S_RCS1"] > 1000
    rcs_err = np.abs(fitted["tables"]["S_RCS1"] - rcs).reshape(-1, rcs.shape[-1])
    assert rows.sum() >= 3 and rcs_err[rows].max() < 0.03, (rcs_err.max(axis=1), behind["S_RCS1"])
    one, _ = supervised_fit(start, drives[:1], options)
    assert np.abs(one["camera"] - truth)[visited].mean() > err.mean()
    assert np.abs(one["tables"]["S_RCS1"] - rcs).reshape(rcs_err.shape)[rows].mean() > rcs_err[rows].mean()


def test_unsupervised_fit_recovers_the_camera_matrix():
    """Without a reference: drives (3 x 600 s) sampled with another camera, EM on the sensors alone from
    the illustrative matrix gives every entry of the rows behind which stand more than 700 readings within
    0.03 of the truth (the rows of wet pavements, visited a hundred times, stay within 0.07), and the whole
    matrix nearer the truth than the start."""
    options = dict(rcs_lag=False, camera_mode=False, tempering=False, segment_length=60.0, weather_length=80.0)
    truth = other_camera()
    sampler = dbn.road_model(camera=truth, **options)
    rng = np.random.default_rng(SEED + 4)
    drives = [drive_events(sampler, 600.0, rng)[:4] for _ in range(3)]
    start = model = dbn.road_model(**options)
    for _ in range(4):
        counts = Counts()
        for events in drives:
            counts += expected_counts(model, *events)
        fitted, behind = fit_sensor_tables(model, counts, strength=5.0, centre=start)
        model = dbn.road_model(camera=fitted["camera"], tables=fitted["tables"], **options)
    err = np.abs(fitted["camera"] - truth)
    visited = behind["camera"] > 700
    assert visited.sum() >= 4, behind["camera"]
    assert err[visited].max() < 0.03, (err.max(axis=1), behind["camera"])
    assert err.max() < 0.07, (err.max(axis=1), behind["camera"])
    start_err = np.abs(load_confusion_matrix(ILLUSTRATIVE_CAMERA) - truth)
    assert np.all(err.max(axis=1) < start_err.max(axis=1)), (err.max(axis=1), start_err.max(axis=1))


def test_unsupervised_em_never_lowers_the_posterior_and_generalises():
    """EM on the sensors alone, from the defaults, on drives of another camera: the log-posterior
    (log-likelihood plus the Dirichlet prior's log density) never decreases from one iteration to the
    next, and the fitted model explains held-out drives better than the start."""
    options = dict(rcs_lag=False, camera_mode=False, tempering=False)
    truth = other_camera()
    sampler = dbn.road_model(camera=truth, segment_length=60.0, weather_length=80.0, **options)
    rng = np.random.default_rng(SEED + 1)
    train = [drive_events(sampler, 300.0, rng)[:4] for _ in range(2)]
    held_out = drive_events(sampler, 300.0, rng)[:4]
    start = model = dbn.road_model(**options)
    history = []
    for _ in range(4):
        counts = Counts()
        for events in train:
            counts += expected_counts(model, *events)
        history.append(counts.log_likelihood + sensor_log_prior(model, start, 5.0))
        fitted, _ = fit_sensor_tables(model, counts, strength=5.0, centre=start)
        model = dbn.road_model(camera=fitted["camera"], tables=fitted["tables"], **options)
    assert np.all(np.diff(history) > -1e-9 * abs(history[0])), history
    start_ll = expected_counts(start, *held_out).log_likelihood
    fitted_ll = expected_counts(model, *held_out).log_likelihood
    assert fitted_ll > start_ll, (start_ll, fitted_ll)


def rate_config(**parameters):
    """A configuration with the acoustic latency node and no camera mode or tempering, and these rates."""
    from streams.config import Config

    cfg = Config()
    switches = dict(cfg.switches, rcs_lag=True, camera_mode=False, tempering=False, persistent_friction=False)
    return dataclasses.replace(cfg, switches=switches, parameters={**cfg.parameters, **parameters})


#: Rates unlike the defaults (segment_length 200 m, weather_length 300 m, rcs_tau 1 s).
TRUE_RATES = dict(segment_length=60.0, weather_length=80.0, rcs_tau=3.0)


def recorded(cfg, drives, seconds, seed, labelled, speed=20.0):
    """Drives sampled from the configuration's model, as ``streams.fit.fit_recorded`` takes them."""
    model = cfg.road_model()
    with_r_w = with_labels(model, ["R", "W"])
    rng = np.random.default_rng(seed)
    out = {}
    for k in range(drives):
        t, s, c, v, states = drive_events(model, seconds, rng, speed=speed)
        if labelled:
            t, s, c, v = with_label_events(model, with_r_w, t, s, c, v, states, every=4)  # 10 Hz
        out[k] = (t, s, c, v, None, None)
    return out


def test_supervised_fit_recovers_the_rates():
    """Labelled drives (3 x 320 s at 25 m/s, 24 km, labels at 10 Hz) sampled with rates unlike the defaults; EM from the
    defaults fits the segment length within 20 % of the truth, the weather's length within 40 % and the
    acoustic latency within 50 %, each closer to it than the start, and the log-posterior never decreases.
    The last two are informed by a few dozen changes only, so the rates' prior (a factor of 4 at one
    standard deviation around the start) holds them part of the way toward it: over drives of other seeds
    the weather's length came out 30-35 % long and the latency 35-45 % short."""
    from streams.fit import fit_recorded

    start = rate_config()
    steps = recorded(rate_config(**TRUE_RATES), 3, 320.0, SEED + 2, labelled=True, speed=25.0)
    result = fit_recorded(steps, start, True, iterations=4, rates=tuple(TRUE_RATES))
    fitted = result.report()["fitted_parameters"]
    for name, tol in (("segment_length", 0.2), ("weather_length", 0.4), ("rcs_tau", 0.5)):
        truth, begin = TRUE_RATES[name], start.parameters[name]
        assert abs(fitted[name] / truth - 1) < tol, (name, fitted)
        assert abs(np.log(fitted[name] / truth)) < abs(np.log(begin / truth)), (name, fitted)
    assert np.all(np.diff(result.log_posterior) > -1e-9 * abs(result.log_posterior[0])), result.log_posterior
    assert {m.get("parameter") for m in result.moved[:3]} == set(TRUE_RATES)  # the report lists them first


def test_fit_on_two_processes_is_the_fit_on_one():
    from streams.fit import LogError, fit_recorded

    start = rate_config()
    steps = recorded(rate_config(**TRUE_RATES), 3, 60.0, SEED + 3, labelled=False)
    one = fit_recorded(steps, start, False, iterations=2, rates=("segment_length",), jobs=1)
    two = fit_recorded(steps, start, False, iterations=2, rates=("segment_length",), jobs=2)
    assert one.log_posterior == two.log_posterior
    assert one.config.digest() == two.config.digest()
    with pytest.raises(LogError, match="\\['segment'\\] are not rates of the model"):
        fit_recorded(steps, start, False, rates=("segment",))
    with pytest.raises(LogError, match="--jobs must be at least 1"):
        fit_recorded(steps, start, False, jobs=0)


def test_a_reference_at_100_hz_enters_at_10_hz_and_at_every_change():
    from streams.fit import _thinned

    t = np.arange(0, 2000) * 0.01
    labels = (np.sin(t) > 0.3).astype(int) + (t > 13.333)
    keep = _thinned(t, labels)
    assert 200 <= keep.sum() <= 200 + 2 * np.count_nonzero(np.diff(labels))
    changes = np.flatnonzero(np.diff(labels))
    assert keep[changes].all() and keep[changes + 1].all()  # both sides of every change
    assert np.diff(t[keep]).max() < 0.2  # one label in every 0.1 s of time


def test_roadbn_fit_learns_another_camera_from_labelled_drives(tmp_path, capsys):
    """End to end: drives simulated with a camera unlike the illustrative one; `roadbn fit` on two of
    them with their reference; replaying a third with the fitted configuration beats the defaults on
    both accuracies and is not worse than replaying it with the true matrix by more than half a point."""
    import json

    import pyarrow.compute as pc
    import pyarrow.parquet as pq

    from streams import replay_table
    from streams.cli import main
    from streams.config import Config, to_toml
    from streams.evaluation import evaluate
    from streams.scenarios import simulate_drive

    true_cfg = dataclasses.replace(Config(), camera_matrix=other_camera())
    (tmp_path / "true.toml").write_text(to_toml(true_cfg))
    paths = []
    for name, seed in (("test-track", 61), ("rain", 62)):  # seeds no figure was tuned on
        sim = simulate_drive(name, seed=seed, config=true_cfg, observer_events=True)
        log, truth = sim.log, sim.truth
        for table, kind in ((log, "log"), (truth, "truth")):
            pq.write_table(table, tmp_path / f"{name}-{kind}.parquet")
        paths.append(name)
    argv = ["fit", *(str(tmp_path / f"{n}-log.parquet") for n in paths), "--truth",
            *(str(tmp_path / f"{n}-truth.parquet") for n in paths), "-o", str(tmp_path / "fitted.toml"),
            "--iterations", "4", "--rates", "none", "--jobs", "1", "-q"]
    assert main(argv) == 0
    assert "fitted 2 drive(s)" in capsys.readouterr().out
    report = json.loads((tmp_path / "fitted.report.json").read_text())
    assert report["supervised"] and len(report["log_posterior"]) >= 2
    assert np.all(np.diff(report["log_posterior"]) > -1e-6 * abs(report["log_posterior"][0])), report
    held = simulate_drive("test-track", seed=63, config=true_cfg, observer_events=True)
    log = held.log.filter(pc.less(held.log.column("t"), 100.0))
    acc = {}
    for cfg in (None, tmp_path / "fitted.toml", tmp_path / "true.toml"):
        r = evaluate(replay_table(log, config=cfg), held.truth).rows()[-1][1]
        acc[str(cfg)] = (r["acc_R"], r["acc_W"])
    default, fitted, true = acc["None"], acc[str(tmp_path / "fitted.toml")], acc[str(tmp_path / "true.toml")]
    assert fitted[0] > default[0] and fitted[1] > default[1], acc
    assert fitted[0] > true[0] - 0.005 and fitted[1] > true[1] - 0.005, acc
    # the fitted file is a configuration like any other
    assert main(["config", "--check", str(tmp_path / "fitted.toml")]) == 0


def test_a_reference_that_matches_no_drive_is_refused(tmp_path, capsys):
    """Labels that fall in no drive (or are all null) would make a fit "with a reference" the unsupervised
    one."""
    import pyarrow as pa
    import pyarrow.compute as pc
    import pyarrow.parquet as pq

    from streams.cli import main
    from streams.scenarios import simulate_drive

    sim = simulate_drive("rain", seed=64, observer_events=True)
    pq.write_table(sim.log.filter(pc.less(sim.log.column("t"), 10.0)), tmp_path / "log.parquet")
    truth = sim.truth.filter(pc.less(sim.truth.column("t"), 10.0))
    nulls = pa.nulls(truth.num_rows, pa.string())
    for name, table in (("other-drive", truth.set_column(0, "drive", pa.array(["x"] * truth.num_rows))),
                        ("later", truth.set_column(1, "t", pc.add(truth.column("t"), 100.0))),
                        ("nulls", truth.set_column(truth.schema.get_field_index("R"), "R", nulls)
                         .set_column(truth.schema.get_field_index("W"), "W", nulls))):
        pq.write_table(table, tmp_path / f"{name}.parquet")
        assert main(["fit", str(tmp_path / "log.parquet"), "--truth", str(tmp_path / f"{name}.parquet"),
                     "-o", str(tmp_path / "fitted.toml"), "--jobs", "1", "-q"]) == 2
        assert "no label (R or W) of the reference falls within a drive of the logs" in capsys.readouterr().err
        assert not (tmp_path / "fitted.toml").exists()

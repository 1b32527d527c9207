"""The smoother: forward-backward over a batch, against enumeration and the dense views."""
import math

import numpy as np
import pytest

import dbn
from dbn import _filter_kernels as K
from dbn.dense import dense_smooth
from dbn.transitions import BirthDeath
from test_dynamic import SEED, brute_force, random_stream, small_events, small_model


def batch(model, events):
    """``ForwardFilter.run``'s arrays for events of (t, s, channel, value, scores)."""
    index = model.compiled.channel_index
    width = model.compiled.kmax_obs
    is_soft = np.array([sc is not None for *_, sc in events])
    soft = np.array([np.pad(sc, (0, width - len(sc))) for *_, sc in events if sc is not None]
                    or [np.zeros(width)])
    soft_rows = np.where(is_soft, np.cumsum(is_soft) - 1, -1)
    return ([e[0] for e in events], [e[1] for e in events], [index[e[2]] if e[2] else -1 for e in events],
            [e[3] if e[3] is not None else -1 for e in events], soft, soft_rows)


def rows_of(model, marginals):
    return np.array([np.concatenate([m[v] for v in model.variables]) for m in marginals])


@pytest.mark.parametrize("seed, decorrelation, c_transition", [
    (1, 0.0, None), (2, 0.8, None), (3, 0.0, BirthDeath(tau=1.5)), (4, 0.8, BirthDeath(tau=0.7, clock="distance")),
    (5, 0.8, BirthDeath(tau=1.5, tick=0.7)),
])
def test_smoother_equals_brute_force_over_paths(seed, decorrelation, c_transition):
    model = small_model(decorrelation=decorrelation, c_transition=c_transition)
    events = small_events(model, np.random.default_rng(SEED + seed), 6, move=0.5)
    expected = brute_force(model, events, smoothed=True)
    out, _, status = model.filter().smooth(*batch(model, events), block=2)
    assert np.all(status == K.OK)
    got = model.compiled.out_slices
    for e, marg in enumerate(expected):
        for v, m in marg.items():
            np.testing.assert_allclose(out[e, got[v]], m, rtol=0, atol=1e-12, err_msg=f"{v} event {e} seed {seed}")


@pytest.mark.parametrize("options, length", [
    (dict(rcs_lag=False, camera_mode=False), 60),
    (dict(rcs_lag=True, camera_mode=False, outlier=0.05), 40),
    (dict(), 16),
])
def test_smoother_equals_dense_forward_backward(options, length):
    model = dbn.road_model(**options)
    events = random_stream(np.random.default_rng(SEED), model, length)
    want = rows_of(model, dense_smooth(model, events))
    for block in (1, 7, 1024):  # checkpoints every block events: the same result
        f = model.filter()
        out, logev, status = f.smooth(*batch(model, events), block=block)
        np.testing.assert_allclose(out, want, rtol=0, atol=1e-10, err_msg=f"block {block}")
        filtered = model.filter()
        out_f, logev_f, status_f = filtered.run(*batch(model, events))
        # the filter's columns and end state; the last row is the filtered one
        np.testing.assert_array_equal(logev, logev_f)
        np.testing.assert_array_equal(status, status_f)
        np.testing.assert_array_equal(f.state, filtered.state)
        np.testing.assert_allclose(out[-1], out_f[-1], rtol=0, atol=1e-12)


def test_fixed_lag_rows_equal_whole_batch_smoothing_of_what_they_have_seen():
    model = dbn.road_model(rcs_lag=False, camera_mode=False)
    events = random_stream(np.random.default_rng(SEED + 1), model, 120)
    times = np.array([e[0] for e in events])
    lag = 3.0
    out, _, _ = model.filter().smooth(*batch(model, events), lag=lag)
    window = np.floor((times - times[0]) / lag)
    assert len(np.unique(window)) > 5
    for w in np.unique(window):
        rows = np.flatnonzero(window == w)
        seen = int(np.searchsorted(times, times[0] + (w + 2) * lag, side="left"))
        assert seen > rows[-1]
        want, _, _ = model.filter().smooth(*batch(model, events[:seen]))
        np.testing.assert_allclose(out[rows], want[rows], rtol=0, atol=1e-12, err_msg=f"window {w}")
    # a lag longer than the batch is the whole batch
    whole, _, _ = model.filter().smooth(*batch(model, events))
    np.testing.assert_allclose(model.filter().smooth(*batch(model, events), lag=1e6)[0], whole, rtol=0, atol=1e-13)


def test_rejected_events_take_their_slice_and_change_nothing():
    model = dbn.road_model(rcs_lag=False, camera_mode=False)
    events = random_stream(np.random.default_rng(SEED + 2), model, 40, same_instant=0.0)
    bad = list(events)
    bad.insert(0, (math.nan, 0.0, "camera", 1, None))       # before anything: not finite
    bad.insert(11, (events[9][0] - 1.0, events[9][1], "camera", 1, None))  # time goes backwards
    bad.insert(25, (events[22][0], events[22][1] - 1.0, "camera", 1, None))  # odometer goes backwards
    clean_rows, _, _ = model.filter().smooth(*batch(model, events))
    f = model.filter()
    out, logev, status = f.smooth(*batch(model, bad), block=5)
    assert [status[0], status[11], status[25]] == [K.REJECT_OVERFLOW, K.REJECT_TIME, K.REJECT_DISTANCE]
    keep = np.ones(len(bad), bool)
    keep[[0, 11, 25]] = False
    np.testing.assert_allclose(out[keep], clean_rows, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(out[11], out[10])
    np.testing.assert_array_equal(out[25], out[24])
    np.testing.assert_allclose(out[0], out[1], rtol=0, atol=1e-12)  # the prior, given what follows
    assert np.isnan(logev[0]) and np.isnan(logev[11])
    filtered = model.filter()
    filtered.run(*batch(model, bad))
    np.testing.assert_array_equal(f.state, filtered.state)


def test_a_second_batch_goes_on_from_the_filter_state():
    """Smoothing a batch after filtering an earlier one conditions on the past through the filter state."""
    model = dbn.road_model(rcs_lag=False, camera_mode=False)
    events = random_stream(np.random.default_rng(SEED + 3), model, 50)
    whole, _, _ = model.filter().smooth(*batch(model, events))
    f = model.filter()
    f.run(*batch(model, events[:20]))
    out, _, _ = f.smooth(*batch(model, events[20:]))
    # the rows of the second batch are the whole drive's, except that the first batch's rows were not revised
    np.testing.assert_allclose(out, whole[20:], rtol=0, atol=1e-12)


def test_smooth_arguments_are_checked():
    model = dbn.road_model(rcs_lag=False, camera_mode=False)
    events = random_stream(np.random.default_rng(SEED), model, 5)
    for lag in (0.0, -1.0, math.inf, math.nan, 1e-20, "x"):  # 1e-20: more windows than an int64 counts
        with pytest.raises(ValueError, match="lag must be at least 1e-06 seconds"):
            model.filter().smooth(*batch(model, events), lag=lag)
    with pytest.raises(ValueError, match="block must be at least 1"):
        model.filter().smooth(*batch(model, events), block=0)
    out, logev, status = model.filter().smooth([], [], [], [])
    assert out.shape == (0, model.compiled.n_out) and logev.shape == status.shape == (0,)


# -- replay ----------------------------------------------------------------------
@pytest.fixture(scope="module")
def drive():
    from streams.scenarios import simulate_scenario

    return simulate_scenario("rain", seed=47)  # a seed no figure is tuned on


def test_a_smoothed_replay_revises_the_probabilities_only(drive):
    import pyarrow.compute as pc

    from streams import replay_table
    from streams.replay import PROB_COLUMNS

    log, _ = drive
    log = log.filter(pc.less(log.column("t"), 40.0))
    filtered = replay_table(log)
    smoothed = replay_table(log, smooth="drive")
    assert smoothed.num_rows == filtered.num_rows
    for name in ("drive", "t", "sensor", "status", "detail", "log_evidence"):
        assert smoothed.column(name).equals(filtered.column(name)), name
    assert smoothed.schema.metadata[b"roadbn.smooth"] == b"drive"
    assert filtered.schema.metadata[b"roadbn.smooth"] == b"none"
    p_s = np.column_stack([smoothed.column(c).to_numpy() for c in PROB_COLUMNS])
    p_f = np.column_stack([filtered.column(c).to_numpy() for c in PROB_COLUMNS])
    assert np.abs(p_s - p_f).max() > 0.1  # later readings do move earlier beliefs
    np.testing.assert_allclose(p_s[-1], p_f[-1], rtol=0, atol=1e-9)  # nothing comes after the last
    # a lag longer than the drive is the whole drive; the mu statistics follow the probabilities
    long = replay_table(log, smooth=1e4)
    np.testing.assert_allclose(np.column_stack([long.column(c).to_numpy() for c in PROB_COLUMNS]), p_s,
                               rtol=0, atol=1e-12)
    assert not smoothed.column("mu_mean").equals(filtered.column("mu_mean"))
    # a grid too
    grid = replay_table(log, every=0.5, smooth=2.0)
    assert grid.num_rows == replay_table(log, every=0.5).num_rows


def test_smoothing_is_more_accurate_than_filtering(drive):
    from streams import replay_table
    from streams.evaluation import evaluate

    log, truth = drive
    figures = {how: evaluate(replay_table(log, smooth=how), truth).rows()[-1][1]
               for how in (None, 5.0, "drive")}
    for how in (5.0, "drive"):
        assert figures[how]["acc_W"] > figures[None]["acc_W"], figures
        assert figures[how]["acc_R"] >= figures[None]["acc_R"], figures


def test_smoothing_arguments_are_checked(tmp_path, drive, capsys):
    from streams import replay_table
    from streams.baseline import StaticBaseline
    from streams.cli import main
    from streams.replay import LogError

    log, _ = drive
    for bad in (0, -2.0, math.inf, "whole", True, 1e-20):
        with pytest.raises(LogError, match="--smooth must be 'drive' or a lag of at least 1e-06 seconds"):
            replay_table(log, smooth=bad)
    with pytest.raises(LogError, match="smoothing needs roadbn's dynamic filter, not StaticBaseline"):
        replay_table(log, smooth="drive", make_filter=StaticBaseline)
    import pyarrow.parquet as pq

    pq.write_table(log, tmp_path / "log.parquet")
    assert main(["replay", str(tmp_path / "log.parquet"), "-o", str(tmp_path / "e.parquet"), "--smooth", "soon"]) != 0
    assert "--smooth must be 'drive' or a lag of at least 1e-06 seconds, got 'soon'" in capsys.readouterr().err
    assert not (tmp_path / "e.parquet").exists()


@pytest.mark.parametrize("k", [2, 3, 4])
@pytest.mark.parametrize("outer, inner", [(5, 1), (3, 3), (2, 8), (1, 19)])
@pytest.mark.parametrize("ncfg", [1, 3])
def test_relaxation_kernels_are_the_dense_kernel_and_its_transpose(k, outer, inner, ncfg):
    # p[o, x, i] -> stay p[o, x, i] + move C[cfg(o, i), x] sum_x' p[o, x', i], and its transpose, on every
    # path (short and long inner runs, two to four states, one target or one per configuration)
    from dbn import _smoother_kernels as S
    rng = np.random.default_rng(SEED + 7 * k + inner)
    table = rng.dirichlet(np.ones(k), ncfg)
    cfg = rng.integers(0, ncfg, (outer, inner))
    full = np.transpose(table[cfg], (0, 2, 1))              # C[cfg(o, i), x] laid out like the state
    mf = np.concatenate([table.ravel(), full.ravel()])
    mi = cfg.ravel().astype(np.int64)
    stay, move = K.stay_move(0.3)
    dense = np.zeros((outer, inner, k, k))                  # per column: K[x, x'] from x to x'
    for o in range(outer):
        for i in range(inner):
            dense[o, i] = stay * np.eye(k) + move * np.outer(np.ones(k), table[cfg[o, i]])
    p = rng.random((outer, k, inner))
    want = np.einsum("oxi,oixy->oyi", p, dense)
    got = p.ravel().copy()
    K.relax(got, outer, k, inner, stay, move, mf, 0, ncfg, mi, 0, ncfg * k, np.empty(inner))
    np.testing.assert_allclose(got.reshape(p.shape), want, rtol=1e-14, atol=0)
    want_t = np.einsum("oixy,oyi->oxi", dense, p)
    got_t = p.ravel().copy()
    S.relax_t(got_t, outer, k, inner, stay, move, mf, 0, ncfg, ncfg * k, np.empty(inner))
    np.testing.assert_allclose(got_t.reshape(p.shape), want_t, rtol=1e-14, atol=0)

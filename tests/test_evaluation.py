"""roadbn evaluate: every figure against a hand computation on a small table (and scipy's Wasserstein
distance), the truth-grid alignment, missing columns and bad truth tables."""
import json
import math

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from scipy.stats import wasserstein_distance

from streams.cli import main
from streams.evaluation import (TABLE4_WIDTH, EvaluationError, detection_delays, evaluate, expected_calibration_error,
                                mu_class)
from streams.replay import PROB_COLUMNS


def estimates(drive, t, r, w, mu, lo, hi):
    """An estimate table with the given R, W and mu_max posteriors (T and P uniform)."""
    n = len(t)
    cols = {"drive": [drive] * n, "t": np.asarray(t, float), "sensor": ["camera"] * n, "status": ["ok"] * n}
    probs = np.concatenate([r, w, np.full((n, 4), 0.25), np.full((n, 2), 0.5), mu], axis=1)
    for j, name in enumerate(PROB_COLUMNS):
        cols[name] = probs[:, j]
    cols.update(mu_mean=np.full(n, 0.5), mu_lo90=np.asarray(lo, float), mu_hi90=np.asarray(hi, float),
                log_evidence=np.zeros(n))
    return pa.table(cols)


R0 = np.array([[0.7, 0.2, 0.1], [0.2, 0.5, 0.3], [0.05, 0.05, 0.9]])
W0 = np.array([[0.95, 0.04, 0.01], [0.3, 0.6, 0.1], [0.2, 0.2, 0.6]])
MU0 = np.array([np.eye(8)[6] * 0.5 + np.eye(8)[5] * 0.5, np.eye(8)[2], np.full(8, 1 / 8)])


@pytest.fixture
def small():
    """Estimates at t = 0, 1, 2; truth at 0.5 (scored with row 0), 1.0 (row 1), 1.7 (row 1), 2.5 (row 2),
    and -1 (before the first estimate: not scored)."""
    est = estimates("d", [0.0, 1.0, 2.0], R0, W0, MU0, [0.8, 0.3, 0.1], [1.1, 0.5, 1.2])
    truth = pa.table({"drive": ["d"] * 5, "t": [-1.0, 0.5, 1.0, 1.7, 2.5],
                      "R": ["asphalt", "asphalt", "concrete", "asphalt", "cobblestone"],
                      "W": ["dry", "dry", "wet", "snow", "wet"],
                      "mu_max": [1.0, 0.95, 0.4, 0.2, None]})
    return est, truth


def test_every_figure_by_hand(small):
    est, truth = small
    ev = evaluate(est, truth)
    f = ev.drives["d"]
    post_r, true_r = R0[[0, 1, 1, 2]], np.array([0, 1, 0, 2])
    post_w, true_w = W0[[0, 1, 1, 2]], np.array([0, 1, 2, 1])
    assert (f["samples"], f["unscored"]) == (4, 1)
    # pavement: the sample of true snow (t = 1.7) is left out of the accuracy, kept in the Hellinger mean
    assert f["pavement_samples"] == 3 and f["acc_R"] == pytest.approx(3 / 3)
    assert f["hellinger_R"] == pytest.approx(np.mean(np.sqrt(1 - np.sqrt(post_r[range(4), true_r]))))
    assert f["acc_W"] == pytest.approx(2 / 4)
    assert f["hellinger_W"] == pytest.approx(np.mean(np.sqrt(1 - np.sqrt(post_w[range(4), true_w]))))
    # mu: the sample at 2.5 has no mu_max; classes of 0.95, 0.4, 0.2 are mu7, mu3, mu2
    mus, posts = [0.95, 0.4, 0.2], MU0[[0, 1, 1]]
    w1 = [wasserstein_distance(np.arange(8), [c], p, [1.0]) for p, c in zip(posts, mu_class(np.array(mus)))]
    assert f["wasserstein_mu"] == pytest.approx(np.mean(w1))
    assert f["coverage_mu90"] == pytest.approx(2 / 3)  # 0.95 in [0.8, 1.1], 0.4 in [0.3, 0.5], 0.2 not
    assert f["width_mu90"] == pytest.approx(np.mean([0.3, 0.2, 0.2]))
    # calibration of W: confidences 0.95, 0.6, 0.6, 0.6 (right, right, wrong, wrong)
    assert f["ece_W"] == pytest.approx((abs(1 - 0.95) * 1 + abs(1 / 3 - 0.6) * 3) / 4)
    assert f["confident_wrong_W"] == 0.0 and f["confident_wrong_R"] == 0.0
    assert f["ece_R"] == pytest.approx((abs(1 - 0.7) + abs(1 - 0.5) + abs(1 - 0.9)) / 3)
    # one drive: the pooled figures are the drive's
    assert ev.pooled == f
    assert "drive 'd': 1 truth samples before the first estimate are not scored" in ev.notes


def test_the_figures_after_a_friction_observer_estimate_by_hand(small):
    """The *_fo figures take the samples within 100 m of driving after the last used observer
    estimate (a rejected one does not count), against Table 4's width given the true R and W."""
    est, truth = small
    est = est.set_column(2, "sensor", pa.array(["friction_observer", "camera", "friction_observer"]))
    est = est.set_column(3, "status", pa.array(["ok", "ok", "rejected"]))
    truth = truth.append_column("distance", pa.array([0.0, 50.0, 120.0, 160.0, 400.0]))
    f = evaluate(est, truth).drives["d"]
    # the estimate at t = 0 sits at 33 m (interpolated): samples at 50 and 120 m are within 100 m,
    # 160 m is not, and the rejected estimate at t = 2 does not restart the count
    assert f["coverage_mu90_fo"] == pytest.approx(1.0) and f["width_mu90_fo"] == pytest.approx((0.3 + 0.2) / 2)
    table4 = np.mean([TABLE4_WIDTH[0, 0], TABLE4_WIDTH[1, 1]])
    assert f["table4_width_mu90_fo"] == pytest.approx(table4)
    assert f["narrowing_mu90_fo"] == pytest.approx(1 - 0.25 / table4)
    assert evaluate(*small).drives["d"]["coverage_mu90_fo"] is None  # no distance: not computed


def test_pooled_over_drives(small):
    est, truth = small
    est2 = estimates("e", [0.0], R0[[2]], W0[[2]], MU0[[2]], [0.0], [1.2])
    truth2 = pa.table({"drive": ["e"], "t": [3.0], "R": ["cobblestone"], "W": ["dry"], "mu_max": [0.5]})
    ev = evaluate(pa.concat_tables([est, est2]), pa.concat_tables([truth, truth2]))
    assert set(ev.drives) == {"d", "e"}
    assert ev.pooled["samples"] == 5 and ev.pooled["pavement_samples"] == 4
    assert ev.pooled["acc_W"] == pytest.approx(2 / 5)  # drive e: W predicted snow, truth dry
    assert ev.pooled["coverage_mu90"] == pytest.approx(3 / 4)
    rows = ev.to_csv().splitlines()
    assert rows[0].startswith("drive,samples,unscored") and rows[-1].startswith("(pooled),5,1,4,")


def test_expected_calibration_error_by_hand():
    conf = np.array([0.95, 0.91, 0.55, 0.52, 0.05 + 0.3])
    right = np.array([True, False, True, True, False])
    # bins: [0.9, 1.0): 0.95, 0.91 (acc 1/2, conf 0.93); [0.5, 0.6): 0.55, 0.52 (acc 1, conf 0.535); [0.3, 0.4): 0.35
    want = (2 * abs(0.5 - 0.93) + 2 * abs(1 - 0.535) + abs(0 - 0.35)) / 5
    assert expected_calibration_error(conf, right) == pytest.approx(want)
    assert expected_calibration_error(np.array([1.0]), np.array([True])) == 0.0


def test_detection_delays_by_hand():
    t = np.arange(0, 6.0, 0.5)
    true = np.array([0, 0, 1, 1, 1, 1, 1, 1, 2, 2, 2, 2])
    # change at t = 1.0 to 1: right at 1.5, wrong at 2.0, right from 2.5 on and for 1 s: delay 1.5
    # change at t = 4.0 to 2: right from 4.0, but the drive ends at 5.5: 1.5 s right, delay 0
    pred = np.array([0, 0, 0, 1, 0, 1, 1, 1, 2, 2, 2, 2])
    np.testing.assert_allclose(detection_delays(t, true, pred, hold=1.0), [1.5, 0.0])
    # right only 0.5 s before the drive ends: not confirmed
    pred2 = pred.copy()
    pred2[8:11] = 0
    out = detection_delays(t, true, pred2, hold=1.0)
    assert out[0] == 1.5 and math.isnan(out[1])
    assert len(detection_delays(t, np.zeros(12, int), pred)) == 0


def test_missing_truth_and_estimate_columns(small):
    est, truth = small
    ev = evaluate(est.drop_columns(["mu_lo90", "mu_hi90"]), truth.drop_columns(["R"]))
    f = ev.pooled
    assert f["acc_R"] is None and f["hellinger_R"] is None and f["changes_R"] is None
    assert f["acc_W"] is not None and f["wasserstein_mu"] is not None and f["coverage_mu90"] is None
    assert any("no column R" in n for n in ev.notes) and any("mu_max interval" in n for n in ev.notes)
    assert "   -" in ev.to_text()
    json.loads(ev.to_json())  # None as null, never NaN


def test_an_event_log_is_not_an_estimate_table_and_stale_estimates_get_a_note(small):
    est, truth = small
    events = est.select(["drive", "t", "sensor"])
    with pytest.raises(EvaluationError, match="no posterior columns .*: not an estimate table"):
        evaluate(events, truth)
    later = truth.set_column(1, "t", pa.array([-1.0, 0.5, 1.0, 1.7, 30.0]))
    assert "drive 'd': 1 truth samples more than 10 s after the last estimate are scored against it" \
        in evaluate(est, later).notes


def test_truth_without_drive_scores_a_single_drive(small):
    est, truth = small
    assert evaluate(est, truth.drop_columns(["drive"])).pooled == evaluate(est, truth).pooled
    two = pa.concat_tables([est, estimates("e", [0.0], R0[[0]], W0[[0]], MU0[[0]], [0.0], [1.0])])
    with pytest.raises(EvaluationError, match="no column 'drive' but the estimates hold 2 drives"):
        evaluate(two, truth.drop_columns(["drive"]))


@pytest.mark.parametrize("column, value, message", [
    ("W", "slush", r"row 2: column 'W' is 'slush'; it must be one of dry, wet, snow"),
    ("mu_max", -0.3, r"row 2: column 'mu_max' is -0.3; it must be a friction coefficient within 0..2"),
    ("mu_max", 80.0, r"row 2: column 'mu_max' is 80; it must be a friction coefficient within 0..2 \(not percent"),
    ("t", math.nan, r"row 2: column 't' is empty or not finite"),
])
def test_bad_truth_rows_are_named(small, column, value, message):
    est, truth = small
    values = truth.column(column).to_pylist()
    values[2] = value
    bad = truth.set_column(truth.column_names.index(column), column, pa.array(values, truth.schema.field(column).type))
    with pytest.raises(EvaluationError, match=message):
        evaluate(est, bad)


def test_roadbn_evaluate_command(small, tmp_path, capsys):
    est, truth = small
    pq.write_table(est, tmp_path / "est.parquet")
    pq.write_table(truth, tmp_path / "truth.parquet")
    assert main(["evaluate", str(tmp_path / "est.parquet"), str(tmp_path / "truth.parquet"),
                 "--format", "json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["drives"]["d"]["acc_R"] == 1.0 and out["pooled"] == out["drives"]["d"]
    assert main(["evaluate", str(tmp_path / "est.parquet"), str(tmp_path / "truth.parquet"),
                 "-o", str(tmp_path / "fig.csv"), "--format", "csv", "--plot", str(tmp_path / "fig.png")]) == 0
    assert (tmp_path / "fig.csv").read_text().startswith("drive,samples")
    assert (tmp_path / "fig.png").stat().st_size > 1000
    pq.write_table(truth.drop_columns(["R", "W", "mu_max"]), tmp_path / "empty.parquet")
    assert main(["evaluate", str(tmp_path / "est.parquet"), str(tmp_path / "empty.parquet")]) == 2
    assert "none of the columns R, W, mu_max" in capsys.readouterr().err
    assert main(["evaluate", str(tmp_path / "est.parquet"), str(tmp_path / "missing.parquet")]) == 2
    assert "no such file" in capsys.readouterr().err

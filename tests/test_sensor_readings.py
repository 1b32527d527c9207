"""Sensor models: readings land on the right class; invalid readings are named."""
import numpy as np
import pytest

import dbn
from sensors import AcousticSensor, AirTemperature, Camera, FrictionClass

SEED = 99


def test_camera_labels_indices_and_scores():
    cam = Camera()
    assert cam.evidence("CW").state == 3
    assert cam.evidence(6).state == 6
    assert cam.evidence(np.int64(2)).state == 2
    scores = np.full(7, 0.1)
    scores[4] = 0.4
    np.testing.assert_array_equal(cam.evidence(scores=scores).likelihood, scores)


@pytest.mark.parametrize("value, scores, message", [
    (7, None, "must be an integer 0-6"),
    (2.5, None, "must be an integer 0-6"),
    (float("nan"), None, "not finite"),
    ("snow", None, "unknown label 'snow'"),
    (None, [0.5, 0.5], "need 7 entries"),
    (None, [0.2] * 7, "must sum to 1"),
    (None, [-0.1, 0.3, 0.2, 0.2, 0.2, 0.1, 0.1], "non-negative"),
    (True, None, "not a number"),
])
def test_camera_rejects(value, scores, message):
    with pytest.raises(ValueError, match=f"camera: .*{message}"):
        Camera().evidence(value, scores=scores)


def test_camera_sampling_follows_its_matrices():
    cam = Camera()
    rng = np.random.default_rng(SEED)
    labels = [cam.sample("concrete", "wet", rng) for _ in range(4000)]
    freq = np.bincount(labels, minlength=7) / len(labels)
    np.testing.assert_allclose(freq, cam.nominal[3], rtol=0, atol=0.02)
    labels = [cam.sample("concrete", "wet", rng, degraded=True) for _ in range(4000)]
    assert np.mean(np.array(labels) == 6) == pytest.approx(cam.degraded[3, 6], abs=0.03)
    s = cam.sample_scores(3, rng)
    assert s.argmax() == 3 and s.sum() == pytest.approx(1.0)


def test_acoustic_levels_to_classes():
    rcs = AcousticSensor()
    assert [rcs.classify(v) for v in (0, 1499, 1500, 7999, 8000, 65535)] == [0, 0, 1, 1, 2, 2]
    for bad, message in ((-1, "outside the 16-bit range"), (65536, "outside"), (float("inf"), "not finite"),
                         ("wet", "not a number")):
        with pytest.raises(ValueError, match=f"rcs_left: .*{message}"):
            rcs.classify(bad)
    with pytest.raises(ValueError, match="thresholds"):
        AcousticSensor(thresholds=(9000, 8000))


def test_acoustic_sampling_lands_in_the_drawn_class():
    rcs = AcousticSensor("rcs_right")
    rng = np.random.default_rng(SEED)
    table = dbn.paper_network().cpts["S_RCS2"].table
    classes = [rcs.classify(rcs.sample("wet", "asphalt", rng)) for _ in range(4000)]
    np.testing.assert_allclose(np.bincount(classes, minlength=3) / 4000, table[1, 0], rtol=0, atol=0.025)
    assert all(rcs.classify(rcs.sample("dry", "cobblestone", rng)) < 2 for _ in range(200))


def test_air_temperature_is_soft_near_an_edge():
    air = AirTemperature()
    lik = air.likelihood(0.2)
    assert lik.argmax() == 1 and 0.5 < lik[1] < 0.8 and lik[2] > 0.2  # not certainly above 0 degC
    np.testing.assert_allclose(air.likelihood(15.0), [1, 0, 0, 0], atol=1e-12)
    assert air.likelihood(-30.0).argmax() == 3
    assert air.likelihood(-10.0).argmax() == 2
    for bad, message in ((float("nan"), "not finite"), (99.0, "outside the valid range"), (None, "not a number")):
        with pytest.raises(ValueError, match=f"air.temperature: .*{message}"):
            air.likelihood(bad)


def test_friction_estimate_to_class():
    fo = FrictionClass()
    assert [fo.classify(m) for m in (0.0, 0.149, 0.15, 0.61, 1.19, 1.2, 1.5)] == [0, 0, 1, 4, 7, 7, 7]
    with pytest.raises(ValueError, match="friction observer: estimate -0.1 is outside"):
        fo.classify(-0.1)
    rng = np.random.default_rng(SEED)
    assert all(0.0 <= fo.sample(5, rng) <= 1.2 for _ in range(100))


def test_evidence_feeds_the_filter():
    f = dbn.road_model().filter()
    for t, ev in enumerate([Camera().evidence("AW"), AcousticSensor().evidence(30000),
                            AirTemperature().evidence(8.0), FrictionClass().evidence(0.7)]):
        assert f.step(0.1 * t, 1.0 * t, ev.channel, ev.state, ev.likelihood) == 0
    assert f.marginals()["W"].argmax() == 1

"""The simulated camera's errors come in episodes whose frames, one by one, still follow the confusion matrix."""
import math

import numpy as np
import pytest

from sensors.camera_episodes import CameraEpisodes, camera_labels, glare_mask
from sensors.readings import Camera
from streams.scenarios import simulate_scenario


def _runs(flags: np.ndarray) -> np.ndarray:
    d = np.diff(np.r_[0, flags.astype(int), 0])
    return np.flatnonzero(d == -1) - np.flatnonzero(d == 1)


@pytest.mark.parametrize("true_class", [0, 3, 5])
def test_each_frame_follows_the_matrix_row_and_errors_come_in_runs(true_class):
    cam = Camera()
    n, rate = 150_000, 15.0
    times = np.arange(n) / rate
    truth = np.full(n, true_class)
    row = cam.nominal[true_class]
    labels = camera_labels(truth, times, np.repeat(row[None], n, 0), np.random.default_rng(3))
    freq = np.bincount(labels, minlength=7) / n
    assert np.abs(freq - row).max() < 0.01, (freq, row)
    runs = _runs(labels != truth) / rate
    ep = CameraEpisodes()
    # the median episode is the log-normal's median, and its length in frames starts at one frame
    assert ep.error_median * 0.8 < np.median(runs) < ep.error_median * 1.4
    assert runs.min() == pytest.approx(1 / rate)
    # an independent camera with the same row errs in runs of about 1 / (1 - error) frames, far shorter
    independent = camera_labels(truth, times, np.repeat(row[None], n, 0), np.random.default_rng(3),
                                CameraEpisodes(error_median=0))
    assert np.abs(np.bincount(independent, minlength=7) / n - row).max() < 0.01
    assert np.median(_runs(independent != truth)) <= 1


def test_an_episode_ends_when_the_road_under_the_camera_changes():
    n = 3000
    times = np.arange(n) / 15.0
    truth = (np.arange(n) // 7) % 2  # the class under the camera changes every 7 frames
    rows = np.array([[0.5, 0, 0, 0, 0, 0, 0.5], [0, 0.5, 0.5, 0, 0, 0, 0]])[truth]  # wrong: S, or CD
    labels = camera_labels(truth, times, rows, np.random.default_rng(0),
                           CameraEpisodes(error_median=100.0, error_max=100.0, glare_interval=math.inf))
    err = labels != truth
    assert 0.4 < err.mean() < 0.6  # the rows' error mass, although no episode runs its course
    # episodes 100 s long would hold for the whole drive; each one ends at the next change instead
    assert np.all(labels[truth == 0] != 2) and np.all(labels[truth == 1] != 6)
    assert np.all(labels[err & (truth == 0)] == 6) and np.all(labels[err & (truth == 1)] == 2)


def test_glare_comes_in_episodes_of_the_documented_length():
    ep = CameraEpisodes(glare_interval=60.0, glare_median=5.0, glare_spread=0.5)
    times = np.arange(0, 200_000.0, 1 / 15)
    mask = glare_mask(times, ep, np.random.default_rng(1))
    runs = _runs(mask) / 15
    assert 4.5 < np.median(runs) < 5.5
    mean = 5.0 * math.exp(0.5 ** 2 / 2)
    assert mask.mean() == pytest.approx(mean / (mean + 60.0), rel=0.05)
    assert not glare_mask(times[:100], CameraEpisodes(glare_interval=math.inf), np.random.default_rng(1)).any()


@pytest.mark.parametrize("bad", [{"error_median": -1.0}, {"glare_interval": 0.0}, {"glare_spread": float("nan")},
                                 {"error_max": "long"}])
def test_bad_episode_parameters_are_named(bad):
    with pytest.raises(ValueError, match=f"camera episodes: {next(iter(bad))}"):
        CameraEpisodes(**bad)


def test_every_scenario_draws_its_camera_errors_in_episodes():
    log, truth = simulate_scenario("rain", seed=4)
    cam = log.filter(np.asarray(log.column("sensor").to_pylist()) == "camera")
    t = cam.column("t").to_numpy()
    labels = cam.column("value").to_numpy().astype(int)
    # the truth's class under the camera: compare labels with the run's own most frequent label per stretch
    # of constant truth, so that the test needs no look-ahead
    rt = truth.column("t").to_numpy()
    key = np.array([f"{r}/{w}" for r, w in zip(truth.column("R").to_pylist(), truth.column("W").to_pylist())])
    stretch = np.cumsum(np.r_[True, key[1:] != key[:-1]])[np.searchsorted(rt, t).clip(0, len(rt) - 1)]
    mode = {s: np.bincount(labels[stretch == s]).argmax() for s in np.unique(stretch)}
    wrong = labels != np.array([mode[s] for s in stretch])
    assert 0.01 < wrong.mean() < 0.3
    assert _runs(wrong).mean() > 2.0  # independent errors at these rates would average under 1.3 frames

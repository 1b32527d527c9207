"""Simulated camera labels whose errors come in episodes, as a real classifier's do.

A road-surface classifier does not err frame by frame independently: a
reflection, a shadow or a cloud of spray makes it read the same wrong class
for a run of frames, from a few frames to seconds, and glare puts it into a
degraded mode for longer. :func:`camera_labels` draws a drive's labels so:

* **Error episodes.** Outside an episode the camera reads the true class. At
  each frame an episode starts with the probability that makes the fraction
  of frames in error equal to the confusion matrix's off-diagonal mass for
  the true class (so each frame's label, on its own, still follows the
  matrix's row); the episode holds one wrong label, drawn from the row's
  off-diagonal entries, for a log-normal duration (median ``error_median``
  seconds, log-standard deviation ``error_spread``, at most ``error_max``),
  and ends early when the true class under the camera changes.
* **Degraded-mode episodes.** Glare comes after an exponentially distributed
  time with mean ``glare_interval`` seconds and lasts a log-normal time
  (median ``glare_median``, log-standard deviation ``glare_spread``); during
  it the rows are the degraded matrix's, with the same error episodes.

``CameraEpisodes(error_median=0)`` draws every frame independently (the
matrix's row at each frame), and ``glare_interval=math.inf`` never degrades.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from .readings import _draw


@dataclass(frozen=True)
class CameraEpisodes:
    """The duration distributions of the simulated camera's error and glare episodes (seconds).

    Defaults: error episodes of median 0.4 s (log-sd 0.9: 90 % of them last 0.1-1.8 s, 1-27
    frames at 15 Hz), glare every 3 minutes on average for a median 6 s (log-sd 0.7: 2-19 s).
    """

    error_median: float = 0.4
    error_spread: float = 0.9
    error_max: float = 10.0
    glare_interval: float = 180.0
    glare_median: float = 6.0
    glare_spread: float = 0.7

    def __post_init__(self):
        for name, value in asdict(self).items():
            if not (isinstance(value, (int, float)) and value >= 0 and not math.isnan(value)):
                raise ValueError(f"camera episodes: {name} must be a number >= 0, got {value!r}")
        if self.glare_interval == 0:
            raise ValueError("camera episodes: glare_interval must be > 0 s (math.inf: no glare)")

    @property
    def error_mean(self) -> float:
        """Mean duration of an error episode before truncation at ``error_max`` [s]."""
        return min(self.error_median * math.exp(self.error_spread ** 2 / 2), self.error_max)


def glare_mask(times: np.ndarray, episodes: CameraEpisodes, rng: np.random.Generator) -> np.ndarray:
    """Which of the frame ``times`` fall inside a degraded-mode (glare) episode."""
    times = np.asarray(times, float)
    degraded = np.zeros(times.shape, bool)
    if not len(times) or math.isinf(episodes.glare_interval):
        return degraded
    t = times[0] + rng.exponential(episodes.glare_interval)
    while t <= times[-1]:
        end = t + episodes.glare_median * math.exp(episodes.glare_spread * rng.standard_normal())
        degraded |= (times >= t) & (times < end)
        t = end + rng.exponential(episodes.glare_interval)
    return degraded


def camera_labels(truth: np.ndarray, times: np.ndarray, rows: np.ndarray, rng: np.random.Generator,
                  episodes: CameraEpisodes = CameraEpisodes()) -> np.ndarray:
    """Label indices of the frames at ``times`` (increasing, seconds) whose true class is ``truth[k]``
    and whose label distribution is ``rows[k]`` (the confusion row of the frame's true class in the
    camera's current mode, as a (frames, classes) array), with errors in episodes (module docstring)."""
    truth = np.asarray(truth, np.int64)
    times = np.asarray(times, float)
    rows = np.asarray(rows, float)
    n = len(truth)
    if not (times.shape == (n,) and rows.shape[0] == n):
        raise ValueError(f"camera_labels: {n} true classes, {times.shape} times and {rows.shape} rows")
    labels = truth.copy()
    if episodes.error_median == 0:
        for k in range(n):
            labels[k] = _draw(rng, rows[k])
        return labels
    # frames left in each frame's stretch of one true class and one row: an episode cannot outlast it
    same = np.r_[(truth[1:] == truth[:-1]) & np.all(rows[1:] == rows[:-1], axis=1), False]
    left = np.empty(n)
    run = 0
    for k in range(n - 1, -1, -1):
        run = run + 1 if same[k] else 1
        left[k] = run
    label = -1  # the current episode's wrong label, -1 outside an episode
    end = -math.inf
    for k in range(n):
        row, c = rows[k], truth[k]
        if label >= 0 and times[k] < end and same[k - 1]:
            labels[k] = label
            continue
        label = -1
        wrong = 1.0 - row[c]
        if wrong <= 0.0:
            continue
        # mean episode length in frames, m (within what is left of the stretch); an episode starts with
        # probability q per frame outside one, so that the fraction of frames in error,
        # m / (m + (1 - q) / q), is the row's off-diagonal mass
        dt = times[k + 1] - times[k] if k + 1 < n else (times[k] - times[k - 1] if k else 1.0)
        m = min(max(1.0, 0.5 + episodes.error_mean / max(dt, 1e-9)), left[k])
        q = 1.0 if wrong >= 1.0 else wrong / (wrong + m * (1.0 - wrong))
        if rng.random() >= q:
            continue
        off = row.copy()
        off[c] = 0.0
        label = _draw(rng, off)
        labels[k] = label
        end = times[k] + min(episodes.error_median * math.exp(episodes.error_spread * rng.standard_normal()),
                             episodes.error_max)
    return labels

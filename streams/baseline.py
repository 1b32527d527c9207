"""The paper's static method and the camera alone, in the same replay machinery as the dynamic filter.

Both follow the interface of :class:`~streams.filter.RoadFilter` (``update``,
``predict``, ``current``), so that :func:`streams.replay.replay` runs them.

* :class:`StaticBaseline` (paper, section 6): at each sample the latest value
  of every sensor is evidence in the static network; the camera is
  synchronised by the delay d_t = s / v_t (s = 6.3 m), and the friction
  observer counts only while it is emitting (its latest estimate is at most
  ``fo_hold`` seconds old).
* :class:`CameraOnly`: the camera's latest (delayed) label split into pavement
  and weather; a snow label says nothing of the pavement (uniform over the
  three, as the paper spreads the snow score).
"""
from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence

import numpy as np

import dbn
import dbn.road
from dbn.paper import CAMERA_CLASSES
from sensors import Evidence

from .config import load_config
from .filter import (Posterior, Posteriors, ReadingList, _value, apply_event, event_time, read, rejected,
                     sensor_names)

_PAVEMENT_OF = {"AD": 0, "AW": 0, "CD": 1, "CW": 1, "CbD": 2, "CbW": 2}
_WEATHER_OF = {"AD": 0, "AW": 1, "CD": 0, "CW": 1, "CbD": 0, "CbW": 1, "S": 2}


class _Synchronised:
    """The latest reading of every sensor, and the camera frame delayed by d_t = s / v_t."""

    def __init__(self, config):
        self.look_ahead = config.look_ahead
        self.readers = config.readers()
        self.frames: deque = deque()  # (t, evidence)
        self.latest: dict = {}
        self.speed = math.nan
        self.t = -math.inf

    def check(self, t: float, sensor: str, value: str | float | None,
              scores: Sequence[float] | np.ndarray | None) -> tuple:
        """A reading as (sensor, speed or evidence), or ``ValueError``; nothing changes."""
        event_time(t)
        channel, state, lik = read(self.readers, sensor, value, scores)
        return sensor, (state if channel == "speed" else Evidence(channel, state, lik))

    def take(self, t: float, reading: tuple) -> None:
        t = float(t)
        sensor, x = reading
        if sensor == "speed":
            self.speed = x
        elif sensor == "camera":
            self.frames.append((t, x))
        else:
            self.latest[sensor] = (t, x)
        self.t = max(self.t, t)

    def camera(self) -> Evidence | None:
        """The frame that shows the road under the vehicle now: taken d_t = s / v_t ago."""
        delay = self.look_ahead / self.speed if self.speed > 0 else 0.0
        while len(self.frames) > 1 and self.frames[1][0] <= self.t - delay:
            self.frames.popleft()
        if self.frames and self.frames[0][0] <= self.t - delay:
            return self.frames[0][1]
        return None


class _PerSample:
    """The filter interface of replay for a method that answers from the latest readings alone."""

    sync: _Synchronised

    @property
    def latest(self) -> float:
        return self.sync.t

    def _posterior(self, status="ok") -> Posterior:
        raise NotImplementedError

    def update(self, t: float, sensor: str, value: str | float | None = None,
               scores: Sequence[float] | np.ndarray | None = None) -> Posterior:
        self.sync.take(t, self.sync.check(t, sensor, value, scores))
        return self._posterior()

    def parse(self, t: float, sensor: str, value: str | float | None,
              scores: Sequence[float] | np.ndarray | None = None) -> tuple | str:
        try:
            return self.sync.check(t, sensor, _value(value, scores), scores)
        except ValueError as err:
            return f"rejected: {err}"

    def parse_many(self, times: Sequence[float] | np.ndarray, sensors: Sequence[str],
                   values: Sequence[str | float | None] | np.ndarray,
                   scores: Sequence[Sequence[float] | np.ndarray | None] | None = None) -> ReadingList:
        scores = [None] * len(times) if scores is None else scores
        values = values.tolist() if isinstance(values, np.ndarray) else values
        return ReadingList(self.parse(t, s, v, sc) for t, s, v, sc in zip(np.asarray(times).tolist(),
                                                                          sensor_names(sensors), values, scores))

    def as_readings(self, parsed: list) -> ReadingList:
        return ReadingList(parsed)

    def run_final(self, times: Sequence[float] | np.ndarray, readings: list[tuple | str]) -> Posteriors:
        posts = []
        for t, reading in zip(np.asarray(times, dtype=np.float64).tolist(), readings):
            if isinstance(reading, str):
                posts.append(rejected(self.current(), t, reading))
            elif reading[0] in ("predict", "hold"):
                posts.append(self.predict(t))
            else:
                self.sync.take(t, reading)
                posts.append(self._posterior())
        return Posteriors.of(posts)

    def update_many(self, times: Sequence[float] | np.ndarray, sensors: Sequence[str] | np.ndarray,
                    values: Sequence[str | float | None] | np.ndarray,
                    scores: Sequence[Sequence[float] | np.ndarray | None] | None = None) -> Posteriors:
        scores = [None] * len(times) if scores is None else scores
        return Posteriors.of([apply_event(self, t, s, v, sc)
                              for t, s, v, sc in zip(np.asarray(times).tolist(), sensors, values, scores)])

    def predict(self, t: float) -> Posterior:
        self.sync.t = max(self.sync.t, float(t))
        return self._posterior()

    def current(self, status: str = "ok") -> Posterior:
        return self._posterior(status)


class StaticBaseline(_PerSample):
    """The paper's static network, fed the latest value of every sensor at each sample."""

    NODES = {"camera": "S_C", "rcs_left": "S_RCS1", "rcs_right": "S_RCS2", "air_temperature": "S_T",
             "friction_observer": "S_FO"}

    def __init__(self, config=None, fo_hold: float = 0.1):
        """``config``: a car's configuration (as for ``RoadFilter``): its camera matrix, tables,
        sensors and look-ahead."""
        self.config = cfg = load_config(config)
        self.net = dbn.road.paper_slice(cfg.camera_matrix, cfg.tables)
        self.sync = _Synchronised(cfg)
        self.fo_hold = fo_hold

    def _evidence(self) -> dict:
        ev = {}
        cam = self.sync.camera()
        if cam is not None:
            ev["S_C"] = cam.state if cam.state is not None else cam.likelihood
        for sensor, (t, e) in self.sync.latest.items():
            if sensor == "friction_observer" and self.sync.t - t > self.fo_hold:
                continue
            ev[self.NODES[sensor]] = e.state if e.state is not None else e.likelihood
        return ev

    def _posterior(self, status="ok") -> Posterior:
        ev = self._evidence()
        z = self.net.evidence_probability(ev)
        if z == 0.0:  # the latest readings contradict each other in the static network
            ev, status = {}, "rejected: the latest readings have probability zero in the static network"
        q = {v: self.net.query(v, ev) for v in ("R", "W", "T", "P", "mu_max")}
        return Posterior(self.sync.t, q["R"], q["W"], q["T"], q["P"], q["mu_max"],
                         math.log(z) if z > 0 else -math.inf, status)


class CameraOnly(_PerSample):
    """The camera alone: its delayed label as pavement and weather (mu_max from Table 4 given them)."""

    def __init__(self, config=None):
        self.config = cfg = load_config(config)
        self.sync = _Synchronised(cfg)
        self.mu_table = dbn.road.paper_slice(tables=cfg.tables).cpts["mu_max"].table

    def _posterior(self, status="ok") -> Posterior:
        cam = self.sync.camera()
        r = np.full(3, 1.0 / 3)
        w = np.full(3, 1.0 / 3)
        if cam is not None:
            scores = np.eye(7)[cam.state] if cam.state is not None else cam.likelihood / cam.likelihood.sum()
            r = np.zeros(3)
            w = np.zeros(3)
            for k, name in enumerate(CAMERA_CLASSES):
                w[_WEATHER_OF[name]] += scores[k]
                if name == "S":
                    r += scores[k] / 3.0
                else:
                    r[_PAVEMENT_OF[name]] += scores[k]
        mu = np.einsum("r,w,rwm->m", r, w, self.mu_table)
        return Posterior(self.sync.t, r, w, np.full(4, 0.25), np.full(2, 0.5), mu, math.nan, status)

"""``RoadFilter``: asynchronous sensor events in, filtered road-condition estimates out.

One filter follows one drive. ``update(t, sensor, value, scores=None)`` takes
an event of ``camera`` (class index 0-6, a label, or ``scores``),
``rcs_left`` / ``rcs_right`` (raw 16-bit level), ``air_temperature`` (degC),
``friction_observer`` (a mu_max estimate) or ``speed`` (m/s) and returns a
:class:`Posterior`; ``predict(t)`` advances without evidence.

Time and distance: the odometer integrates the ``speed`` stream, each speed
held until the next sample, so the distance at any event time is known at
once. The pavement transitions use it, and so does the camera's look-ahead:
a frame shows the road ``look_ahead`` metres (6.3 m by default) in front of
the vehicle, so its evidence is due when the odometer has covered that
distance, and it is applied at that moment. Before any speed is known a
frame is applied at once, and its status says so.

Order: events may arrive up to ``reorder_window`` seconds late (0.5 s by
default). A late event is put back in its place: the filter returns to the
state saved before the first event after it and applies it and what followed
again, so the result equals that of sorted input, and in-order events are
never delayed. An event older than the window is rejected with a reason and
changes nothing. Invalid readings (an unknown sensor, NaN, out of range)
raise ``ValueError`` and change nothing.
"""
from __future__ import annotations

import bisect
import copy
import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

import dbn
from dbn.dynamic import STATUS_TEXT
from sensors import AcousticSensor, AirTemperature, Camera, FrictionClass, readings
from sensors.observer import FrictionObserver

SENSORS = ("camera", "rcs_left", "rcs_right", "air_temperature", "friction_observer", "speed")
MU_EDGES = np.array(readings.MU_EDGES)


def default_readers(camera: Camera | None = None, rcs=None, air: AirTemperature | None = None) -> dict:
    """The reading model of every evidence sensor, the given ones or the defaults of ``sensors``."""
    left, right = rcs or (AcousticSensor("rcs_left"), AcousticSensor("rcs_right"))
    return {"camera": camera or Camera(), "rcs_left": left, "rcs_right": right,
            "air_temperature": air or AirTemperature(), "friction_observer": FrictionClass()}


@dataclass(frozen=True)
class Posterior:
    """The filtered belief at time ``t`` given all evidence due by ``t``."""

    t: float
    R: np.ndarray
    W: np.ndarray
    T: np.ndarray
    P: np.ndarray
    mu: np.ndarray
    log_evidence: float
    status: str = "ok"

    @property
    def mu_mean(self) -> float:
        """The mean of mu_max, each class at its centre."""
        return float(self.mu @ (0.5 * (MU_EDGES[:-1] + MU_EDGES[1:])))

    def mu_interval(self, mass: float = 0.9) -> tuple[float, float]:
        """The central credible interval of mu_max holding ``mass``, uniform within each class."""
        if not 0.0 < mass < 1.0:
            raise ValueError(f"mass must be in (0, 1), got {mass!r}")
        cdf = np.concatenate([[0.0], np.cumsum(self.mu)])
        cdf /= cdf[-1]
        lo = float(np.interp((1.0 - mass) / 2, cdf, MU_EDGES))
        hi = float(np.interp((1.0 + mass) / 2, cdf, MU_EDGES))
        return lo, hi


@dataclass(frozen=True)
class _Event:
    t: float
    sensor: str
    value: object
    scores: object


@dataclass
class _Dynamic:
    """Everything an event changes besides the network's state: odometer and deferred frames."""

    last_t: float = -math.inf     # time of the latest event applied
    odo_t: float = math.nan       # time of the latest speed sample
    odo_s: float = 0.0            # odometer at that time [m]
    speed: float = math.nan       # latest speed [m/s], held until the next sample
    pending: tuple = ()           # deferred camera evidence: (due odometer, state, likelihood)

    def odometer(self, t: float) -> float:
        if math.isnan(self.speed):
            return self.odo_s
        return self.odo_s + self.speed * max(t - self.odo_t, 0.0)

    def time_at(self, s: float) -> float:
        """When the odometer reaches ``s`` at the current speed."""
        return self.odo_t + (s - self.odo_s) / self.speed

    def copy(self) -> "_Dynamic":
        return _Dynamic(self.last_t, self.odo_t, self.odo_s, self.speed, self.pending)


@dataclass
class FilterStatus:
    """Counts of what the filter did with its events; ``last`` is the latest event's status."""

    applied: int = 0
    deferred: int = 0
    reordered: int = 0
    rejected: int = 0
    without_look_ahead: int = 0
    last: str = ""
    reasons: dict = field(default_factory=dict)


class RoadFilter:
    """The dynamic road filter of one drive (SPEC section 5)."""

    def __init__(self, model: dbn.DynamicNetwork | None = None, reorder_window: float = 0.5,
                 look_ahead: float = 6.3, camera: Camera | None = None,
                 rcs: tuple[AcousticSensor, AcousticSensor] | None = None,
                 air: AirTemperature | None = None):
        if not reorder_window >= 0:
            raise ValueError(f"reorder_window must be >= 0 seconds, got {reorder_window!r}")
        if not look_ahead >= 0:
            raise ValueError(f"look_ahead must be >= 0 metres, got {look_ahead!r}")
        self.model = model or dbn.road_model()
        self.reorder_window = float(reorder_window)
        self.look_ahead = float(look_ahead)
        self.readers = default_readers(camera, rcs, air)
        self._filter = self.model.filter()
        self._dyn = _Dynamic()
        self._history: deque = deque()  # (event, filter state before it, dynamic state before it)
        self.status = FilterStatus()
        self.observer: FrictionObserver | None = None  # made by the first update_bus
        self._bus_t = -math.inf

    # -- readings ------------------------------------------------------------
    def _reading(self, sensor: str, value, scores):
        """Validate a reading: (channel, state, likelihood), ('speed', v, None) or ('predict', ...)."""
        if sensor == "predict":
            return "predict", None, None
        if sensor not in SENSORS:
            raise ValueError(f"unknown sensor {sensor!r}; sensors are {list(SENSORS)}")
        if sensor == "speed":
            try:
                v = float(value)
            except (TypeError, ValueError):
                raise ValueError(f"speed: {value!r} is not a number") from None
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"speed: {value!r} m/s must be finite and >= 0")
            return "speed", v, None
        reader = self.readers[sensor]
        ev = reader.evidence(value, scores=scores) if sensor == "camera" else reader.evidence(value)
        return ev.channel, ev.state, ev.likelihood

    # -- the core: apply one event in order -------------------------------------
    def _advance(self, t: float):
        """Apply every deferred camera frame that falls due by time ``t``, each at its own moment."""
        dyn = self._dyn
        while dyn.pending and dyn.pending[0][0] <= dyn.odometer(t):
            due, state, lik = dyn.pending[0]
            t_due = min(max(dyn.time_at(due), dyn.last_t), t)
            self._filter.step(t_due, due, "camera", state, lik)
            dyn.pending = dyn.pending[1:]

    def _apply(self, ev: _Event, reading) -> str:
        dyn = self._dyn
        channel, state, lik = reading
        self._advance(ev.t)
        s = dyn.odometer(ev.t)
        status = "ok"
        if channel == "predict":
            code = self._filter.step(ev.t, s)
        elif channel == "speed":
            dyn.odo_s, dyn.odo_t, dyn.speed = s, ev.t, state
            code = self._filter.step(ev.t, s)
        elif channel == "camera" and self.look_ahead > 0:
            if math.isnan(dyn.speed):
                code = self._filter.step(ev.t, s, channel, state, lik)
                status = "applied at once: no speed known for the look-ahead"
            else:
                due = s + self.look_ahead
                dyn.pending = tuple(sorted(dyn.pending + ((due, state, lik),), key=lambda p: p[0]))
                code = self._filter.step(ev.t, s)
                status = f"deferred by the look-ahead to odometer {due:.2f} m"
        else:
            code = self._filter.step(ev.t, s, channel, state, lik)
        dyn.last_t = max(dyn.last_t, ev.t)
        if code != 0:
            return f"rejected: {STATUS_TEXT[code]}"
        return status

    def _posterior(self, t: float, status: str) -> Posterior:
        m = self._filter.marginals()
        return Posterior(t, m["R"], m["W"], m["T"], m["P"], m["mu_max"], self._filter.log_evidence, status)

    def _count(self, status: str):
        st = self.status
        st.last = status
        inner = status[len("reordered: "):] if status.startswith("reordered: ") else status
        if inner is not status:
            st.reordered += 1
        if inner == "ok":
            st.applied += 1
        elif inner.startswith("deferred"):
            st.deferred += 1
        elif inner.startswith("applied at once"):
            st.without_look_ahead += 1
        elif inner.startswith("rejected"):
            st.rejected += 1
            st.reasons[inner] = st.reasons.get(inner, 0) + 1

    # -- the public API -------------------------------------------------------
    def update(self, t: float, sensor: str, value=None, scores=None) -> Posterior:
        """Take one event; returns the belief at ``t`` (for a late event: at the latest time)."""
        t = float(t)
        if not math.isfinite(t):
            raise ValueError(f"event time {t!r} is not finite")
        if sensor == "predict":
            raise ValueError("unknown sensor 'predict'; use RoadFilter.predict(t)")
        return self._take(_Event(t, sensor, value, scores))

    def update_bus(self, t: float, steering: float, torques, omegas, yaw_rate: float, ax: float,
                   ay: float) -> Posterior:
        """A 100 Hz sample of the vehicle bus (units and signs in :mod:`sensors.vehicle`).

        The friction observer of ``sensors`` runs inside on these samples; while
        it emits, its estimate enters as a ``friction_observer`` event at ``t``.
        The observer is itself a filter, so bus samples must come in order: a
        late one is rejected.
        """
        t = float(t)
        if not math.isfinite(t):
            raise ValueError(f"event time {t!r} is not finite")
        if self.observer is None:
            self.observer = FrictionObserver()
            self._bus_t = -math.inf
        if t <= self._bus_t:
            status = f"rejected: bus sample at {t} s is not after the previous one at {self._bus_t} s"
            self._count(status)
            return self.current(status)
        estimate = self.observer.step(steering, torques, omegas, yaw_rate, ax, ay)
        self._bus_t = t
        if estimate is None:
            return self.predict(t)
        return self.update(t, "friction_observer", estimate.mu)

    def predict(self, t: float) -> Posterior:
        """The belief at ``t`` without new evidence (deferred frames due by then are applied)."""
        t = float(t)
        if not math.isfinite(t):
            raise ValueError(f"time {t!r} is not finite")
        return self._take(_Event(t, "predict", None, None))

    def _take(self, ev: _Event) -> Posterior:
        reading = self._reading(ev.sensor, ev.value, ev.scores)  # raises before anything changes
        latest = self._dyn.last_t
        if ev.t < latest - self.reorder_window:
            status = (f"rejected: {latest - ev.t:.3f} s older than the latest event, "
                      f"beyond the reorder window of {self.reorder_window} s")
            self._count(status)
            return self._posterior(latest, status)
        if ev.t >= latest:
            self._remember(ev)
            status = self._apply(ev, reading)
        else:
            # a late event: back to the state before the first later one, then forward again
            i = bisect.bisect_right([h[0].t for h in self._history], ev.t)
            later = [h[0] for h in list(self._history)[i:]]
            _, state, dyn = self._history[i]
            for _ in range(len(self._history) - i):
                self._history.pop()
            self._filter.state[:] = state
            self._dyn = dyn.copy()
            self._remember(ev)
            status = "reordered: " + self._apply(ev, reading)
            for e in later:
                self._remember(e)
                self._apply(e, self._reading(e.sensor, e.value, e.scores))
        self._count(status)
        self._forget()
        return self._posterior(self._dyn.last_t, status)

    @property
    def latest(self) -> float:
        """The time of the latest event applied (-inf before the first)."""
        return self._dyn.last_t

    def current(self, status: str = "ok") -> Posterior:
        """The latest belief, without advancing the filter (at the latest event's time)."""
        return self._posterior(self._dyn.last_t, status)

    def _remember(self, ev: _Event):
        self._history.append((ev, self._filter.state.copy(), self._dyn.copy()))

    def _forget(self):
        horizon = self._dyn.last_t - self.reorder_window
        while len(self._history) > 1 and self._history[1][0].t < horizon:
            self._history.popleft()

    # -- snapshots ------------------------------------------------------------
    def snapshot(self) -> dict:
        """Everything needed to resume exactly: a dict of plain values and arrays (picklable)."""
        return {
            "version": 1, "reorder_window": self.reorder_window, "look_ahead": self.look_ahead,
            "model": self.model, "readers": self.readers, "state": self._filter.state.copy(),
            "dynamic": self._dyn.copy(),
            "history": [(e, s.copy(), d.copy()) for e, s, d in self._history],
            "status": FilterStatus(**{**self.status.__dict__, "reasons": dict(self.status.reasons)}),
            "observer": copy.deepcopy(self.observer), "bus_t": self._bus_t,
        }

    @classmethod
    def restore(cls, snapshot: dict) -> "RoadFilter":
        if not isinstance(snapshot, dict) or snapshot.get("version") != 1:
            raise ValueError("not a RoadFilter snapshot (version 1)")
        f = cls.__new__(cls)
        f.model = snapshot["model"]
        f.reorder_window = snapshot["reorder_window"]
        f.look_ahead = snapshot["look_ahead"]
        f.readers = snapshot["readers"]
        f._filter = dbn.ForwardFilter(f.model, snapshot["state"])
        f._dyn = snapshot["dynamic"].copy()
        f._history = deque((e, s.copy(), d.copy()) for e, s, d in snapshot["history"])
        f.status = FilterStatus(**{**snapshot["status"].__dict__,
                                   "reasons": dict(snapshot["status"].reasons)})
        f.observer = copy.deepcopy(snapshot["observer"])
        f._bus_t = snapshot["bus_t"]
        return f

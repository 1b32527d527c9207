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

#: Events per call of the batch kernel in ``update_many``.
BATCH_SPAN = 16384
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
        return float(mu_means(self.mu[None, :])[0])

    def mu_interval(self, mass: float = 0.9) -> tuple[float, float]:
        """The central credible interval of mu_max holding ``mass``, uniform within each class."""
        lo, hi = mu_intervals(self.mu[None, :], mass)
        return float(lo[0]), float(hi[0])


def mu_means(mu: np.ndarray) -> np.ndarray:
    """Per row of mu_max probabilities, the mean with each class at its centre."""
    return (mu * (0.5 * (MU_EDGES[:-1] + MU_EDGES[1:]))).sum(axis=1)


def mu_intervals(mu: np.ndarray, mass: float = 0.9) -> tuple[np.ndarray, np.ndarray]:
    """Per row of mu_max probabilities, the central interval holding ``mass``, uniform within each class."""
    if not 0.0 < mass < 1.0:
        raise ValueError(f"mass must be in (0, 1), got {mass!r}")
    cdf = np.concatenate([np.zeros((mu.shape[0], 1)), np.cumsum(mu, axis=1)], axis=1)
    cdf /= cdf[:, -1:]
    return _interp_rows((1.0 - mass) / 2, cdf), _interp_rows((1.0 + mass) / 2, cdf)


def _interp_rows(q: float, cdf: np.ndarray) -> np.ndarray:
    """``np.interp(q, cdf[i], MU_EDGES)`` for every row i of a non-decreasing ``cdf``, as numpy does it."""
    j = (cdf <= q).sum(axis=1) - 1          # the last j with cdf[j] <= q
    last = cdf.shape[1] - 1
    jj = np.clip(j, 0, last - 1)
    rows = np.arange(cdf.shape[0])
    x0, x1 = cdf[rows, jj], cdf[rows, jj + 1]
    y0, y1 = MU_EDGES[jj], MU_EDGES[jj + 1]
    with np.errstate(divide="ignore", invalid="ignore"):
        inner = (y1 - y0) / (x1 - x0) * (q - x0) + y0
    out = np.where(x0 == q, y0, inner)
    out = np.where(j < 0, MU_EDGES[0], out)
    return np.where(j >= last, MU_EDGES[last], out)


@dataclass(frozen=True)
class Posteriors:
    """The beliefs after each of many events, as columns (one row per event, in input order)."""

    t: np.ndarray
    R: np.ndarray
    W: np.ndarray
    T: np.ndarray
    P: np.ndarray
    mu: np.ndarray
    log_evidence: np.ndarray
    status: list

    @classmethod
    def of(cls, posts: list) -> "Posteriors":
        """The columns of a list of :class:`Posterior`."""
        def col(name, k):
            return np.array([getattr(p, name) for p in posts], dtype=np.float64).reshape(len(posts), k)

        return cls(col("t", 1)[:, 0], col("R", 3), col("W", 3), col("T", 4), col("P", 2), col("mu", 8),
                   col("log_evidence", 1)[:, 0], [p.status for p in posts])

    def __len__(self) -> int:
        return self.t.shape[0]

    def __getitem__(self, i: int) -> Posterior:
        return Posterior(float(self.t[i]), self.R[i], self.W[i], self.T[i], self.P[i], self.mu[i],
                         float(self.log_evidence[i]), self.status[i])

    @property
    def mu_mean(self) -> np.ndarray:
        return mu_means(self.mu)

    def mu_interval(self, mass: float = 0.9) -> tuple[np.ndarray, np.ndarray]:
        return mu_intervals(self.mu, mass)


def _not_predict(sensor: str):
    """'predict' names the filter's own advance-only events; a user's event must name a sensor."""
    if sensor == "predict":
        raise ValueError("unknown sensor 'predict'; use RoadFilter.predict(t)")


def _value(value, scores):
    """A log's empty value (NaN) beside classifier scores means: the scores are the reading."""
    if scores is not None and isinstance(value, float) and math.isnan(value):
        return None
    return value


def apply_event(f, t: float, sensor: str, value, scores=None) -> Posterior:
    """One event through a filter; a reading it refuses becomes a rejected posterior (the latest belief)."""
    try:
        return f.update(t, sensor, _value(value, scores), scores)
    except ValueError as err:  # the filter is unchanged
        latest = f.current()
        return Posterior(float(t), latest.R, latest.W, latest.T, latest.P, latest.mu, math.nan, f"rejected: {err}")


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
        self.observer = None  # the friction observer, made by the first update_bus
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
    def _schedule(self, dyn: _Dynamic, t: float, reading, emit) -> str | None:
        """The filter steps of one in-order event, through ``emit(t, s, channel, state, lik)``: first
        every deferred camera frame that falls due by ``t`` (each at its own moment), then the event's
        own step, always the last. Updates ``dyn``; returns the event's note (None: nothing to say)."""
        channel, state, lik = reading
        while dyn.pending and dyn.pending[0][0] <= dyn.odometer(t):
            due, st, lk = dyn.pending[0]
            emit(min(max(dyn.time_at(due), dyn.last_t), t), due, "camera", st, lk)
            dyn.pending = dyn.pending[1:]
        s = dyn.odometer(t)
        note = None
        if channel == "predict":
            emit(t, s)
        elif channel == "speed":
            dyn.odo_s, dyn.odo_t, dyn.speed = s, t, state
            emit(t, s)
        elif channel == "camera" and self.look_ahead > 0:
            if math.isnan(dyn.speed):
                emit(t, s, channel, state, lik)
                note = "applied at once: no speed known for the look-ahead"
            else:
                due = s + self.look_ahead  # the odometer only grows: the pending frames stay in due order
                dyn.pending = dyn.pending + ((due, state, lik),)
                emit(t, s)
                note = f"deferred by the look-ahead to odometer {due:.2f} m"
        else:
            emit(t, s, channel, state, lik)
        dyn.last_t = max(dyn.last_t, t)
        return note

    @staticmethod
    def _status(code: int, note: str | None) -> str:
        return f"rejected: {STATUS_TEXT[code]}" if code != 0 else (note or "ok")

    def _apply(self, ev: _Event, reading) -> str:
        codes = []
        note = self._schedule(self._dyn, ev.t, reading,
                              lambda *step: codes.append(self._filter.step(*step)))
        return self._status(codes[-1], note)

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
        _not_predict(sensor)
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
            from sensors.observer import FrictionObserver  # filterpy only for bus signals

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

    def update_many(self, times, sensors, values, scores=None) -> Posteriors:
        """Many events at once: the same beliefs, statuses and final state as ``update`` on each in turn.

        A reading ``update`` would refuse with ``ValueError`` gets the status
        ``rejected: <why>`` here (and the latest belief) instead, and changes
        nothing. The in-order part of the events runs through the compiled
        batch kernel; the last ``reorder_window`` seconds, and any events
        that come out of order, go through ``update`` so that a later event
        can still be put back in its place.
        """
        times = np.asarray(times, dtype=np.float64)
        n = times.shape[0]
        if not (len(sensors) == len(values) == n and (scores is None or len(scores) == n)):
            raise ValueError("times, sensors, values and scores must have one entry per event")
        scores = [None] * n if scores is None else scores
        r, w, tt, p, mu = (np.empty((n, k)) for k in (3, 3, 4, 2, 8))
        logev = np.empty(n)
        status: list = [""] * n
        times_out = times.copy()  # in order, each event's belief is at its own time
        i = 0
        while i < n:
            fast = self._fast_prefix(times[i:i + BATCH_SPAN])
            if fast:
                self._run_batch(times[i:i + fast], sensors[i:i + fast], values[i:i + fast], scores[i:i + fast],
                                tuple(c[i:i + fast] for c in (r, w, tt, p, mu, logev)), status, i)
                i += fast
                continue
            post = apply_event(self, times[i], sensors[i], values[i], scores[i])
            r[i], w[i], tt[i], p[i], mu[i] = post.R, post.W, post.T, post.P, post.mu
            logev[i], status[i], times_out[i] = post.log_evidence, post.status, post.t
            i += 1
        return Posteriors(times_out, r, w, tt, p, mu, logev, status)

    def _fast_prefix(self, times: np.ndarray) -> int:
        """How many leading events can go through the batch kernel: in order, finite, and older than
        the reorder window's reach from the latest of them."""
        if times.shape[0] == 0 or not np.all(np.isfinite(times)) or times[0] < self._dyn.last_t:
            return 0
        back = np.flatnonzero(np.diff(times) < 0)
        end = int(back[0]) + 1 if back.size else times.shape[0]
        horizon = times[end - 1] - self.reorder_window
        return int(np.searchsorted(times[:end], horizon, side="left"))

    def _run_batch(self, times, sensors, values, scores, columns, status, offset):
        """In-order events through the compiled kernel: the steps ``_apply`` would take one by one,
        collected by ``_schedule`` and run in one call."""
        model = self.model
        index = model.compiled.channel_index
        k_t, k_s, k_c, k_v, k_row = [], [], [], [], []
        soft = [np.zeros(model.compiled.kmax_obs)]
        own = np.full(len(times), -1, dtype=np.int64)   # each event's own kernel event
        latest = np.full(len(times), -1, dtype=np.int64)  # for a refused reading: the kernel event before it
        notes: list = [None] * len(times)
        dyn = self._dyn.copy()

        def kernel_event(t, s, channel=None, state=None, lik=None):
            k_t.append(t)
            k_s.append(s)
            if channel is None:
                k_c.append(-1)
                k_v.append(0)
                k_row.append(-1)
                return
            obs, vec = model.observation_vector(channel, state, lik)
            k_c.append(index[channel])
            k_v.append(obs)
            if vec is None:
                k_row.append(-1)
            else:
                row = np.zeros(model.compiled.kmax_obs)
                row[:vec.shape[0]] = vec
                k_row.append(len(soft))
                soft.append(row)

        for e, t in enumerate(times.tolist()):
            try:
                _not_predict(sensors[e])
                reading = self._reading(sensors[e], _value(values[e], scores[e]), scores[e])
            except ValueError as err:
                notes[e] = f"rejected: {err}"
                latest[e] = len(k_t) - 1
                continue
            notes[e] = self._schedule(dyn, t, reading, kernel_event)
            own[e] = len(k_t) - 1
        before = self.current()
        logev_before = self._filter.log_evidence
        out, k_logev, codes = self._filter.run(
            np.array(k_t), np.array(k_s), np.array(k_c, dtype=np.int64), np.array(k_v, dtype=np.int64),
            np.array(soft), np.array(k_row, dtype=np.int64))
        self._dyn = dyn
        self._history.clear()  # nothing later can reach back past these events (see _fast_prefix)
        # a rejected step leaves the filter's log-evidence as the step before it left it
        ok = codes == 0
        last_ok = np.maximum.accumulate(np.where(ok, np.arange(len(k_t)), -1))
        k_logev = np.where(last_ok >= 0, k_logev[np.maximum(last_ok, 0)], logev_before)
        sl = self.model.compiled.out_slices
        r, w, tt, p, mu, logev = columns
        refused = own < 0
        rows = np.where(refused, latest, own)
        from_kernel = rows >= 0
        for col, var in ((r, "R"), (w, "W"), (tt, "T"), (p, "P"), (mu, "mu_max")):
            col[from_kernel] = out[rows[from_kernel], sl[var]]
        for col, value in ((r, before.R), (w, before.W), (tt, before.T), (p, before.P), (mu, before.mu)):
            col[~from_kernel] = value
        logev[:] = np.where(refused, math.nan, k_logev[np.maximum(own, 0)])
        for e in range(len(times)):
            if refused[e]:
                status[offset + e] = notes[e]
                continue
            status[offset + e] = text = self._status(int(codes[own[e]]), notes[e])
            self._count(text)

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

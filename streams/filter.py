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
frame is applied at once, and its status says so. Only readings and
predictions take a slice: a speed sample or a deferred frame, which carry no
evidence at their time, show the belief after the latest slice, and the next
slice's prediction spans their time in one step (so the belief does not
depend on how often the speed is sampled). A belief also conditions on the
nearest ``frames_ahead`` frames that waited at its slice, the road ahead:
exactly, without applying them (``dbn.ForwardFilter.marginal_row_ahead``).

Order: events may arrive up to ``reorder_window`` seconds late (0.5 s by
default). A late event is put back in its place: the filter returns to the
state saved before the first event after it and applies it and what followed
again, so the result equals that of sorted input, and in-order events are
never delayed. An event older than the window is rejected with a reason and
changes nothing. Invalid readings (an unknown sensor, NaN, out of range)
raise ``ValueError`` and change nothing.

Every call that fails raises ``ValueError`` and leaves the filter exactly as
it was, reorder history included; the belief is always finite, non-negative
and normalised (the compiled step refuses, and undoes, a step that would
leave it otherwise).
"""
from __future__ import annotations

import bisect
import copy
import dataclasses
import math
from collections import deque
from collections.abc import Iterable, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from numbers import Real
from typing import TYPE_CHECKING

import numpy as np

import dbn
from dbn.dynamic import STATUS_TEXT, is_belief
from sensors import AcousticSensor, AirTemperature, Camera, Speed, readings

from ._intervals import intervals, means
from ._schedule import HOLD, MAX_WAIT, NOTE_AT_ONCE, NOTE_DEFERRED, PREDICT, REFUSED, SPEED
from .config import MAX_LOOK_AHEAD, MAX_REORDER_WINDOW, Config, load_config
from .statuses import AT_ONCE, DEFERRED, NO_SPEED, PREFIX, REJECTED, Statuses, odometer_detail

if TYPE_CHECKING:
    import pandas as pd
    import pyarrow as pa

    from .baseline import CameraOnly, StaticBaseline

_DEFERRED_TO, _AT_ONCE_NOTE = PREFIX[DEFERRED], PREFIX[AT_ONCE] + NO_SPEED
#: The kernel's step codes' texts, for arrays of codes.
_STATUS_TEXTS = np.array([STATUS_TEXT[c] for c in range(len(STATUS_TEXT))], object)
#: Events per call of the batch kernel in ``update_many``.
BATCH_SPAN = 16384
#: Arrays of the reorder history's dropped states kept for reuse (``update`` allocates none in steady state).
SPARE_STATES = 64
SENSORS = ("camera", "rcs_left", "rcs_right", "air_temperature", "friction_observer", "speed")
_SENSOR_INDEX = {s: i for i, s in enumerate(SENSORS)}
MU_EDGES = np.array(readings.MU_EDGES)
_MU_CENTRES = 0.5 * (MU_EDGES[:-1] + MU_EDGES[1:])
#: The states of the reported variables, in the order of a Posterior's arrays.
STATE_NAMES = {"R": readings.PAVEMENTS, "W": readings.WEATHERS, "T": ("T1", "T2", "T3", "T4"), "P": ("yes", "no")}
#: Event times beyond +-1e10 s (about 317 years from the epoch) are refused: the odometer and
#: the time steps stay finite, and a time that large is a unit error (nanoseconds read as seconds).
MAX_TIME = 1e10


def read(readers: dict, sensor: str, value: str | float | None,
         scores: Sequence[float] | np.ndarray | None = None) -> tuple:
    """A sensor's raw reading through its reading model (``readers``, as ``Config.readers()``):
    (channel, state, likelihood), or ('speed', m/s, None); ``ValueError`` names what is wrong."""
    if not isinstance(sensor, str) or sensor not in SENSORS:
        raise ValueError(f"unknown sensor {sensor!r}; sensors are {list(SENSORS)}")
    if scores is not None and sensor != "camera":
        raise ValueError(f"{sensor}: scores are the camera's only; give the reading as the value")
    if sensor == "speed":
        return "speed", readers["speed"].value(value), None
    reader = readers[sensor]
    if sensor in _CLASSIFIED:  # a hard class, without an Evidence object (update's path)
        return reader.channel, reader.classify(value), None
    if sensor == "camera":
        if scores is not None and value is not None:
            raise ValueError(f"camera: give a label or scores, not both (label {value!r})")
        ev = reader.evidence(value, scores=scores)
    else:
        ev = reader.evidence(value)
    return ev.channel, ev.state, ev.likelihood


_CLASSIFIED = frozenset({"rcs_left", "rcs_right", "friction_observer"})


def number(name: str, value: object, lo: float, hi: float) -> float:
    """``value`` as a float in [lo, hi], or ``ValueError`` naming ``name`` and the range."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (Real, np.integer, np.floating)):
        raise ValueError(f"{name} {value!r} is not a number")
    try:
        x = float(value)
    except OverflowError:  # an integer beyond every float
        raise ValueError(f"{name} (an integer of {value.bit_length()} bits) is outside {lo:g}..{hi:g}") from None
    if not math.isfinite(x):
        raise ValueError(f"{name} {value!r} is not finite")
    if not lo <= x <= hi:
        raise ValueError(f"{name} {value!r} is outside {lo:g}..{hi:g}")
    return x


def event_time(t: float) -> float:
    """An event time in seconds, finite and within +-``MAX_TIME``."""
    if type(t) is float and -MAX_TIME <= t <= MAX_TIME:  # the common case, first (NaN fails it)
        return t
    return number("event time", t, -MAX_TIME, MAX_TIME)


@dataclass(frozen=True)
class Posterior:
    """The filtered belief at time ``t`` given all evidence due by ``t``. From ``update``, its arrays are
    read-only: the events that take no slice share the latest slice's marginals."""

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

    def __repr__(self) -> str:
        def states(names, p):
            return " ".join(f"{n} {x:.3f}" for n, x in zip(names, p))

        lo, hi = self.mu_interval(0.9)
        return (f"Posterior(t={self.t:g} s; R: {states(STATE_NAMES['R'], self.R)}; "
                f"W: {states(STATE_NAMES['W'], self.W)}; "
                f"T: {states(STATE_NAMES['T'], self.T)}; P: {states(STATE_NAMES['P'], self.P)}; "
                f"mu_max {self.mu_mean:.3f} [{lo:.3f}, {hi:.3f}] (90 %); status {self.status!r})")


def mu_means(mu: np.ndarray) -> np.ndarray:
    """Per row of mu_max probabilities, the mean with each class at its centre."""
    out = np.empty(mu.shape[0])
    means(np.asarray(mu, dtype=np.float64), _MU_CENTRES, out)
    return out


def mu_intervals(mu: np.ndarray, mass: float = 0.9) -> tuple[np.ndarray, np.ndarray]:
    """Per row of mu_max probabilities, the central interval holding ``mass``, uniform within each class
    (``np.interp`` of the row's CDF at (1 - mass) / 2 and (1 + mass) / 2)."""
    if not 0.0 < mass < 1.0:
        raise ValueError(f"mass must be in (0, 1), got {mass!r}")
    mu = np.asarray(mu, dtype=np.float64)
    lo, hi = np.empty(mu.shape[0]), np.empty(mu.shape[0])
    intervals(mu, MU_EDGES, (1.0 - mass) / 2, (1.0 + mass) / 2, lo, hi)
    return lo, hi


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
    #: Each row's status text (a :class:`~streams.statuses.Statuses`, a sequence of them).
    status: Statuses
    #: With :meth:`RoadFilter.record` on: the recorded kernel step that each row's belief is the one
    #: after (-1: the belief before any), for :meth:`RoadFilter.smoothed`. None otherwise.
    step: np.ndarray | None = None
    #: The rows as one block (:meth:`block`) where they were made as one, else None.
    _block: np.ndarray | None = field(default=None, repr=False, compare=False)

    @classmethod
    def of(cls, posts: list) -> "Posteriors":
        """The columns of a list of :class:`Posterior`."""
        def col(name, k):
            return np.array([getattr(p, name) for p in posts], dtype=np.float64).reshape(len(posts), k)

        return cls(col("t", 1)[:, 0], col("R", 3), col("W", 3), col("T", 4), col("P", 2), col("mu", 8),
                   col("log_evidence", 1)[:, 0], Statuses.of(p.status for p in posts))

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

    def block(self) -> np.ndarray:
        """The rows as one (n, 21) array: R, W, T, P and mu_max's probabilities, then the log-evidence (the
        arrays' own block, not a copy, where the rows were made as one)."""
        if self._block is not None:
            return self._block
        return np.concatenate([self.R, self.W, self.T, self.P, self.mu, self.log_evidence[:, None]], axis=1)

    def to_arrow(self, drive: str = "", sensors: Iterable[str] | None = None) -> pa.Table:
        """The beliefs as an estimate table (``streams.replay.ESTIMATE_SCHEMA``): ``drive`` on every row,
        ``sensors`` per row (default empty)."""
        from .replay import estimate_batch

        import pyarrow as pa

        batch = estimate_batch(drive, self.t, list(sensors) if sensors is not None else [""] * len(self),
                               self.status, self.block())
        return pa.Table.from_batches([batch])

    def to_pandas(self, drive: str = "", sensors: Iterable[str] | None = None) -> pd.DataFrame:
        """:meth:`to_arrow` as a pandas DataFrame (pandas must be installed)."""
        return self.to_arrow(drive, sensors).to_pandas()

    def __repr__(self) -> str:
        if not len(self):
            return "Posteriors(0 rows)"
        return f"Posteriors({len(self)} rows, t {self.t.min():g}..{self.t.max():g} s)"


def _not_predict(sensor: str):
    """'predict' and 'hold' name the filter's own events without evidence; a user's event must name a sensor."""
    if sensor == "predict":
        raise ValueError("unknown sensor 'predict'; use RoadFilter.predict(t)")
    if sensor == "hold":
        raise ValueError(f"unknown sensor 'hold'; sensors are {list(SENSORS)}")


def _value(value, scores):
    """A log's empty value (NaN) beside classifier scores means: the scores are the reading."""
    if scores is not None and isinstance(value, float) and math.isnan(value):
        return None
    return value


def apply_event(f: RoadFilter | StaticBaseline | CameraOnly, t: float, sensor: str, value: str | float | None,
                scores: Sequence[float] | np.ndarray | None = None) -> Posterior:
    """One event through a filter; a reading it refuses becomes a rejected posterior (the latest belief)."""
    try:
        return f.update(t, sensor, _value(value, scores), scores)
    except ValueError as err:  # the filter is unchanged
        return rejected(f.current(), t, f"rejected: {err}")


def rejected(latest: Posterior, t: object, status: str) -> Posterior:
    """A rejected event's row: the latest belief, at the event's own time, without log-evidence."""
    t = float(t) if isinstance(t, (Real, np.integer, np.floating)) and not isinstance(t, bool) else math.nan
    return Posterior(t, latest.R, latest.W, latest.T, latest.P, latest.mu, math.nan, status)


class Readings:
    """Parsed events as columns (:meth:`RoadFilter.parse_many`), for :meth:`RoadFilter.run_final`.

    Per event: ``chan``, the model's channel index (``compiled.channel_index``) or one of
    ``REFUSED``, ``SPEED``, ``PREDICT``, ``HOLD`` (no evidence, no step: a bus sample without an
    estimate); ``obs``, the state index, or -1 with ``row`` the
    likelihood's row of ``soft``; ``value``, a speed (m/s); ``text``, a refused reading's
    rejection by event. ``take`` and ``join`` select and concatenate (as a list's indexing
    and ``+``), ``refuse`` turns an event into a rejection.
    """

    __slots__ = ("chan", "obs", "value", "row", "soft", "text")

    def __init__(self, chan, obs, value, row, soft, text):
        self.chan, self.obs, self.value, self.row, self.soft, self.text = chan, obs, value, row, soft, text

    @classmethod
    def empty(cls, n: int, width: int) -> "Readings":
        return cls(np.full(n, PREDICT, np.int64), np.zeros(n, np.int64), np.full(n, math.nan),
                   np.full(n, -1, np.int64), np.zeros((0, width)), {})

    def __len__(self) -> int:
        return self.chan.shape[0]

    @property
    def valid(self) -> np.ndarray:
        return self.chan != REFUSED

    def refuse(self, i: int, text: str) -> None:
        self.chan[i], self.obs[i], self.value[i], self.row[i] = REFUSED, 0, math.nan, -1
        self.text[i] = text

    def predicts(self, n: int) -> "Readings":
        return Readings.empty(n, self.soft.shape[1])

    def take(self, idx) -> "Readings":
        idx = np.arange(len(self))[idx] if isinstance(idx, slice) else np.asarray(idx, np.int64)
        row = self.row[idx]
        used = row >= 0
        out = Readings(self.chan[idx], self.obs[idx], self.value[idx], np.where(used, np.cumsum(used) - 1, -1),
                       self.soft[row[used]], {})
        for j in np.flatnonzero(out.chan == REFUSED).tolist():
            out.text[j] = self.text[int(idx[j])]
        return out

    def join(self, other: "Readings") -> "Readings":
        n = len(self)
        return Readings(np.concatenate([self.chan, other.chan]), np.concatenate([self.obs, other.obs]),
                        np.concatenate([self.value, other.value]),
                        np.concatenate([self.row, np.where(other.row >= 0, other.row + self.soft.shape[0], -1)]),
                        np.concatenate([self.soft, other.soft]),
                        {**self.text, **{i + n: x for i, x in other.text.items()}})


class ReadingList(list):
    """Parsed events as a list (a reading tuple, or the text of its rejection), with the methods of
    :class:`Readings`: what ``parse_many`` gives for the baselines."""

    @property
    def valid(self) -> np.ndarray:
        return valid_mask(self)

    def refuse(self, i: int, text: str) -> None:
        self[i] = text

    def predicts(self, n: int) -> "ReadingList":
        return ReadingList([("predict", None, None)] * n)

    def take(self, idx) -> "ReadingList":
        return ReadingList(self[idx] if isinstance(idx, slice) else [self[i] for i in np.asarray(idx).tolist()])

    def join(self, other: "ReadingList") -> "ReadingList":
        return ReadingList(list.__add__(self, other))


@dataclass
class _Event:
    t: float
    sensor: str
    value: object
    scores: object


class _FrameArrays:
    """A list of deferred frames (``_Dynamic.frames``) as arrays, converted as far as they are asked for:
    such a list only grows at its end (``_Dynamic.push``), so what is converted stays right for as long as
    the list is the same object."""

    def __init__(self, frames: list, width: int):
        self.frames, self.done = frames, 0
        self.due, self.tau = np.empty(64), np.empty(64)
        self.values, self.soft, self.rows = np.empty(64, np.int64), np.zeros((64, width)), np.empty(64, np.int64)

    def upto(self, lo: int, hi: int) -> tuple:
        """Frames lo..hi-1: (due odometers, expected times, states (-1: a likelihood), likelihood rows scaled
        to at most 1 as the filter's step scales them), views that later conversions leave as they are."""
        if hi > self.done:
            if hi > len(self.due):  # new arrays: the views handed out keep the old ones
                size = max(hi, 2 * len(self.due))
                self.due, self.tau = np.resize(self.due, size), np.resize(self.tau, size)
                self.values, self.rows = np.resize(self.values, size), np.resize(self.rows, size)
                self.soft = np.concatenate([self.soft, np.zeros((size - len(self.soft), self.soft.shape[1]))])
            for j in range(self.done, hi):
                self.due[j], self.tau[j], state, lik = self.frames[j]
                if lik is None:
                    self.values[j], self.rows[j] = state, -1
                else:
                    self.values[j], self.rows[j] = -1, j
                    self.soft[j, :len(lik)] = lik / np.max(lik)
            self.done = hi
        return self.due[lo:hi], self.tau[lo:hi], self.values[lo:hi], self.soft[lo:hi]

    def waiting(self, lo: int, hi: int) -> tuple:
        """Frames lo..hi-1 as ``marginal_row_ahead``'s readings: :meth:`upto`'s, but all the likelihood rows
        converted so far and each frame's row among them (-1: a state)."""
        due, tau, values, _ = self.upto(lo, hi)
        return due, tau, values, self.soft, self.rows[lo:hi]


@dataclass
class _Dynamic:
    """Everything an event changes besides the network's state: odometer and deferred frames.

    The deferred camera frames, (due odometer, expected time, state,
    likelihood) in due order, are ``frames[head:tail]``. Copies share the
    list: entries below a copy's ``tail`` never change (a push appends in
    place only at the list's end, and otherwise starts a new list), so saving
    this state before every event costs the same however many frames wait (at
    a standstill, all of them). ``frames[head:step_tail]`` waited at the latest step: the frames
    ahead that the latest belief conditions on. A frame's expected time is
    when the vehicle gets to its road at the speed of the moment it is taken
    (at a standstill: that moment; at most ``MAX_WAIT`` later), and never
    before the frame's ahead of it.
    """

    last_t: float = -math.inf     # time of the latest event applied
    odo_t: float = math.nan       # time of the latest speed sample
    odo_s: float = 0.0            # odometer at that time [m]
    speed: float = math.nan       # latest speed [m/s], held until the next sample
    frames: list = field(default_factory=list)
    head: int = 0
    tail: int = 0
    step_tail: int = 0

    def odometer(self, t: float) -> float:
        if math.isnan(self.speed):
            return self.odo_s
        return self.odo_s + self.speed * max(t - self.odo_t, 0.0)

    def time_at(self, s: float) -> float:
        """When the odometer reaches ``s`` at the current speed (at a standstill: the latest speed sample)."""
        if not self.speed > 0.0:
            return self.odo_t
        return self.odo_t + (s - self.odo_s) / self.speed

    @property
    def pending(self) -> int:
        return self.tail - self.head

    def first(self) -> tuple:
        return self.frames[self.head]

    def pop(self) -> None:
        self.head += 1

    def stepped(self) -> None:
        """A step is taken now: the frames waiting are those its belief conditions on."""
        self.step_tail = self.tail

    def push(self, frame: tuple) -> None:
        if self.tail != len(self.frames) or (self.head > 1024 and 2 * self.head > self.tail):
            self.frames = self.frames[self.head:self.tail]  # a new list: other copies keep theirs
            self.tail -= self.head
            self.step_tail -= self.head
            self.head = 0
        self.frames.append(frame)
        self.tail += 1

    def copy(self) -> "_Dynamic":
        new = object.__new__(_Dynamic)  # dataclasses.replace takes microseconds; this is on update's path
        new.__dict__.update(self.__dict__)
        return new


@dataclass
class FilterStatus:
    """Counts of what the filter did with its events; ``last`` is the latest event's status.

    ``reasons`` counts the rejections by kind (the status up to its first
    parenthesis, so that the numbers in it do not make a kind of their own);
    ``observer_resets`` counts the friction observer's fresh starts.
    """

    applied: int = 0
    deferred: int = 0
    reordered: int = 0
    rejected: int = 0
    without_look_ahead: int = 0
    observer_resets: int = 0
    last: str = ""
    reasons: dict = field(default_factory=dict)

    def copy(self) -> "FilterStatus":
        return dataclasses.replace(self, reasons=dict(self.reasons))


class RoadFilter:
    """The dynamic road filter of one drive: raw sensor events in, :class:`Posterior` out (module docstring)."""

    def __init__(self, model: dbn.DynamicNetwork | None = None, reorder_window: float | None = None,
                 look_ahead: float | None = None, camera: Camera | None = None,
                 rcs: tuple[AcousticSensor, AcousticSensor] | None = None,
                 air: AirTemperature | None = None, speed: Speed | None = None, config=None):
        """``config``: a car's configuration (a TOML file's path, a mapping of its tables or a
        ``streams.config.Config``; default: the defaults). It sets the model, the sensors' reading models,
        the friction observer, ``reorder_window`` (s), ``look_ahead`` (m) and ``frames_ahead`` (the
        deferred frames a belief conditions on; README, "The road ahead"); an argument given here wins
        over it."""
        self.config = cfg = load_config(config)
        self.reorder_window = number("reorder_window [s]", cfg.reorder_window if reorder_window is None
                                     else reorder_window, 0.0, MAX_REORDER_WINDOW)
        self.look_ahead = number("look_ahead [m]", cfg.look_ahead if look_ahead is None else look_ahead,
                                 0.0, MAX_LOOK_AHEAD)
        if model is not None and not isinstance(model, dbn.DynamicNetwork):
            raise ValueError(f"model must be a dbn.DynamicNetwork (dbn.road_model()), got {type(model).__name__}")
        self.model = model or cfg.road_model()
        self.readers = dict(cfg.readers())
        for name, reader in (("camera", camera), ("rcs_left", rcs and rcs[0]), ("rcs_right", rcs and rcs[1]),
                             ("air_temperature", air), ("speed", speed)):
            if reader is not None:
                self.readers[name] = reader
        self._filter = self.model.filter()
        self._slices = tuple(self.model.compiled.out_slices[v] for v in ("R", "W", "T", "P", "mu_max"))
        self._out_columns = np.concatenate([np.arange(sl.start, sl.stop) for sl in self._slices])
        camera = self.model.channels.get("camera")  # a deferred frame's likelihood has the camera node's states
        self._k_cam = self.model.slice.variables[camera.node].card if camera is not None else 0
        #: the most deferred frames (the road ahead) that a belief conditions on (filter.frames_ahead)
        self.frames_ahead = cfg.frames_ahead if camera is not None and self.look_ahead > 0 else 0
        self._dyn = _Dynamic()
        self._waiting = None  # the latest frames asked for by _frames_waiting, as arrays, and their key
        self._frame_arrays: _FrameArrays | None = None  # the deferred frames' list as arrays, as far as asked for
        self._history: deque = deque()  # (event, filter state before it, dynamic state before it)
        self._spare: list = []  # arrays of dropped saved states, for the next ones
        # while the filter's state has not changed: the array saved of it last, and its marginals
        self._saved: np.ndarray | None = None
        self._marginals: np.ndarray | None = None
        self._guarded = 0       # calls under way that put everything back if they fail
        self.status = FilterStatus()
        self.observer = None  # the friction observer of the configured car, made by the first update_bus
        self._bus_t = -math.inf
        self._recording: _Recording | None = None

    def __repr__(self) -> str:
        belief = "" if self._dyn.last_t == -math.inf else "; " + repr(self.current())[len("Posterior("):-1]
        return (f"RoadFilter(reorder window {self.reorder_window:g} s, look-ahead {self.look_ahead:g} m, "
                f"{self.status.applied:,} events applied{belief})")

    # -- readings ------------------------------------------------------------
    def _reading(self, sensor: str, value, scores):
        """Validate a reading: (channel, state, likelihood), ('speed', v, None), ('predict', ...) or
        ('hold', ...)."""
        if sensor == "predict" or sensor == "hold":
            return sensor, None, None
        return read(self.readers, sensor, value, scores)

    # -- the core: apply one event in order -------------------------------------
    def _schedule(self, dyn: _Dynamic, t: float, reading, emit) -> tuple[str | None, bool]:
        """The filter steps of one in-order event, through ``emit(t, s, channel, state, lik)``: first
        every deferred camera frame that falls due by ``t`` (each at its own moment), then the event's
        own step, always the last; a speed sample and a deferred frame, which carry no evidence at
        ``t``, take none. Updates ``dyn``; returns the event's note (None: nothing to say) and whether
        it took a step of its own."""
        channel, state, lik = reading
        while dyn.pending and dyn.first()[0] <= dyn.odometer(t):
            due, _, st, lk = dyn.first()
            dyn.pop()
            dyn.stepped()
            emit(min(max(dyn.time_at(due), dyn.last_t), t), due, "camera", st, lk)
        s = dyn.odometer(t)
        note, stepped = None, False
        if channel == "predict":
            dyn.stepped()
            emit(t, s)
            stepped = True
        elif channel == "speed":
            dyn.odo_s, dyn.odo_t, dyn.speed = s, t, state
        elif channel == "hold":
            pass
        elif channel == "camera" and self.look_ahead > 0:
            if math.isnan(dyn.speed):
                dyn.stepped()
                emit(t, s, channel, state, lik)
                stepped = True
                note = _AT_ONCE_NOTE
            else:
                due = s + self.look_ahead  # the odometer only grows: the pending frames stay in due order
                tau = t + min(self.look_ahead / dyn.speed, MAX_WAIT) if dyn.speed > 0.0 else t
                dyn.push((due, max(tau, dyn.frames[dyn.tail - 1][1]) if dyn.pending else tau, state, lik))
                note = _DEFERRED_TO + odometer_detail(due)
        else:
            dyn.stepped()
            emit(t, s, channel, state, lik)
            stepped = True
        dyn.last_t = max(dyn.last_t, t)
        return note, stepped

    @staticmethod
    def _status(code: int, note: str | None) -> str:
        return f"rejected: {STATUS_TEXT[code]}" if code != 0 else (note or "ok")

    def _apply(self, ev: _Event, reading) -> str:
        codes = []
        note, stepped = self._schedule(self._dyn, ev.t, reading,
                                       lambda *step: codes.append(self._filter.step(*step)))
        if codes:
            self._changed()
        return self._status(codes[-1] if stepped else 0, note)

    def _changed(self) -> None:
        """The filter's state may have changed: no saved array or marginals stand for it any more."""
        self._saved = self._marginals = None

    def _posterior(self, t: float, status: str) -> Posterior:
        m = self._marginals
        if m is None:  # the events that take no step share the latest step's marginals (read-only)
            m = self._marginals = self._belief_row()
            m.flags.writeable = False
        r, w, tt, p, mu = self._slices
        post = object.__new__(Posterior)  # the frozen dataclass's __init__ costs a microsecond; update's path
        post.__dict__.update(t=t, R=m[r], W=m[w], T=m[tt], P=m[p], mu=m[mu], log_evidence=self._filter.log_evidence,
                             status=status)
        return post

    def _belief_row(self) -> np.ndarray:
        """The marginals after the latest step, given also the nearest ``frames_ahead`` camera frames that
        waited then (the road ahead, which the filter applies when the odometer reaches it)."""
        ahead = self._frames_waiting()
        if ahead is None:
            return self._filter.marginal_row()
        return self._filter.marginal_row_ahead("camera", *ahead[:5], key=ahead[5])

    def _frames_waiting(self) -> tuple | None:
        """The nearest ``frames_ahead`` frames that waited at the latest step, as ``marginal_row_ahead``'s
        arguments and key (None: none). The list's entries below a tail never change (``_Dynamic``), so
        the key names them, and the arrays of the latest frames asked for serve again."""
        dyn = self._dyn
        k = min(dyn.step_tail - dyn.head, self.frames_ahead)
        if k <= 0:
            return None
        key = (dyn.frames, dyn.head, dyn.head + k)
        made = self._waiting
        if made is not None and made[5][0] is key[0] and made[5][1:] == key[1:]:
            return made
        self._waiting = (*self._frame_list().waiting(dyn.head, dyn.head + k), key)
        return self._waiting

    def _frame_list(self) -> _FrameArrays:
        """The filter's list of deferred frames as arrays (:class:`_FrameArrays`)."""
        frames = self._dyn.frames
        arrays = self._frame_arrays
        if arrays is None or arrays.frames is not frames:
            arrays = self._frame_arrays = _FrameArrays(frames, self.model.compiled.kmax_obs)
        return arrays

    def _frames_as_arrays(self, lo: int, hi: int) -> tuple:
        """The deferred frames lo..hi-1 of the filter's list as arrays (:meth:`_FrameArrays.upto`)."""
        return self._frame_list().upto(lo, hi)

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
            kind = inner.split(" (", 1)[0]
            st.reasons[kind] = st.reasons.get(kind, 0) + 1

    # -- the public API -------------------------------------------------------
    def update(self, t: float, sensor: str, value: str | float | None = None,
               scores: Sequence[float] | np.ndarray | None = None) -> Posterior:
        """Take one event; returns the belief at ``t`` (for a late event: at the latest time). A speed
        sample or a deferred camera frame takes no slice: its belief is the one after the latest reading."""
        t = event_time(t)
        _not_predict(sensor)
        return self._take(_Event(t, sensor, value, scores))

    def update_bus(self, t: float, steering: float, torques: Sequence[float] | np.ndarray,
                   omegas: Sequence[float] | np.ndarray, yaw_rate: float, ax: float,
                   ay: float, speed: float | None = None) -> Posterior:
        """A sample of the vehicle bus (units and signs in :mod:`sensors.vehicle`; steering at the wheels).

        The friction observer of the configured car runs inside on these
        samples, each with the time step since the previous one; while it
        emits, its estimate enters as a ``friction_observer`` event at ``t``.
        A sample without an estimate carries no evidence and, like a speed
        sample, takes no slice: its belief is the one after the latest reading
        (its time still counts as the latest event's, for the reorder window).
        The observer is itself a filter, so bus samples must come in order: a
        late one is rejected. A signal that is missing, not a number or outside
        its plausible range (``sensors.observer.BusLimits``) raises
        ``ValueError`` and changes nothing; an observer whose state stops being
        finite starts afresh, and the sample's status says so. ``speed``, a
        speed over ground (m/s, e.g. GNSS), is one more measurement for the
        observer where there is one. Replay with a bus table (``streams.bus``)
        does the same.
        """
        from .bus import MAX_SPEED, OBSERVER_RESET

        t = event_time(t)
        if self.observer is None:
            self.observer = self.config.friction_observer()
            self._bus_t = -math.inf
        values = self.observer.limits.check(steering, torques, omegas, yaw_rate, ax, ay)  # raises before any change
        if speed is not None:
            speed = number("bus sample: speed [m/s]", speed, 0.0, MAX_SPEED)
        if t <= self._bus_t:
            status = f"rejected: bus sample not after the previous one (at {t:.6g} s, previous {self._bus_t:.6g} s)"
            self._count(status)
            return rejected(self.current(), t, status)
        resets = self.observer.resets
        estimate = self.observer.step_checked(values, None if self._bus_t == -math.inf else t - self._bus_t,
                                              speed)
        self._bus_t = t
        reset = self.observer.resets != resets
        if reset:
            self.status.observer_resets += 1
        if reset or estimate is None:
            held = self._take(_Event(t, "hold", None, None))
            return dataclasses.replace(held, status=OBSERVER_RESET) if reset else held
        return self.update(t, "friction_observer", estimate.mu)

    def predict(self, t: float) -> Posterior:
        """The belief at ``t`` without new evidence (deferred frames due by then are applied)."""
        return self._take(_Event(event_time(t), "predict", None, None))

    def _take(self, ev: _Event) -> Posterior:
        reading = self._reading(ev.sensor, ev.value, ev.scores)  # raises before anything changes
        latest = self._dyn.last_t
        if ev.t < latest - self.reorder_window:
            return self._refuse(ev.t, f"rejected: older than the reorder window ({latest - ev.t:.3g} s before "
                                      f"the latest event; the window is {self.reorder_window:g} s)")
        if ev.t >= latest:
            self._remember(ev)
            status = self._apply(ev, reading)
        else:
            # a late event: back to the state before the first later one, then forward again
            i = bisect.bisect_right([h[0].t for h in self._history], ev.t)
            if i == len(self._history):
                return self._refuse(ev.t, "rejected: cannot be put back in its place (the filter keeps no "
                                          "state from before it: it came after a final batch or a restore)")
            with self._undone_on_error():
                later = [h[0] for h in list(self._history)[i:]]
                _, state, dyn = self._history[i]
                for _ in range(len(self._history) - i):
                    self._history.pop()
                self._filter.state[:] = state
                self._changed()
                self._dyn = dyn.copy()
                self._remember(ev)
                status = "reordered: " + self._apply(ev, reading)
                for e in later:
                    self._remember(e)
                    self._apply(e, self._reading(e.sensor, e.value, e.scores))
        self._count(status)
        self._forget()
        return self._posterior(self._dyn.last_t, status)

    def _refuse(self, t: float, status: str) -> Posterior:
        self._count(status)
        return rejected(self.current(), t, status)

    @contextmanager
    def _undone_on_error(self):
        """Everything a call can change is put back as it was if the call fails half-way."""
        saved = (self._filter.state.copy(), self._dyn.copy(), deque(self._history), self.status.copy())
        recorded = self._recording and self._recording.mark()
        self._guarded += 1
        try:
            yield
        except BaseException:
            self._filter.state[:] = saved[0]
            self._changed()
            self._dyn, self._history, self.status = saved[1:]
            if recorded:
                self._recording.undo(recorded)
            raise
        finally:
            self._guarded -= 1

    def update_many(self, times: Sequence[float] | np.ndarray, sensors: Sequence[str] | np.ndarray,
                    values: Sequence[str | float | None] | np.ndarray,
                    scores: Sequence[Sequence[float] | np.ndarray | None] | None = None) -> Posteriors:
        """Many events at once: the same beliefs, statuses and final state as ``update`` on each in turn.

        A reading ``update`` would refuse with ``ValueError`` gets the status
        ``rejected: <why>`` here (and the latest belief, at the event's own
        time) instead, and changes nothing. The in-order part of the events
        runs through the compiled batch kernel; the last ``reorder_window``
        seconds, and any events that come out of order, go through ``update``
        so that a later event can still be put back in its place. Arguments of
        the wrong shape or type raise ``ValueError`` and change nothing.
        """
        times, sensors, values, scores = _event_columns(times, sensors, values, scores)
        n = times.shape[0]
        t_out, num, status = _columns(times)  # each row at its event's own time
        with self._undone_on_error():
            for lo in range(0, n, BATCH_SPAN):
                hi = min(lo + BATCH_SPAN, n)
                readings = self.parse_many(times[lo:hi], sensors[lo:hi], values[lo:hi], scores[lo:hi])
                valid = readings.valid
                i = lo
                while i < hi:
                    fast = self._fast_prefix(times[i:hi], valid[i - lo:])
                    if fast:
                        self._run_batch(times[i:i + fast], readings.take(slice(i - lo, i - lo + fast)),
                                        num[i:i + fast], status, i)
                        i += fast
                        continue
                    post = apply_event(self, times[i], sensors[i], values[i], scores[i])
                    num[i] = _row(post)
                    status[i], t_out[i] = post.status, post.t
                    i += 1
        return _posteriors(t_out, num, status)

    def run_final(self, times: Sequence[float] | np.ndarray, readings: Readings | list) -> Posteriors:
        """Parsed events (:meth:`parse_many`, or a list of :meth:`parse`'s results) that are final: the valid
        ones in time order from the latest, and no later event older than them will come. All run
        through the compiled kernel, and the reorder history is dropped (a later event older than the
        latest is rejected). Row i holds the belief after event i (for a refused reading, the latest
        belief) at ``times[i]``; a ``PREDICT`` reading (in a list: ``("predict", None, None)``)
        advances without evidence."""
        times = np.asarray(times, dtype=np.float64)
        n = times.shape[0]
        if len(readings) != n:
            raise ValueError(f"times has {n} entries but readings has {len(readings)}")
        if not isinstance(readings, Readings):
            readings = self.as_readings(readings)
        vt = times[readings.valid]
        if vt.size and not (np.all(np.isfinite(vt)) and vt[0] >= self._dyn.last_t and np.all(np.diff(vt) >= 0)):
            raise ValueError("run_final needs the valid events in time order, none before the latest event")
        t_out, num, status = _columns(times)
        steps = np.full(n, -1, dtype=np.int64) if self._recording is not None else None
        with self._undone_on_error():
            for lo in range(0, n, BATCH_SPAN):
                hi = min(lo + BATCH_SPAN, n)
                self._run_batch(times[lo:hi], readings.take(slice(lo, hi)), num[lo:hi], status, lo,
                                None if steps is None else steps[lo:hi])
            self._history.clear()
        return _posteriors(t_out, num, status, steps)

    def record(self) -> None:
        """From now on keep every step that :meth:`run_final` takes (about 40 bytes each, plus 64 per
        likelihood vector), so that :meth:`smoothed` can revise its rows with later readings; each
        :class:`Posteriors` it returns then names its rows' steps in ``step``. Online ``update`` and
        ``predict`` calls are not recorded: record a filter that only ``run_final`` drives."""
        self._recording = _Recording(self._filter.state.copy())

    def recorded_steps(self) -> tuple:
        """The recorded steps as ``dbn.ForwardFilter.run``'s arguments (times, odometer, channel indices,
        state indices, likelihood rows, each step's likelihood row), from the state in ``record``."""
        rec = self._recording
        if rec is None:
            raise ValueError("no recording: call record() before run_final")
        t, s, c, v = (np.concatenate(part) if part else np.empty(0, kind)
                      for part, kind in zip(rec.parts[:4], (np.float64, np.float64, np.int64, np.int64)))
        soft = np.concatenate(rec.parts[4]) if rec.parts[4] else np.zeros((1, self.model.compiled.kmax_obs))
        rows = np.concatenate(rec.parts[5]) if rec.parts[5] else np.empty(0, np.int64)
        return t, s, c, v, soft, rows

    def smoothed(self, lag: float | None = None) -> np.ndarray:
        """The belief after every recorded step, given the readings after it too (and the camera frames
        still waiting at the end, as the filter's latest belief is): one row per step with
        the 20 probabilities of R, W, T, P and mu_max (the order of :class:`Posteriors`' columns).
        ``lag=None``: given every recorded reading (forward-backward over the whole drive);
        ``lag`` (seconds): given at least ``lag`` and under ``2 lag`` seconds of later readings
        (``dbn.ForwardFilter.smooth``). The filter itself does not change."""
        f = dbn.ForwardFilter(self.model, self._recording.state if self._recording else None)
        ahead = self._frames_waiting()  # the frames still waiting at the end: the road not yet reached
        out, _, _ = f.smooth(*self.recorded_steps(), lag=lag,
                             beta_end=None if ahead is None else self._filter.message_ahead("camera", *ahead[:5]))
        sl = self.model.compiled.out_slices
        return np.concatenate([out[:, sl[v]] for v in ("R", "W", "T", "P", "mu_max")], axis=1)

    def parse(self, t: float, sensor: str, value: str | float | None,
              scores: Sequence[float] | np.ndarray | None = None) -> tuple | str:
        """An event's reading for :meth:`run_final`, or the text of its rejection (``update``'s
        ``ValueError``); nothing changes."""
        try:
            event_time(t)
            _not_predict(sensor)
            return self._reading(sensor, _value(value, scores), scores)
        except ValueError as err:
            return f"rejected: {err}"

    def parse_many(self, times: Sequence[float] | np.ndarray, sensors: Sequence[str],
                   values: Sequence[str | float | None] | np.ndarray,
                   scores: Sequence[Sequence[float] | np.ndarray | None] | None = None) -> Readings:
        """:meth:`parse` of many events at once, as :class:`Readings`: each sensor's readings converted in
        bulk (the one-event path only for the readings it refuses, to name why). ``sensors``: names, or
        their indices in :data:`SENSORS` (an integer array, as replay reads a log's column)."""
        n = len(times)
        t = np.asarray(times)
        t = t.astype(np.float64) if t.dtype.kind in "fiu" and t.ndim == 1 else np.full(n, math.nan)
        by_one = ~(np.isfinite(t) & (np.abs(t) <= MAX_TIME))
        if isinstance(values, np.ndarray) and values.dtype.kind in "fiu":
            x = values.astype(np.float64)
        else:  # labels and what is not a number go the one-event way; None is an empty value, as NaN
            x = np.fromiter((v if type(v) in (float, int) else math.nan for v in values), np.float64, n)
            by_one |= np.fromiter((type(v) not in (float, int) and v is not None for v in values), bool, n)
        code = sensor_codes(sensors, n)
        scored = (np.zeros(n, bool) if scores is None else
                  np.fromiter((sc is not None for sc in scores), bool, n))
        out = Readings.empty(n, self.model.compiled.kmax_obs)
        index = self.model.compiled.channel_index
        soft = []

        def likelihoods(at, lik, ok, channel):
            good = at[ok]
            out.chan[good], out.obs[good] = index[channel], -1
            out.row[good] = sum(len(b) for b in soft) + np.arange(good.size)
            soft.append(np.pad(lik[ok], ((0, 0), (0, out.soft.shape[1] - lik.shape[1]))))

        for sensor in SENSORS:
            mine = (code == _SENSOR_INDEX[sensor]) & ~by_one
            at = np.flatnonzero(mine & ~scored)
            reader = self.readers[sensor]
            if sensor == "camera" and scored.any():  # classifier scores, beside an empty value
                with_scores = np.flatnonzero(mine & scored)
                lik, ok = reader.score_rows([scores[i] for i in with_scores.tolist()])
                ok &= np.isnan(x[with_scores])
                likelihoods(with_scores, lik, ok, reader.channel)
                by_one[with_scores[~ok]] = True
            if not at.size:
                continue
            v = x[at]
            if sensor == "speed":
                value, ok = reader.values(v)
                out.value[at] = value
                out.chan[at] = SPEED
            elif sensor == "air_temperature":
                lik, ok = reader.likelihoods(v)
                likelihoods(at, lik, ok, reader.channel)
            else:
                state, ok = reader.states(v) if sensor == "camera" else reader.classify_many(v)
                out.chan[at] = index[reader.channel]
                out.obs[at] = state
            by_one[at[~ok]] = True
        if soft:
            out.soft = np.concatenate(soft)
        by_one |= (scored & (code != _SENSOR_INDEX["camera"])) | (code < 0)
        one = np.flatnonzero(by_one)
        if one.size:
            def items(col):  # python values, as parse's messages show them
                return col[one].tolist() if isinstance(col, np.ndarray) else [col[i] for i in one.tolist()]

            given = [None] * one.size if scores is None else items(scores)
            parsed = [self.parse(*event) for event in zip(items(times), sensor_names(sensors, one), items(values),
                                                          given)]
            out = self._put(out, one, parsed)
        return out

    def as_readings(self, parsed: list) -> Readings:
        """Parsed events (:meth:`parse`'s tuples and rejection texts) as :class:`Readings`."""
        return self._put(Readings.empty(len(parsed), self.model.compiled.kmax_obs), np.arange(len(parsed)), parsed)

    def _put(self, out: Readings, at: np.ndarray, parsed: list) -> Readings:
        """``out`` with the events ``at`` set from :meth:`parse`'s results ``parsed``."""
        index = self.model.compiled.channel_index
        rows = []
        for i, r in zip(at.tolist(), parsed):
            if isinstance(r, str):
                out.refuse(i, r)
                continue
            channel, state, lik = r
            out.row[i] = -1
            if channel == "predict":
                out.chan[i] = PREDICT
            elif channel == "hold":
                out.chan[i] = HOLD
            elif channel == "speed":
                out.chan[i], out.value[i] = SPEED, state
            else:
                out.chan[i] = index[channel]
                if lik is None:
                    out.obs[i] = state
                else:
                    out.obs[i] = -1
                    out.row[i] = out.soft.shape[0] + len(rows)
                    vec = np.zeros(out.soft.shape[1])
                    vec[:len(lik)] = lik
                    rows.append(vec)
        if rows:
            out.soft = np.concatenate([out.soft, np.array(rows)])
        return out

    def _fast_prefix(self, times: np.ndarray, valid: np.ndarray) -> int:
        """How many leading events can go through the batch kernel: the valid readings in order from
        the latest event, each older than the reorder window's reach from where the latest will
        then be at least (the latest valid time among them), so that no later event can reach back
        past them. Refused readings change nothing and may sit anywhere in the batch."""
        if not valid.any():
            return len(valid)
        vt = times[valid]
        running = np.maximum.accumulate(np.concatenate([[self._dyn.last_t], vt]))
        back = np.flatnonzero(vt < running[:-1])          # valid events that come out of order
        pos = np.flatnonzero(valid)
        end = int(pos[back[0]]) if back.size else len(valid)
        horizon = running[back[0]] if back.size else running[-1]
        late_enough = np.flatnonzero(valid[:end] & (times[:end] >= horizon - self.reorder_window))
        return int(late_enough[0]) if late_enough.size else end

    def _run_batch(self, times, readings: Readings, num, status, offset, steps=None):
        """In-order events through the compiled kernel: the steps ``_apply`` would take one by one,
        scheduled in one compiled pass (:mod:`streams._schedule`) and run in one call. Nothing changes
        until the kernel has run. The rows go to ``num`` (:func:`_columns`' block) and
        ``status[offset:]``; ``steps`` (when recording) gets each row's recorded step."""
        from ._schedule import gather_rows, schedule

        compiled = self.model.compiled
        n = len(times)
        dyn = self._dyn
        waiting = dyn.tail - dyn.head
        cap = waiting + n
        q_due, q_tau, q_obs, q_row = np.empty(cap), np.empty(cap), np.empty(cap, np.int64), np.empty(cap, np.int64)
        # soft rows: a zero row, the readings', then the waiting frames'
        q_liks = np.zeros((0, compiled.kmax_obs))
        if waiting:
            q_due[:waiting], q_tau[:waiting], q_obs[:waiting], liks = self._frames_as_arrays(dyn.head, dyn.tail)
            soft_frames = q_obs[:waiting] < 0
            q_row[:waiting] = np.where(soft_frames, readings.soft.shape[0] + np.cumsum(soft_frames), -1)
            q_liks = liks[soft_frames]
        soft = np.concatenate([np.zeros((1, compiled.kmax_obs)), readings.soft, q_liks])
        row = np.where(readings.row >= 0, readings.row + 1, -1)
        state = np.array([dyn.last_t, dyn.odo_t, dyn.odo_s, dyn.speed])
        k_t, k_s = np.empty(cap + n), np.empty(cap + n)
        k_c, k_v, k_row, k_lo, k_hi = (np.empty(cap + n, np.int64) for _ in range(5))
        own, note, due_of = np.empty(n, np.int64), np.empty(n, np.int8), np.empty(n)
        nk, head, tail = schedule(np.asarray(times, np.float64), readings.chan, readings.obs, readings.value, row,
                                  compiled.channel_index.get("camera", -9), float(self.look_ahead), state,
                                  q_due, q_tau, q_obs, q_row, waiting, k_t, k_s, k_c, k_v, k_row, k_lo, k_hi,
                                  own, note, due_of)
        before = _row(self.current())
        refused = readings.chan == REFUSED
        if steps is not None:
            steps[:] = own + self._recording.count  # a row before any step: the count - 1
        if refused.all():  # nothing to take, nothing changes
            num[:, :20] = before[:20]
            num[:, 20] = math.nan
            for e in range(n):
                status[offset + e] = readings.text[e]
            return
        # the events with a step of their own (the others' rows show the latest step before them)
        stepped = (readings.chan == PREDICT) | ((readings.chan >= 0) & (note != NOTE_DEFERRED))
        logev_before = self._filter.log_evidence
        kernel = (k_t[:nk], k_s[:nk], k_c[:nk], k_v[:nk], soft, k_row[:nk])
        want = np.zeros(nk, np.bool_)  # the rows' steps (not those of the frames that fell due)
        want[own[own >= 0]] = True
        ahead = None
        if self.frames_ahead and nk and np.any(k_hi[:nk] > k_lo[:nk]):
            ahead = ("camera", q_due[:tail], q_tau[:tail], q_obs[:tail], q_row[:tail], k_lo[:nk],
                     np.minimum(k_hi[:nk], k_lo[:nk] + self.frames_ahead))
        if nk:
            out, k_logev, codes = self._filter.run(*kernel, want=want, ahead=ahead)
            self._changed()
            if self._recording is not None:
                self._recording.add(kernel)
        else:  # no step: every row is before any; one placeholder entry for the indexing below
            out, k_logev, codes = np.empty((0, compiled.n_out)), np.full(1, logev_before), np.zeros(1, np.int8)
        # the frames that wait, and those that waited at the latest step (its queue then began at head)
        step_tail = int(k_hi[nk - 1]) - head if nk else dyn.step_tail - dyn.head
        self._dyn = _Dynamic(float(state[0]), float(state[1]), float(state[2]), float(state[3]),
                             [(float(q_due[j]), float(q_tau[j]), None if q_row[j] >= 0 else int(q_obs[j]),
                               soft[q_row[j], :self._k_cam].copy() if q_row[j] >= 0 else None)
                              for j in range(head, tail)], 0, tail - head, step_tail)
        self._history.clear()  # nothing later can reach back past these events (see _fast_prefix)
        # a rejected step leaves the filter's log-evidence as the step before it left it
        ok = codes == 0
        last_ok = np.maximum.accumulate(np.where(ok, np.arange(len(codes)), -1))
        k_logev = np.where(last_ok >= 0, k_logev[np.maximum(last_ok, 0)], logev_before)
        from_kernel = own >= 0
        if nk:
            gather_rows(out, own, self._out_columns, num)
        if not from_kernel.all():  # the rows before the batch's first step
            num[~from_kernel, :20] = before[:20]
        num[:, 20] = np.where(refused, math.nan, np.where(from_kernel, k_logev[np.maximum(own, 0)], logev_before))
        # the statuses: "ok" but where a step was refused, a reading refused, or a camera frame noted
        code = np.where(stepped, codes[np.maximum(own, 0)], 0)
        deferred, at_once, failed = note == NOTE_DEFERRED, note == NOTE_AT_ONCE, code != 0
        rows = status[offset:offset + n]
        rows.code[deferred], rows.due[deferred] = DEFERRED, due_of[deferred]
        rows.code[at_once], rows.detail[at_once] = AT_ONCE, NO_SPEED
        rows.code[failed], rows.detail[failed] = REJECTED, _STATUS_TEXTS[code[failed]]
        for e in np.flatnonzero(refused).tolist():  # texts made when the reading was refused
            rows[e] = readings.text[e]
        # the counts of update (a refused reading changes nothing, its count neither)
        st = self.status
        plain = ~refused & ~failed
        st.applied += int(np.count_nonzero(plain & (note == 0)))
        st.deferred += int(np.count_nonzero(plain & deferred))
        st.without_look_ahead += int(np.count_nonzero(plain & at_once))
        for e in np.flatnonzero(~refused & failed).tolist():
            self._count(rows[e])
        taken = np.flatnonzero(~refused)
        if taken.size:
            st.last = rows[int(taken[-1])]

    @property
    def latest(self) -> float:
        """The time of the latest event applied (-inf before the first)."""
        return self._dyn.last_t

    def current(self, status: str = "ok") -> Posterior:
        """The latest belief, without advancing the filter (at the latest event's time)."""
        return self._posterior(self._dyn.last_t, status)

    def _remember(self, ev: _Event):
        state = self._saved
        if state is None:  # else the state has not changed since it was saved: the entries share the array
            state = self._spare.pop() if self._spare else np.empty_like(self._filter.state)
            np.copyto(state, self._filter.state)
            self._saved = state
        self._history.append((ev, state, self._dyn.copy()))

    def _forget(self):
        """Drop the saved states that no late event can reach any more, and keep their arrays for reuse
        (not within a call that may still be undone: its saved history holds them)."""
        horizon = self._dyn.last_t - self.reorder_window
        while len(self._history) > 1 and self._history[1][0].t < horizon:
            state = self._history.popleft()[1]
            if (not self._guarded and len(self._spare) < SPARE_STATES and state is not self._history[0][1]
                    and state is not self._saved):  # an array no other entry shares
                self._spare.append(state)

    # -- snapshots ------------------------------------------------------------
    def snapshot(self) -> dict:
        """Everything needed to resume exactly: a dict of plain values and arrays (picklable)."""
        return {
            "version": 6, "reorder_window": self.reorder_window, "look_ahead": self.look_ahead,
            "config": self.config, "model": self.model, "readers": self.readers, "state": self._filter.state.copy(),
            "dynamic": self._dyn.copy(),
            "history": [(e, s.copy(), d.copy()) for e, s, d in self._history],
            "status": self.status.copy(),
            "observer": copy.deepcopy(self.observer), "bus_t": self._bus_t,
        }

    @classmethod
    def restore(cls, snapshot: dict) -> "RoadFilter":
        """A filter that resumes exactly where ``snapshot`` (from :meth:`snapshot`) left off.

        A snapshot with a missing or mistyped entry, or whose belief is not
        finite, non-negative and normalised, raises ``ValueError``.
        """
        if not isinstance(snapshot, dict) or snapshot.get("version") != 6:
            raise ValueError("not a RoadFilter snapshot of this roadbn (version 6)")
        missing = sorted(set(_SNAPSHOT_TYPES) - set(snapshot))
        if missing:
            raise ValueError(f"RoadFilter snapshot: missing {', '.join(missing)}")
        for key, kind in _SNAPSHOT_TYPES.items():
            if not isinstance(snapshot[key], kind):
                raise ValueError(f"RoadFilter snapshot: {key} is a {type(snapshot[key]).__name__}, "
                                 f"not a {kind.__name__ if isinstance(kind, type) else kind[0].__name__}")
        f = cls(model=snapshot["model"], reorder_window=snapshot["reorder_window"],
                look_ahead=snapshot["look_ahead"], config=snapshot["config"])
        readers = snapshot["readers"]
        if set(readers) != set(f.readers):
            raise ValueError(f"RoadFilter snapshot: readers must name {sorted(f.readers)}")
        for name, reader in readers.items():
            if not isinstance(reader, type(f.readers[name])):
                raise ValueError(f"RoadFilter snapshot: readers[{name!r}] is a {type(reader).__name__}, not a "
                                 f"{type(f.readers[name]).__name__}")
        f.readers = dict(readers)
        if snapshot["state"].dtype != np.float64:
            raise ValueError(f"RoadFilter snapshot: state is {snapshot['state'].dtype}, not float64 as snapshot() "
                             "gives it")
        try:
            f._filter = dbn.ForwardFilter(f.model, snapshot["state"])
        except (TypeError, ValueError) as err:
            raise ValueError(f"RoadFilter snapshot: state: {err}") from None
        if not np.all(np.isfinite(f._filter.state[:2])):
            raise ValueError("RoadFilter snapshot: the state's time or odometer is not finite")
        dyn = snapshot["dynamic"]
        if not (not math.isnan(dyn.last_t) and dyn.last_t < math.inf and math.isfinite(dyn.odo_s)
                and (math.isnan(dyn.speed) or 0.0 <= dyn.speed < math.inf)
                and 0 <= dyn.head <= dyn.tail <= len(dyn.frames) and 0 <= dyn.step_tail <= len(dyn.frames)):
            raise ValueError("RoadFilter snapshot: dynamic (the odometer, the latest time, the frames waiting) is "
                             "not a state the filter can be in")
        f._dyn = dyn.copy()
        history = []
        for entry in snapshot["history"]:
            if not (isinstance(entry, tuple) and len(entry) == 3 and isinstance(entry[0], _Event)
                    and isinstance(entry[2], _Dynamic)):
                raise ValueError("RoadFilter snapshot: history entries must be (event, state, dynamic)")
            state = np.array(entry[1], dtype=np.float64)
            if state.shape != f._filter.state.shape:
                raise ValueError("RoadFilter snapshot: a history state does not fit the model")
            _check_belief(state[f.model.compiled.belief], "history")
            history.append((entry[0], state, entry[2].copy()))
        f._history = deque(history)
        f.status = snapshot["status"].copy()
        if snapshot["observer"] is not None:
            from sensors.observer import FrictionObserver  # loaded already: the snapshot holds one

            if not isinstance(snapshot["observer"], FrictionObserver):
                raise ValueError(f"RoadFilter snapshot: observer is a {type(snapshot['observer']).__name__}, "
                                 "not a FrictionObserver or None")
        f.observer = copy.deepcopy(snapshot["observer"])
        f._bus_t = float(snapshot["bus_t"])
        return f


_SNAPSHOT_TYPES = {"reorder_window": (Real,), "look_ahead": (Real,), "config": Config, "model": dbn.DynamicNetwork,
                   "readers": dict, "state": np.ndarray, "dynamic": _Dynamic, "history": list,
                   "status": FilterStatus, "bus_t": (Real,), "observer": object}


class _Recording:
    """The kernel steps of :meth:`RoadFilter.run_final` since :meth:`RoadFilter.record`, in batches."""

    def __init__(self, state: np.ndarray):
        self.state = state   # the filter's state before the first
        self.count = 0
        self.parts: list = [[] for _ in range(6)]  # times, odometer, channels, values, soft, soft rows
        self._soft_rows = 0

    def add(self, kernel: tuple) -> None:
        t, s, c, v, soft, rows = kernel
        for part, x in zip(self.parts, (t, s, c, v, soft, np.where(rows >= 0, rows + self._soft_rows, -1))):
            part.append(x)
        self.count += len(t)
        self._soft_rows += len(soft)

    def mark(self) -> tuple:
        return len(self.parts[0]), self.count, self._soft_rows

    def undo(self, mark: tuple) -> None:
        """Back to where :meth:`mark` was taken."""
        for part in self.parts:
            del part[mark[0]:]
        _, self.count, self._soft_rows = mark


def sensor_codes(sensors: Sequence[str] | np.ndarray, n: int) -> np.ndarray:
    """The indices in :data:`SENSORS` of ``n`` sensors, given as names or as indices (-1: not a sensor's)."""
    if isinstance(sensors, np.ndarray) and sensors.dtype.kind in "iu":
        return np.where((sensors >= 0) & (sensors < len(SENSORS)), sensors, -1).astype(np.int64)
    index = _SENSOR_INDEX
    return np.fromiter((index.get(s, -1) if isinstance(s, str) else -1 for s in sensors), np.int64, n)


def sensor_names(sensors: Sequence[str] | np.ndarray, at: np.ndarray | None = None) -> list:
    """The names of sensors given as names or as indices in :data:`SENSORS` (those at ``at``: all if None)."""
    pick = slice(None) if at is None else at
    if isinstance(sensors, np.ndarray) and sensors.dtype.kind in "iu":  # an index of no sensor stays a number
        return [SENSORS[c] if 0 <= c < len(SENSORS) else c for c in sensors[pick].tolist()]
    return np.asarray(sensors, object)[pick].tolist()


def valid_mask(readings: list) -> np.ndarray:
    """Which parsed readings (:meth:`RoadFilter.parse`) are readings, not the text of a rejection."""
    return np.fromiter((not isinstance(x, str) for x in readings), bool, len(readings))


def _columns(times: np.ndarray) -> tuple:
    """Rows to fill in for ``len(times)`` events at ``times`` (a copy): the times, one block of the 20
    probabilities (R, W, T, P, mu_max) and the log-evidence, and the statuses."""
    n = times.shape[0]
    return times.copy(), np.empty((n, 21)), Statuses.ok(n)


def _row(post: Posterior) -> np.ndarray:
    """A posterior as a row of the block of :func:`_columns`."""
    return np.concatenate([post.R, post.W, post.T, post.P, post.mu, [post.log_evidence]])


def _posteriors(t: np.ndarray, num: np.ndarray, status: Statuses, steps: np.ndarray | None = None) -> Posteriors:
    """:class:`Posteriors` of the rows of :func:`_columns`, each field a view of the block."""
    return Posteriors(t, num[:, 0:3], num[:, 3:6], num[:, 6:10], num[:, 10:12], num[:, 12:20], num[:, 20], status,
                      step=steps, _block=num)


def _check_belief(belief: np.ndarray, what: str):
    if not is_belief(belief):
        raise ValueError(f"RoadFilter snapshot: the belief in {what} is not finite, non-negative and "
                         "normalised")


def _event_columns(times, sensors, values, scores):
    """``update_many``'s arguments checked: times as a 1-d float64 array, the rest one entry per event."""
    for name, col in (("times", times), ("sensors", sensors), ("values", values), ("scores", scores)):
        if np.ma.isMaskedArray(col) and np.ma.is_masked(col):  # np.asarray would take the masked entries
            raise ValueError(f"{name} is a masked array with masked entries; give only the events that have values "
                             "(None for a missing value)")
    raw = np.asarray(times)
    if raw.ndim != 1 or raw.dtype.kind not in "fiu":
        raise ValueError(f"times must be a 1-d sequence of numbers (seconds), got {type(times).__name__} "
                         f"of dtype {raw.dtype} and shape {raw.shape}")
    times = raw.astype(np.float64)
    n = times.shape[0]
    columns = []
    for name, col in (("sensors", sensors), ("values", values), ("scores", scores)):
        if col is None and name == "scores":
            columns.append([None] * n)
            continue
        if isinstance(col, (str, bytes)) or not hasattr(col, "__len__") or not hasattr(col, "__getitem__"):
            raise ValueError(f"{name} must be a sequence with one entry per event, got {type(col).__name__}")
        if len(col) != n:
            raise ValueError(f"times has {n} entries but {name} has {len(col)}; give one entry per event")
        columns.append(col.tolist() if isinstance(col, np.ndarray) else col)
    return (times, *columns)

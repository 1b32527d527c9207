"""Sensor models: from a raw reading to evidence on the network's sensor node, and back.

Every model has ``channel`` (the channel of ``dbn.road_model``), ``evidence``
(a raw reading to :class:`Evidence`: a state of the sensor node, or a
likelihood vector over its states) and ``sample`` (a raw reading drawn from a
true road state with a seeded ``numpy.random.Generator``). A reading that is
not valid raises ``ValueError`` naming the sensor and the value. The network
turns evidence on the sensor node into a likelihood over its parents through
the node's CPT.

The same readings in bulk: ``states`` and ``score_rows`` (camera), ``classify_many`` (acoustic,
friction), ``likelihoods`` (air temperature) and ``values`` (speed) take an
array of raw readings and return the results with a mask of the valid ones;
a valid reading gives exactly what the one-reading method gives, and the
one-reading method names what is wrong with the others.
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from numbers import Real

import numpy as np

import dbn
from dbn.paper import CAMERA_CLASSES, ILLUSTRATIVE_CAMERA, camera_matrix, camera_row, load_confusion_matrix
from dbn.road import degraded_camera_matrix

_erfc = np.frompyfunc(math.erfc, 1, 1)  # scipy.special's would cost its import (a quarter second) at start
PAVEMENTS = ("asphalt", "concrete", "cobblestone")
WEATHERS = ("dry", "wet", "snow")
#: Upper edges (degC) of the temperature intervals T1..T4 (T1 > 5, T2 (0, 5], T3 (-21, 0], T4 <= -21).
TEMPERATURE_EDGES = (5.0, 0.0, -21.0)
#: Edges of the 8 friction classes mu1..mu8 of width 0.15 on [0, 1.2].
MU_EDGES = tuple(round(0.15 * i, 2) for i in range(9))


@dataclass(frozen=True)
class Evidence:
    """Evidence on one channel: a hard state, or a likelihood vector over the node's states."""

    channel: str
    state: int | None = None
    likelihood: np.ndarray | None = None

    def __post_init__(self):
        if (self.state is None) == (self.likelihood is None):
            raise ValueError("evidence is either a state or a likelihood vector")


def _finite(sensor: str, value, what: str = "reading") -> float:
    if type(value) is float and math.isfinite(value):  # the common case, without the abstract type checks
        return value
    if isinstance(value, bool) or not isinstance(value, (Real, np.floating, np.integer)):
        raise ValueError(f"{sensor}: the {what} {value!r} is not a number")
    try:
        x = float(value)
    except OverflowError:  # an integer beyond every float
        raise ValueError(f"{sensor}: the {what} (an integer of {value.bit_length()} bits) is not finite as a "
                         "number") from None
    if not math.isfinite(x):
        raise ValueError(f"{sensor}: the {what} {value!r} is not finite")
    return x


def _scores(sensor: str, scores, k: int) -> np.ndarray:
    try:
        vec = np.asarray(scores, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{sensor}: scores {scores!r} are not numbers") from None
    if vec.shape != (k,):
        raise ValueError(f"{sensor}: scores need {k} entries, got shape {vec.shape}")
    if not np.all(np.isfinite(vec)) or np.any(vec < 0):
        raise ValueError(f"{sensor}: scores must be finite and non-negative, got {vec.tolist()}")
    if abs(vec.sum() - 1.0) > 1e-6:
        raise ValueError(f"{sensor}: scores must sum to 1 (within 1e-6), they sum to {vec.sum():.9g}")
    return vec


def _draw(rng: np.random.Generator, probs: np.ndarray) -> int:
    return int(min(np.searchsorted(np.cumsum(probs), rng.random() * probs.sum(), side="right"),
                   len(probs) - 1))


@dataclass(frozen=True, eq=False)
class Camera:
    """The road-surface classifier: a label (index 0-6 in S_C order, or the label) or its 7 scores.

    ``nominal`` and ``degraded`` are 7x7 confusion matrices (rows: true class);
    by default the model's data files (the nominal one is illustrative).
    """

    nominal: np.ndarray = field(default_factory=lambda: load_confusion_matrix(ILLUSTRATIVE_CAMERA))
    degraded: np.ndarray = field(default_factory=degraded_camera_matrix)
    channel: str = "camera"

    def __post_init__(self):
        object.__setattr__(self, "nominal", camera_matrix(self.nominal, name="camera nominal matrix"))
        object.__setattr__(self, "degraded", camera_matrix(self.degraded, name="camera degraded matrix"))

    def evidence(self, value: str | float | None = None,
                 scores: Sequence[float] | np.ndarray | None = None) -> Evidence:
        if scores is not None:
            return Evidence(self.channel, likelihood=_scores(self.channel, scores, 7))
        if isinstance(value, str):
            if value not in CAMERA_CLASSES:
                raise ValueError(f"camera: unknown label {value!r}; labels are {list(CAMERA_CLASSES)}")
            return Evidence(self.channel, state=CAMERA_CLASSES.index(value))
        x = _finite(self.channel, value, "class index")
        if x != int(x) or not 0 <= x <= 6:
            raise ValueError(f"camera: class index {value!r} must be an integer 0-6 ({', '.join(CAMERA_CLASSES)})")
        return Evidence(self.channel, state=int(x))

    def states(self, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Class indices (float array) as states, and which are valid (integers 0-6)."""
        ok = np.isfinite(values) & (values >= 0) & (values <= 6) & (values == np.floor(values))
        return np.where(ok, values, 0).astype(np.int64), ok

    def score_rows(self, scores: Sequence) -> tuple[np.ndarray, np.ndarray]:
        """Many readings' scores (7 each) as likelihood rows, and which are valid (all of them invalid unless
        every entry has 7 numbers)."""
        try:
            mat = np.array(scores, dtype=np.float64)
        except (TypeError, ValueError):
            mat = None
        if mat is None or mat.shape != (len(scores), 7):
            return np.zeros((len(scores), 7)), np.zeros(len(scores), bool)
        ok = np.all(np.isfinite(mat) & (mat >= 0), axis=1) & (np.abs(mat.sum(axis=1) - 1.0) <= 1e-6)
        return mat, ok

    def sample(self, pavement: str, weather: str, rng: np.random.Generator, degraded: bool = False) -> int:
        """A label index for the true (pavement, weather), from the nominal or degraded matrix."""
        matrix = self.degraded if degraded else self.nominal
        return _draw(rng, matrix[camera_row(pavement, weather)])

    def sample_scores(self, label: int, rng: np.random.Generator, confidence: float = 0.8) -> np.ndarray:
        """Classifier scores whose arg-max is ``label``, mean weight ``confidence`` on it."""
        rest = rng.dirichlet(np.ones(6))
        top = float(np.clip(rng.normal(confidence, 0.08), 0.4, 0.99))
        scores = np.insert(rest * (1.0 - top), label, top)
        return scores / scores.sum()


@dataclass(frozen=True)
class AcousticSensor:
    """A piezo-acoustic road condition sensor: a raw 16-bit wetness level, 0..65535.

    The level is discretised into the 3 classes of Table 6 by ``thresholds``:
    below ``thresholds[0]`` class 1 (dry), below ``thresholds[1]`` class 2
    (damp), else class 3 (wet). The defaults put the damp band at 2-12 % of
    the range; a vehicle's own calibration should replace them.
    """

    channel: str = "rcs_left"
    thresholds: tuple[int, int] = (1500, 8000)
    #: Table 6 rows by (reported wetness, pavement), from the network.
    table: np.ndarray = field(default_factory=lambda: dbn.paper_network().cpts["S_RCS1"].table, repr=False)

    def __post_init__(self):
        lo, hi = self.thresholds
        if not 0 < lo < hi <= 65535:
            raise ValueError(f"{self.channel}: thresholds {self.thresholds} must satisfy 0 < damp < wet <= 65535")

    def classify(self, level: float) -> int:
        x = _finite(self.channel, level, "level")
        if not 0 <= x <= 65535:
            raise ValueError(f"{self.channel}: level {level!r} is outside the 16-bit range 0..65535")
        return 0 if x < self.thresholds[0] else (1 if x < self.thresholds[1] else 2)

    def classify_many(self, levels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``classify`` over an array of levels, and which are valid."""
        ok = np.isfinite(levels) & (levels >= 0) & (levels <= 65535)
        return (levels >= self.thresholds[0]).astype(np.int64) + (levels >= self.thresholds[1]), ok

    def evidence(self, level: float) -> Evidence:
        return Evidence(self.channel, state=self.classify(level))

    def sample(self, wetness: str, pavement: str, rng: np.random.Generator) -> int:
        """A raw level for the wetness the sensor currently reports (latency is the network's)."""
        cls = _draw(rng, self.table[WEATHERS.index(wetness), PAVEMENTS.index(pavement)])
        edges = (0, self.thresholds[0], self.thresholds[1], 65536)
        return int(rng.integers(edges[cls], edges[cls + 1]))


@dataclass(frozen=True)
class AirTemperature:
    """The outside-air temperature sensor, in degC, with Gaussian noise ``noise`` (standard deviation).

    A reading becomes soft evidence over the intervals T1..T4: the
    probability that the true temperature lies in each, for a flat prior
    within the interval. The default noise, 0.5 degC, is the accuracy of an
    automotive ambient-temperature sensor in steady driving.
    """

    noise: float = 0.5
    channel: str = "air_temperature"
    #: Readings outside this range are taken as faults.
    valid_range: tuple[float, float] = (-60.0, 70.0)

    def __post_init__(self):
        if not self.noise > 0:
            raise ValueError(f"air temperature: noise must be > 0 degC, got {self.noise!r}")

    def likelihood(self, celsius: float) -> np.ndarray:
        x = _finite(self.channel, celsius, "temperature")
        lo, hi = self.valid_range
        if not lo <= x <= hi:
            raise ValueError(f"air temperature: {celsius!r} degC is outside the valid range {lo}..{hi} degC")
        # the normal CDF at each interval edge: Phi(z) = erfc(-z / sqrt 2) / 2; the operations of
        # likelihoods, in Python floats (a reading a second would otherwise be update's slowest event)
        scale = self.noise * math.sqrt(2.0)
        cdf = [0.5 * math.erfc((x - e) / scale) for e in (math.inf, *TEMPERATURE_EDGES, -math.inf)]
        lik = [max(a - b, 0.0) for a, b in zip(cdf[:-1], cdf[1:])]
        total = ((lik[0] + lik[1]) + lik[2]) + lik[3]
        return np.array([v / total for v in lik])

    def likelihoods(self, celsius: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``likelihood`` of an array of readings (one row each; zeros where not valid), and which are valid."""
        lo, hi = self.valid_range
        ok = np.isfinite(celsius) & (celsius >= lo) & (celsius <= hi)
        x = np.where(ok, celsius, 0.0)
        edges = np.array([math.inf, *TEMPERATURE_EDGES, -math.inf])
        cdf = 0.5 * _erfc((x[:, None] - edges) / (self.noise * math.sqrt(2.0))).astype(np.float64)
        lik = np.clip(cdf[:, :-1] - cdf[:, 1:], 0.0, None)
        lik /= lik.sum(axis=1, keepdims=True)
        lik[~ok] = 0.0
        return lik, ok

    def evidence(self, celsius: float) -> Evidence:
        return Evidence(self.channel, likelihood=self.likelihood(celsius))

    def sample(self, celsius: float, rng: np.random.Generator) -> float:
        return float(celsius + rng.normal(0.0, self.noise))


@dataclass(frozen=True)
class FrictionClass:
    """The friction observer's mu_max estimate as evidence: its class of S_FO (Table 5).

    Table 5 gives P(observer class | true class), so the estimate enters as the
    hard class it falls in; estimates above 1.2 fall in mu8. The observer
    itself is :class:`sensors.observer.FrictionObserver`.
    """

    channel: str = "friction_observer"
    valid_range: tuple[float, float] = (0.0, 2.0)

    def classify(self, mu: float) -> int:
        x = _finite(self.channel, mu, "mu estimate")
        lo, hi = self.valid_range
        if not lo <= x <= hi:
            raise ValueError(f"friction observer: estimate {mu!r} is outside {lo}..{hi}")
        return min(int(x / 0.15), 7)

    def classify_many(self, mu: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``classify`` over an array of estimates, and which are valid."""
        lo, hi = self.valid_range
        ok = np.isfinite(mu) & (mu >= lo) & (mu <= hi)
        return np.minimum((np.where(ok, mu, 0.0) / 0.15).astype(np.int64), 7), ok

    def evidence(self, mu: float) -> Evidence:
        return Evidence(self.channel, state=self.classify(mu))

    def sample(self, mu_class: int, rng: np.random.Generator, table: np.ndarray | None = None) -> float:
        """An estimate drawn through Table 5 from the true class, uniform within the drawn class."""
        table = dbn.paper_network().cpts["S_FO"].table if table is None else table
        cls = _draw(rng, table[mu_class])
        return float(rng.uniform(MU_EDGES[cls], MU_EDGES[cls + 1]))


@dataclass(frozen=True)
class Speed:
    """The vehicle speed, in m/s (the odometer integrates it).

    Readings outside ``valid_range`` are taken as faults; the default upper
    end, 100 m/s (360 km/h), is above any road car's top speed.
    """

    valid_range: tuple[float, float] = (0.0, 100.0)
    channel: str = "speed"

    def __post_init__(self):
        lo, hi = self.valid_range
        if not (lo == 0.0 and 0.0 < hi < math.inf):
            raise ValueError(f"speed: valid_range {self.valid_range} must be (0, a finite maximum in m/s)")

    def value(self, speed: float) -> float:
        x = _finite(self.channel, speed, "speed")
        lo, hi = self.valid_range
        if not lo <= x <= hi:
            raise ValueError(f"speed: {speed!r} m/s is outside the valid range {lo:g}..{hi:g} m/s")
        return x

    def values(self, speeds: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """An array of speeds, and which are valid."""
        lo, hi = self.valid_range
        return speeds, np.isfinite(speeds) & (speeds >= lo) & (speeds <= hi)

"""Fitting a dynamic network's observation tables to recorded events: expected counts, then MAP.

The E-step is the smoother's (:meth:`~dbn.dynamic.ForwardFilter.smooth`):
for every accepted reading with a state index, the posterior of its table's
row (the configuration of its node's parents) given every event of the
batch, times the reading's tempering power (the weight the filter gave it;
a tempered likelihood is a weighted one, so its maximiser weights the
counts alike). Readings with a likelihood vector instead of a state index
carry no counts. The M-step (:func:`map_table`) is the maximum a posteriori
table under a Dirichlet prior centred on a prior table, so that rows the
data hardly touch stay near it and no entry becomes zero, with the
channel's outlier floor under it: the readings' likelihood is
``(1 - outlier) * table + outlier / k``, maximised as it is, so that an
entry the start holds at zero (Table 6's structural zeros) still becomes
what the data say.

The transitions' rates (and any other positive scalar of the model) are
fitted by conditional maximisation of the exact log-likelihood instead
(:func:`log_likelihood`, :func:`maximise_log`): their expected sufficient
statistics would be the smoothed pairwise posteriors of each factored
transition, which the smoother does not form. Each such step only ever
raises the log-posterior, so EM with it (ECME) keeps EM's monotonicity.

Evidence on a persistent node with an identity table (for instance a
reference's labels, through channels that observe R or W directly) turns
the same E-step into supervised fitting: the hidden nodes that the labels
do not cover are still summed over.
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from . import _filter_kernels as K
from .dynamic import DynamicNetwork, ForwardFilter


#: The channels of :func:`with_labels` are named LABEL + the node's name.
LABEL = "label_"


@dataclass
class Counts:
    """Expected counts per channel (its table's rows x its node's states), and what they came from."""

    tables: dict[str, np.ndarray] = field(default_factory=dict)
    log_likelihood: float = 0.0
    readings: int = 0

    def __iadd__(self, other: "Counts") -> "Counts":
        for name, table in other.tables.items():
            self.tables[name] = self.tables[name] + table if name in self.tables else table.copy()
        self.log_likelihood += other.log_likelihood
        self.readings += other.readings
        return self


def expected_counts(model: DynamicNetwork, times: Sequence[float] | np.ndarray,
                    odometer: Sequence[float] | np.ndarray, channels: Sequence[int] | np.ndarray,
                    values: Sequence[int] | np.ndarray, soft: np.ndarray | None = None,
                    soft_rows: Sequence[int] | np.ndarray | None = None, lag: float | None = None) -> Counts:
    """The E-step over one batch of events (``ForwardFilter.run``'s arguments), from the model's prior.

    ``log_likelihood`` is the sum of the filter's log-evidence over the batch (with tempering, the
    log of the tempered likelihood that the filter maximises)."""
    f = ForwardFilter(model)
    start = f.state.copy()
    out, logev, status, rowpost = f.smooth(times, odometer, channels, values, soft, soft_rows, lag=lag,
                                           rows=True)
    times = np.asarray(times, dtype=np.float64)
    odometer = np.asarray(odometer, dtype=np.float64)
    channels = np.asarray(channels, dtype=np.int64)
    values = np.asarray(values, dtype=np.int64)
    accepted = status == K.OK
    counts = Counts(log_likelihood=float(logev[accepted].sum()))
    compiled = model.compiled
    for name, c in compiled.channel_index.items():
        if name.startswith(LABEL):
            continue  # a label is evidence, not a sensor to fit
        ch = model.channels[name]
        table, _ = model._obs_table(ch)
        mine = accepted & (channels == c)
        power = _powers(ch, times[mine], odometer[mine], start[K.S_CH + c],
                        start[K.S_CH + len(compiled.channel_index) + c])
        hard = values[mine] >= 0
        obs = values[mine][hard]
        weight = power[hard]
        via = model._via(ch)
        if via is None:
            post = rowpost[mine][hard, :table.shape[0]]
        else:  # the node hangs on a transient: its marginal in the reading's slice
            post = out[mine][hard][:, compiled.out_slices[via]]
        n = np.zeros_like(table)
        np.add.at(n.T, obs, post * weight[:, None])
        counts.tables[name] = n
        counts.readings += int(hard.sum())
    return counts


def log_likelihood(model: DynamicNetwork, times, odometer, channels, values, soft=None, soft_rows=None) -> float:
    """The filter's log-evidence of one batch from the model's prior: :func:`expected_counts`'
    ``log_likelihood`` without the smoother (``ForwardFilter.run``, a third of its cost)."""
    _, logev, status = ForwardFilter(model).run(times, odometer, channels, values, soft, soft_rows,
                                                want=np.zeros(len(times), np.bool_))
    return float(logev[status == K.OK].sum())


def maximise_log(f, x: float, fx: float, step: float, lo: float, hi: float) -> tuple[float, float, float]:
    """One step of the search for the maximum of ``f`` over ``u = log x`` within [lo, hi]: ``f`` at
    ``u - step`` and ``u + step``, then at the vertex of the parabola through the three points (or,
    where they are not concave, two steps toward the better side). ``fx`` is ``f(x)``. Returns the best
    point seen, its value (never below ``fx``) and the next step: the distance moved, at least a
    quarter and at most twice this step."""
    if not (0 < lo <= hi and x > 0 and step > 0):
        raise ValueError(f"need 0 < lo <= hi, x > 0 and step > 0, got lo={lo!r} x={x!r} hi={hi!r} step={step!r}")
    u, ulo, uhi = math.log(x), math.log(lo), math.log(hi)  # x may lie a rounding outside [lo, hi]
    seen = {0.0: fx}

    def at(d: float) -> float:
        d = min(max(u + d, ulo), uhi) - u
        d = 0.0 if abs(d) < 1e-12 else d
        if d not in seen:
            seen[d] = f(math.exp(u + d))
        return seen[d]

    fp, fm = at(step), at(-step)
    curvature = fp - 2.0 * fx + fm
    if curvature < 0:
        d = min(max(step * (fm - fp) / (2.0 * curvature), -3.0 * step), 3.0 * step)
    else:
        d = 2.0 * step * (1.0 if fp >= fm else -1.0)
    if abs(d) > 0.05 * step:
        at(d)
    best = max(seen, key=lambda k: (seen[k], -abs(k)))  # ties stay put
    return x if best == 0.0 else math.exp(u + best), seen[best], min(max(abs(best), step / 4.0), 2.0 * step)


def _powers(ch, t: np.ndarray, s: np.ndarray, t0: float, s0: float) -> np.ndarray:
    """The tempering power of each of a channel's accepted readings (``Channel.power`` after the previous
    reading of the channel; 1 for the first, where the filter's state holds no previous one: NaN)."""
    prev_t = np.concatenate([[t0], t[:-1]])
    prev_s = np.concatenate([[s0], s[:-1]])
    return np.where(np.isnan(prev_t), 1.0, ch.power(t - prev_t, s - prev_s))


def map_table(counts: np.ndarray, prior: np.ndarray, strength: float, outlier: float = 0.0) -> np.ndarray:
    """The maximum a posteriori table under a Dirichlet prior of ``strength`` pseudo-readings per row
    centred on ``prior``, for readings whose likelihood is the table with an outlier floor: each row
    maximises ``sum(n * log((1 - outlier) * T + outlier / k)) + strength * sum(prior * log(T))`` over the
    simplex (k: the row's length). Without a floor that is ``(n + strength * prior) / (N + strength)``;
    with one, the Lagrange condition gives each entry as the root of a quadratic in the multiplier, which
    bisection sets so that the row sums to 1."""
    counts = np.asarray(counts, dtype=np.float64)
    prior = np.asarray(prior, dtype=np.float64)
    if counts.shape != prior.shape:
        raise ValueError(f"counts {counts.shape} and prior {prior.shape} must have one shape")
    if not (np.all(np.isfinite(counts)) and np.all(counts >= 0)):
        raise ValueError("counts must be finite and >= 0 (readings per entry)")
    if not (np.all(np.isfinite(prior)) and np.all(prior >= 0) and np.all(prior.sum(axis=-1) > 0)):
        raise ValueError("the prior's entries must be finite and >= 0, each row with some weight")
    if not (strength > 0 and math.isfinite(strength)):
        raise ValueError(f"the prior's strength must be > 0 pseudo-readings per row, got {strength!r}")
    if not 0.0 <= outlier < 1.0:
        raise ValueError(f"the outlier probability must lie in [0, 1), got {outlier!r}")
    post = counts + strength * prior
    if outlier == 0.0:
        return post / post.sum(axis=-1, keepdims=True)
    a, b, sc = 1.0 - outlier, outlier / counts.shape[-1], strength * prior

    def entries(lam):  # n a / (a T + b) + s c / T = lam, solved for T >= 0 (either root form, no cancellation)
        q = lam * b - (counts + sc) * a
        disc = np.sqrt(q * q + 4.0 * lam * a * sc * b)
        return np.where(q > 0, 2.0 * sc * b / np.where(q > 0, q + disc, 1.0), (disc - q) / (2.0 * lam * a))

    # the multiplier is the row's total weight at the optimum: between strength and N + strength
    lo = np.full(counts.shape[:-1] + (1,), float(strength))
    hi = counts.sum(axis=-1, keepdims=True) + strength
    for _ in range(100):
        mid = 0.5 * (lo + hi)
        above = entries(mid).sum(axis=-1, keepdims=True) > 1.0
        lo, hi = np.where(above, mid, lo), np.where(above, hi, mid)
    table = entries(0.5 * (lo + hi))
    return table / table.sum(axis=-1, keepdims=True)


def with_labels(model: DynamicNetwork, nodes: Sequence[str]) -> DynamicNetwork:
    """The model with a channel ``label_NODE`` (:data:`LABEL`) for each persistent node in ``nodes``: a reference's
    label of that node, exact (no outlier floor, no tempering), as a state index."""
    from .dynamic import Channel

    for node in nodes:
        if node not in model.transitions:
            raise ValueError(f"labels need a persistent node; {node!r} is not one of {list(model.persistent)}")
    extra = [Channel(LABEL + node, node) for node in nodes]
    return DynamicNetwork(model.slice, model.transitions, [*model.channels.values(), *extra])

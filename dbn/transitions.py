"""Transitions of a persistent variable between two slices.

Each persistent variable has its own previous value as a parent, plus parents
in the current slice. Its kernel over an elapsed time ``dt >= 0`` (seconds)
and distance ``ds >= 0`` (metres) takes one of three forms:

* :class:`CTMC` -- a continuous-time Markov chain with generator ``Q`` on one
  clock, time or distance: ``K = expm(Q * dt)`` (or ``ds``). No parents.
* :class:`Relaxation` -- ``K = e^(-h) I + (1 - e^(-h)) C(parents)`` with the
  hazard ``h = dt / tau + ds / length``: the variable keeps its value, or, at
  rate ``h``, is redrawn from the conditional ``C`` given its current-slice
  parents. ``C`` is the slice CPT, so the chain returns to the paper's table.
  A redraw may land on any state: right for a road that changes at a stroke.
* :class:`BirthDeath` -- a chain on ordered states that steps to a
  neighbouring state only, with rates that make the slice CPT's row ``C``
  (given the current-slice parents) its stationary law: right for a
  quantity that changes continuously, such as a temperature class.

All are exact for any ``dt, ds >= 0``; ``K(0, 0)`` is the identity.

A transition on a time clock may *tick* (``tick`` seconds, 0 for a continuous
clock): its time then advances in whole ticks, at the multiples of ``tick``
since time 0, so that a step from ``t0`` to ``t1`` moves it over
``ticked(tick, t0, t1)`` seconds (:func:`ticked`); between two ticks it does
not move. That is for variables that change over minutes: they need no work at
the events between their ticks, and the ticked clock never lags the true one
by a whole tick.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: Largest |row sum| of a generator accepted, relative to its largest rate.
GENERATOR_TOL = 1e-9


def ticked(tick: float, t0: float, t1: float) -> float:
    """The time a clock of ``tick`` seconds advances from ``t0`` to ``t1``: ``t1 - t0`` for a continuous
    clock (``tick = 0``), else ``tick`` times the multiples of ``tick`` passed (the compiled kernels'
    own expression, in the same floating-point operations)."""
    if tick > 0.0:
        with np.errstate(over="ignore", invalid="ignore"):
            v = float(tick * (np.floor(np.float64(t1) / tick) - np.floor(np.float64(t0) / tick)))
        if v < math.inf:  # else a time over the tick overflowed: the step dwarfs any tick
            return v
    return t1 - t0


def _check_tick(tick, clock: str = "time") -> None:
    if not (isinstance(tick, (int, float)) and 0.0 <= tick < math.inf):
        raise ValueError(f"a transition's tick must be a number of seconds >= 0 (0: a continuous clock), "
                         f"got {tick!r}")
    if tick > 0 and clock != "time":
        raise ValueError("only a transition on the time clock can tick; this one runs on distance")


@dataclass(frozen=True, eq=False)
class CTMC:
    """A continuous-time Markov chain: rates per second (``clock='time'``) or per metre."""

    generator: np.ndarray
    clock: str = "time"
    source: str = ""
    tick: float = 0.0

    def __post_init__(self):
        try:
            q = np.array(self.generator, dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError(f"a generator must be a square matrix of rates, got {self.generator!r:.60}") from None
        if q.ndim != 2 or q.shape[0] != q.shape[1]:
            raise ValueError(f"a generator must be a square matrix, got shape {q.shape}")
        if not np.all(np.isfinite(q)):
            raise ValueError("a generator's rates must be finite")
        off = q - np.diag(np.diag(q))
        if np.any(off < 0):
            i, j = np.argwhere(off < 0)[0]
            raise ValueError(f"a generator's off-diagonal rates must be >= 0; entry [{i}, {j}] is {q[i, j]}")
        sums = q.sum(axis=1)
        if np.any(np.abs(sums) > GENERATOR_TOL * max(1.0, np.abs(q).max())):
            i = int(np.argmax(np.abs(sums)))
            raise ValueError(f"each row of a generator must sum to 0; row {i} sums to {sums[i]!r}")
        if self.clock not in ("time", "distance"):
            raise ValueError(f"a CTMC's clock is 'time' or 'distance', not {self.clock!r}")
        _check_tick(self.tick, self.clock)
        q.setflags(write=False)
        object.__setattr__(self, "generator", q)
        object.__setattr__(self, "_relaxation", _relaxation_form(q))

    @property
    def card(self) -> int:
        return self.generator.shape[0]

    def matrix(self, dt: float, ds: float) -> np.ndarray:
        """The kernel K[x_old, x_new] by scipy's expm (the reference)."""
        import scipy.linalg  # only for the dense views: the compiled filter has its own

        return scipy.linalg.expm(self.generator * (dt if self.clock == "time" else ds))

    def stationary(self) -> np.ndarray:
        """The stationary distribution (the left null vector of Q)."""
        k = self.card
        a = np.vstack([self.generator.T, np.ones(k)])
        b = np.zeros(k + 1)
        b[-1] = 1.0
        return np.linalg.lstsq(a, b, rcond=None)[0]

    @staticmethod
    def uniform_jumps(k: int, mean_dwell: float, clock: str = "time", source: str = "",
                      tick: float = 0.0) -> "CTMC":
        """Leave the current state at rate 1/mean_dwell, to any other state alike (stationary uniform)."""
        rate = 1.0 / mean_dwell
        q = np.full((k, k), rate / (k - 1))
        np.fill_diagonal(q, -rate)
        return CTMC(q, clock, source, tick)

    @staticmethod
    def birth_death(k: int, mean_dwell: float, clock: str = "time", source: str = "",
                    tick: float = 0.0) -> "CTMC":
        """Step to a neighbouring state only, each at the same rate (stationary uniform)."""
        rate = 1.0 / mean_dwell
        q = np.zeros((k, k))
        for i in range(k - 1):
            q[i, i + 1] = q[i + 1, i] = rate
        np.fill_diagonal(q, -q.sum(axis=1))
        return CTMC(q, clock, source, tick)

    @staticmethod
    def two_state(mean_dwell: tuple[float, float], clock: str = "time", source: str = "",
                  tick: float = 0.0) -> "CTMC":
        """Two states with the given mean dwell times."""
        a, b = 1.0 / mean_dwell[0], 1.0 / mean_dwell[1]
        return CTMC(np.array([[-a, a], [b, -b]]), clock, source, tick)


def _relaxation_form(q: np.ndarray):
    """(rate, pi) when Q = rate * (1 pi^T - I), so that expm(Q t) = e^(-rate t) I + (1 - e^(-rate t)) 1 pi^T."""
    k = q.shape[0]
    rate = -np.trace(q) / (k - 1)
    if not rate > 0:
        return None
    pi = q[(np.arange(k) + 1) % k, np.arange(k)] / rate  # off-diagonal entries of each column
    if abs(pi.sum() - 1.0) > 1e-12 or np.any(pi < 0):
        return None
    if np.max(np.abs(rate * (np.outer(np.ones(k), pi) - np.eye(k)) - q)) > 1e-14 * rate * k:
        return None
    return float(rate), pi


@dataclass(frozen=True, eq=False)
class Relaxation:
    """Relax toward the slice CPT: hazard ``h = dt / tau + ds / length``.

    ``tau`` (seconds) and ``length`` (metres) may be ``inf`` to switch that
    clock off; ``tau = 0`` makes the variable redrawn at every slice. With
    ``tick``, ``dt`` is the ticked time (the distance clock never ticks).
    """

    tau: float = math.inf
    length: float = math.inf
    source: str = ""
    tick: float = 0.0

    def __post_init__(self):
        for name in ("tau", "length"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and v >= 0 and not math.isnan(v)):
                raise ValueError(f"a relaxation's {name} must be a number >= 0 (inf to switch it off), got {v!r}")
        _check_tick(self.tick)

    def hazard(self, dt: float, ds: float) -> float:
        h = 0.0
        if dt > 0:
            h += math.inf if self.tau == 0 else dt / self.tau
        if ds > 0:
            h += math.inf if self.length == 0 else ds / self.length
        return h

    def matrix(self, dt: float, ds: float, target_row: np.ndarray) -> np.ndarray:
        """K[x_old, x_new] for one configuration of the parents, whose C row is ``target_row``."""
        h = self.hazard(dt, ds)
        k = target_row.shape[0]
        return math.exp(-h) * np.eye(k) - math.expm1(-h) * np.broadcast_to(target_row, (k, k))


@dataclass(frozen=True, eq=False)
class BirthDeath:
    """Step between neighbouring states only, toward the slice CPT's row ``pi``.

    Metropolis rates on one clock: ``q[i, i +- 1] = min(1, pi[i +- 1] / pi[i]) / tau``
    (per second, or per metre with ``clock='distance'``). A step toward a
    state at least as likely as the current one comes after ``tau`` on
    average, a step toward a less likely one proportionally later. The chain
    is reversible with stationary law ``pi``, so without evidence the
    variable returns to the slice CPT; crossing ``m`` states takes at least
    ``m`` steps, so its probability within ``t << tau`` is of order
    ``(t / tau)^m / m!``. Every row of the CPT must give a contiguous run of
    states a positive probability (a state the chain cannot cross would cut
    the chain in two).
    """

    tau: float
    clock: str = "time"
    source: str = ""
    tick: float = 0.0

    def __post_init__(self):
        if not (isinstance(self.tau, (int, float)) and 0 < self.tau < math.inf):
            raise ValueError(f"a birth-death chain's tau must be a finite number > 0, got {self.tau!r}")
        if self.clock not in ("time", "distance"):
            raise ValueError(f"a birth-death chain's clock is 'time' or 'distance', not {self.clock!r}")
        _check_tick(self.tick, self.clock)

    def generator(self, target_row: np.ndarray) -> np.ndarray:
        """Q for one configuration of the parents, whose CPT row is ``target_row``."""
        pi = np.asarray(target_row, dtype=np.float64)
        k = pi.shape[0]
        support = np.flatnonzero(pi > 0)
        if support.size == 0 or support[-1] - support[0] + 1 != support.size:
            raise ValueError(f"a birth-death chain needs the states of positive probability to be contiguous; "
                             f"the row {pi.tolist()} has a zero between two positive entries")
        q = np.zeros((k, k))
        for i in range(k):
            for j in (i - 1, i + 1):
                if 0 <= j < k and pi[j] > 0:
                    q[i, j] = 1.0 if pi[i] == 0 else min(1.0, pi[j] / pi[i])
        np.fill_diagonal(q, -q.sum(axis=1))
        q = q / self.tau
        if not np.all(np.isfinite(q)):  # a tau so small that the rates overflow
            raise ValueError(f"a birth-death chain's tau {self.tau!r} makes its rates overflow; give a tau of "
                             "seconds or metres, not far below them")
        return q

    def matrix(self, dt: float, ds: float, target_row: np.ndarray) -> np.ndarray:
        """K[x_old, x_new] for one configuration of the parents by scipy's expm (the reference)."""
        import scipy.linalg  # only for the dense views: the compiled filter has its own

        return scipy.linalg.expm(self.generator(target_row) * (dt if self.clock == "time" else ds))

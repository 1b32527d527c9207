"""Two-slice dynamic Bayesian networks and their exact forward filter.

A :class:`DynamicNetwork` is a slice (a :class:`~dbn.network.BayesNet`) plus
a transition for every *persistent* variable (:mod:`dbn.transitions`) and a
list of evidence :class:`Channel` objects. Its nodes fall into three kinds:

* persistent variables: the axes of the filter's state, in the slice's
  topological order. Their slice parents must be persistent too;
* transient variables: interior nodes without a transition (the paper's
  mu_max). They are redrawn from their CPT at every slice, have only evidence
  nodes as children, and are summed out of the state exactly; the filter
  keeps, per transient, the product of the likelihoods it received in the
  current slice, so that several readings at one instant combine as one node;
* evidence nodes: the leaves, observed through channels. A channel may also
  observe a persistent node directly (soft evidence on it, e.g. the air
  temperature class).

Slices sit at event times; events at the same time and odometer reading share
a slice. The state layout is C order over the persistent variables: flat
index ``n`` holds state ``np.unravel_index(n, model.shape)``.
"""
from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from numbers import Real
from typing import NamedTuple

import numpy as np

from . import _filter_kernels as K
from . import _smoother_kernels as S
from .inference import expand
from .network import BayesNet
from .transitions import CTMC, BirthDeath, Relaxation, ticked

class _KeptTail(NamedTuple):
    """``ForwardFilter._tail``'s kept message of readings ahead, while they stay the same."""

    channel: str
    owner: object         # the key's owner: the readings are its entries first..end-1
    first: int
    end: int
    store: np.ndarray     # the message at each reading's slice, from ``first`` on
    past: bool            # every reading's time had passed when it was computed
    t: float              # the filter's time and odometer it was last computed at
    s: float
    given: tuple          # the readings' arrays as last given, and as converted then
    readings: tuple
    liks: tuple           # (likelihoods, their slices): ``ahead_tail``'s kept likelihoods


#: The shortest smoothing lag [s]: far below any sensor's period, and far above what would make the
#: number of windows over a drive overflow.
MIN_LAG = 1e-6


@dataclass(frozen=True)
class Channel:
    """A stream of evidence on one node of the slice.

    ``outlier``: the probability that a reading is an outlier, uninformative
    about the road (it keeps every likelihood positive). ``decorrelation``
    (seconds) and ``decorrelation_length`` (metres): a reading ``dt`` seconds
    and ``ds`` metres after the previous one of this channel counts with the
    power ``1 - exp(-dt / decorrelation - ds / decorrelation_length)``; 0
    switches that clock off, and both 0 switch tempering off.
    """

    name: str
    node: str
    outlier: float = 0.0
    decorrelation: float = 0.0
    decorrelation_length: float = 0.0

    def __post_init__(self):
        if not (self.outlier == 0.0 or 1e-9 <= self.outlier < 1.0):
            raise ValueError(f"channel {self.name}: outlier probability must be 0 or in [1e-9, 1), "
                             f"got {self.outlier!r}")
        if not (self.decorrelation >= 0.0 and math.isfinite(self.decorrelation)):
            raise ValueError(f"channel {self.name}: decorrelation time must be >= 0 seconds, "
                             f"got {self.decorrelation!r}")
        if not (self.decorrelation_length >= 0.0 and math.isfinite(self.decorrelation_length)):
            raise ValueError(f"channel {self.name}: decorrelation length must be >= 0 metres, "
                             f"got {self.decorrelation_length!r}")

    def power(self, dt, ds):
        """The power of a reading ``dt`` seconds and ``ds`` metres after the channel's previous one
        (floats, or arrays of them alike)."""
        if self.decorrelation == self.decorrelation_length == 0.0:
            return np.ones(np.shape(dt)) if np.ndim(dt) else 1.0
        h = (np.divide(dt, self.decorrelation) if self.decorrelation > 0 else 0.0) \
            + (np.divide(ds, self.decorrelation_length) if self.decorrelation_length > 0 else 0.0)
        power = -np.expm1(-h)
        return power if np.ndim(power) else float(power)


class DynamicNetwork:
    """A two-slice network: a slice, transitions of its persistent variables, channels."""

    def __init__(self, slice_net: BayesNet, transitions: Mapping[str, CTMC | Relaxation | BirthDeath],
                 channels: Sequence[Channel]):
        self.slice = slice_net
        self.transitions = dict(transitions)
        self.channels = {c.name: c for c in channels}
        if len(self.channels) != len(channels):
            raise ValueError("two channels share a name")
        names = list(slice_net.variables)
        for v in self.transitions:
            slice_net.variable(v)
        self.persistent = tuple(n for n in names if n in self.transitions)
        self.transient = tuple(n for n in names if n not in self.transitions and slice_net.children(n))
        for n in names:
            if n in self.transitions:
                bad = [p for p in slice_net.parents(n) if p not in self.transitions]
                if bad:
                    raise ValueError(f"persistent variable {n} has parents {bad} without a transition")
                tr = self.transitions[n]
                if isinstance(tr, CTMC):
                    if slice_net.parents(n):
                        raise ValueError(f"{n} has slice parents, so its transition must be a Relaxation or a "
                                         "BirthDeath, not a CTMC")
                    if tr.card != slice_net.variables[n].card:
                        raise ValueError(f"the generator of {n} is {tr.card}x{tr.card}, but {n} has "
                                         f"{slice_net.variables[n].card} states")
                elif isinstance(tr, BirthDeath):
                    table = slice_net.cpts[n].table
                    for cfg in np.ndindex(table.shape[:-1]):
                        try:
                            tr.generator(table[cfg])
                        except ValueError as err:
                            raise ValueError(f"{n}: {err}") from None
                elif not isinstance(tr, Relaxation):
                    raise ValueError(f"the transition of {n} must be a CTMC, a Relaxation or a BirthDeath, "
                                     f"not {type(tr).__name__}")
            elif n in self.transient:
                if any(slice_net.children(c) for c in slice_net.children(n)):
                    raise ValueError(f"{n} has no transition, so its children must be evidence nodes")
                if any(p not in self.transitions for p in slice_net.parents(n)):
                    raise ValueError(f"transient variable {n} must have only persistent parents")
            else:  # a leaf
                kinds = [p in self.transitions for p in slice_net.parents(n)]
                if not all(kinds) and len(kinds) != 1:
                    raise ValueError(f"evidence node {n} must hang on persistent variables or on one transient")
        for c in channels:
            slice_net.variable(c.node)
            if c.node in self.transient:
                raise ValueError(f"channel {c.name}: {c.node} is transient; observe one of its children")
        # Transitions apply in topological order; the state's axes are laid
        # out so that the costly transitions act on axes with long contiguous
        # runs (see _layout_rank).
        self.order = self.persistent
        self.persistent = tuple(sorted(self.order, key=self._layout_rank))
        self.shape = tuple(slice_net.variables[v].card for v in self.persistent)
        self.size = math.prod(self.shape)
        self.axis = {v: i for i, v in enumerate(self.persistent)}
        self._compiled = None
        self._ahead: dict = {}  # channel -> Ahead, made when first asked for

    def _layout_rank(self, var: str):
        """Outer axes first, so that the passes that run most often run over long contiguous
        stretches: the variables that move at every event before the ticked ones (which do work at
        a tick only); among each, a transient's parents first (their joint is then the sums of
        contiguous parts of the state), then general chains (those without parents first, so that
        a birth-death chain's parents are outer to it), relaxations with parents (most parent
        configurations first), the cheap ones without parents."""
        tr = self.transitions[var]
        card = self.slice.variables[var].card
        n_cfg = math.prod(p.card for p in self.slice.cpts[var].parents)
        feeds = any(var in (p.name for p in self.slice.cpts[t].parents) for t in self.transient)
        if isinstance(tr, CTMC) and tr._relaxation is None:
            kind = (0, 0, -card)
        elif isinstance(tr, BirthDeath):
            kind = (0, n_cfg, -card)
        else:
            kind = (1, -n_cfg, -card) if n_cfg > 1 else (2, -card)
        return (tr.tick > 0, not feeds, kind)

    def __getstate__(self):
        """Pickled without its compiled arrays, which the unpickling process builds for its own kernels."""
        return {**self.__dict__, "_compiled": None, "_ahead": {}}

    # -- structure --------------------------------------------------------
    def __repr__(self):
        return (f"DynamicNetwork(state {'x'.join(map(str, self.shape))} = {self.size}: "
                f"{', '.join(self.persistent)}; transient {', '.join(self.transient) or '-'}; "
                f"channels {', '.join(self.channels)})")

    @property
    def variables(self) -> tuple[str, ...]:
        """Every variable whose marginal the filter reports: state axes, then transients."""
        return self.persistent + self.transient

    def channel(self, name: str) -> Channel:
        try:
            return self.channels[name]
        except KeyError:
            raise ValueError(f"unknown channel {name!r}; the model's channels are {list(self.channels)}") from None

    def _via(self, channel: Channel) -> str | None:
        """The transient variable a channel's node hangs on, if any."""
        parents = self.slice.parents(channel.node) if channel.node not in self.transitions else ()
        return parents[0] if len(parents) == 1 and parents[0] in self.transient else None

    def _obs_table(self, channel: Channel) -> tuple[np.ndarray, tuple[str, ...]]:
        """P(reading | rows) and the variables that index the rows."""
        node = channel.node
        var = self.slice.variables[node]
        if node in self.transitions:
            return np.eye(var.card), (node,)
        cpt = self.slice.cpts[node]
        return cpt.table.reshape(-1, var.card), tuple(p.name for p in cpt.parents)

    def observation_vector(self, channel: str, value: str | int | None = None,
                           scores: Sequence[float] | np.ndarray | None = None) -> tuple[int, np.ndarray | None]:
        """A reading as (state index, None) or (-1, likelihood vector over the node's states)."""
        ch = self.channel(channel)
        var = self.slice.variables[ch.node]
        if scores is not None:
            try:
                vec = np.asarray(scores, dtype=np.float64)
            except (TypeError, ValueError):
                vec = None
            if vec is None or vec.shape != (var.card,) or not np.all(np.isfinite(vec)) or np.any(vec < 0) \
                    or not vec.max() > 0:
                raise ValueError(f"channel {channel}: a likelihood needs {var.card} finite non-negative "
                                 f"entries, not all zero; got {scores!r}")
            return -1, vec / vec.max()  # a likelihood's scale is free; at most 1, it cannot overflow
        return var.index(value), None

    # -- dense views (numpy, for checking) ----------------------------------
    def prior(self) -> np.ndarray:
        """The slice's joint over the state axes (flat, length N)."""
        joint = np.ones(self.shape)
        for v in self.persistent:
            cpt = self.slice.cpts[v]
            axes = [self.axis[p.name] for p in cpt.parents] + [self.axis[v]]
            joint = joint * expand(cpt.table, axes, len(self.shape))
        return joint.ravel()

    @property
    def ticked(self) -> tuple[str, ...]:
        """The persistent variables whose transitions tick (:mod:`dbn.transitions`)."""
        return tuple(v for v in self.order if self.transitions[v].tick > 0)

    def _elapsed(self, var: str, dt: float, at: tuple[float, float] | None) -> float:
        tick = self.transitions[var].tick
        if tick == 0.0 or dt == 0.0:
            return dt
        if at is None:
            raise ValueError(f"{var} ticks every {tick} s: give the step's times as at=(t0, t1)")
        return ticked(tick, *at)

    def transition_tensor(self, var: str, dt: float, ds: float, at: tuple[float, float] | None = None) -> np.ndarray:
        """K[parents..., x_old, x_new] of one persistent variable (scipy's expm for a CTMC) over ``dt``
        seconds and ``ds`` metres; a ticked variable's needs the step's times ``at = (t0, t1)``."""
        tr = self.transitions[var]
        dt = self._elapsed(var, dt, at)
        if isinstance(tr, CTMC):
            return tr.matrix(dt, ds)
        table = self.slice.cpts[var].table
        lead = table.shape[:-1]
        out = np.empty(lead + (table.shape[-1],) * 2)
        for cfg in np.ndindex(lead):
            out[cfg] = tr.matrix(dt, ds, table[cfg])
        return out

    def dense_transition(self, dt: float, ds: float = 0.0, at: tuple[float, float] | None = None) -> np.ndarray:
        """The N x N transition, ``p_new = p_old @ K``, from each variable's kernel in turn (``at``: the
        step's times, which a model with ticked variables needs)."""
        letters = [chr(ord("a") + i) for i in range(len(self.shape))]
        m = np.eye(self.size).reshape((self.size,) + self.shape)
        for v in self.order:
            a = self.axis[v]
            parents = [p.name for p in self.slice.cpts[v].parents]
            new = "Z"
            src = "Y" + "".join(letters)
            ker = "".join(letters[self.axis[p]] for p in parents) + letters[a] + new
            dst = "Y" + "".join(new if i == a else l for i, l in enumerate(letters))
            m = np.einsum(f"{src},{ker}->{dst}", m, self.transition_tensor(v, dt, ds, at))
        return m.reshape(self.size, self.size)

    def dense_likelihood(self, channel: str, value: str | int | None = None,
                         scores: Sequence[float] | np.ndarray | None = None, power: float = 1.0) -> np.ndarray:
        """One reading's likelihood over the state (N), with the outlier floor, in a fresh slice."""
        ch = self.channel(channel)
        obs, vec = self.observation_vector(channel, value, scores)
        table, rows = self._obs_table(ch)
        k = table.shape[1]
        lam = np.eye(k)[obs] if obs >= 0 else vec
        lik = (1.0 - ch.outlier) * (table @ lam) + ch.outlier * lam.mean()
        lik = lik ** power
        via = self._via(ch)
        if via is not None:
            cpt = self.slice.cpts[via]
            lik = cpt.table.reshape(-1, cpt.variable.card) @ lik
            rows = tuple(p.name for p in cpt.parents)
        shape = [self.shape[self.axis[r]] for r in rows]
        return np.broadcast_to(expand(lik.reshape(shape), [self.axis[r] for r in rows], len(self.shape)),
                               self.shape).ravel().copy()

    def marginal(self, var: str, joint: np.ndarray) -> np.ndarray:
        """The marginal of ``var`` under a joint over the state (a transient as in a fresh slice)."""
        joint = np.asarray(joint).reshape(self.shape)
        if var in self.axis:
            a = self.axis[var]
            return joint.sum(axis=tuple(i for i in range(len(self.shape)) if i != a))
        if var in self.transient:
            cpt = self.slice.cpts[var]
            axes = [self.axis[p.name] for p in cpt.parents]
            pa = joint.sum(axis=tuple(i for i in range(len(self.shape)) if i not in axes))
            pa = np.transpose(pa, np.argsort(np.argsort(axes)))
            return np.tensordot(pa, cpt.table, axes=len(axes))
        raise ValueError(f"{var!r} is not a state or transient variable of the model; those are {list(self.variables)}")

    # -- sampling ---------------------------------------------------------------
    def sample(self, times: Sequence[float] | np.ndarray, odometer: Sequence[float] | np.ndarray,
               channels: Sequence[str | None], rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """Draw a state path and one reading per event from the model itself.

        ``channels`` holds a channel name per event (None to draw no reading).
        Returns (readings: state index per event, -1 where none; states: the
        true state axes per event, shape (events, axes), in ``persistent``
        order). Slices sit at the events, as in the filter.
        """
        net = self.slice
        n = len(times)
        state = np.empty(len(self.persistent), dtype=np.int64)
        flat = rng.choice(self.size, p=self.prior())
        state[:] = np.unravel_index(flat, self.shape)
        transient = {}
        readings = np.full(n, -1, dtype=np.int64)
        states = np.empty((n, len(self.persistent)), dtype=np.int64)
        last_t, last_s = times[0], odometer[0]

        def draw(probs):
            return int(np.searchsorted(np.cumsum(probs), rng.random() * probs.sum(), side="right"))

        for e in range(n):
            dt, ds = times[e] - last_t, odometer[e] - last_s
            if dt > 0 or ds > 0 or e == 0:
                if e > 0:
                    for v in self.order:
                        a = self.axis[v]
                        tr = self.transitions[v]
                        target = net.cpts[v].table[tuple(state[self.axis[p.name]] for p in net.cpts[v].parents)]
                        tdt = ticked(tr.tick, last_t, times[e])
                        if isinstance(tr, (CTMC, BirthDeath)):  # the chain's own jumps over the elapsed clock
                            q = tr.generator if isinstance(tr, CTMC) else tr.generator(target)
                            left = tdt if tr.clock == "time" else ds
                            x = state[a]
                            while -q[x, x] > 0:
                                left -= rng.exponential(-1.0 / q[x, x])
                                if left < 0:
                                    break
                                rates = np.where(np.arange(len(q)) == x, 0.0, q[x])
                                x = draw(rates)
                            state[a] = x
                        elif rng.random() >= math.exp(-tr.hazard(tdt, ds)):  # redrawn from the slice CPT
                            state[a] = min(draw(target), len(target) - 1)
                transient = {}
                last_t, last_s = times[e], odometer[e]
            states[e] = state
            name = channels[e]
            if name is None:
                continue
            ch = self.channel(name)
            table, rows = self._obs_table(ch)
            via = self._via(ch)
            if via is not None:
                if via not in transient:
                    cpt = net.cpts[via]
                    transient[via] = draw(cpt.table[tuple(state[self.axis[p.name]] for p in cpt.parents)])
                row = table[transient[via]]
            else:
                row = table[np.ravel_multi_index([state[self.axis[r]] for r in rows],
                                                 [self.shape[self.axis[r]] for r in rows])] if rows else table[0]
            if rng.random() < ch.outlier:
                readings[e] = int(rng.integers(table.shape[1]))
            else:
                readings[e] = min(draw(row), table.shape[1] - 1)
        return readings, states

    # -- the compiled form --------------------------------------------------
    @property
    def compiled(self) -> "Compiled":
        if self._compiled is None:
            self._compiled = Compiled(self)
        return self._compiled

    def filter(self) -> "ForwardFilter":
        """A new exact forward filter on this model, at its prior."""
        return ForwardFilter(self)

    def ahead(self, channel: str) -> "Ahead":
        """The part of the model that carries the readings of ``channel`` taken ahead of their slices
        (:class:`Ahead`), made once."""
        made = self._ahead
        if channel not in made:
            made[channel] = Ahead(self, channel)
        return made[channel]


class Ahead:
    """Readings of one channel taken before the slices they describe (a camera's frames of the road
    ahead), as a backward message on the smallest part of the model that carries it.

    A reading depends on the state only through its node's parents; their
    transitions depend on their own parents, and so on. That closure,
    ``variables``, is a Markov chain of its own (no variable outside it enters
    its transitions), so the probability of readings due at later slices,
    given the state now, is a function of these variables alone: computed
    exactly on ``model``, the sub-network of them and the channel's node, with
    the filter's own kernels transposed (``dbn._smoother_kernels.ahead_tail`` and ``ahead_head``).
    ``code[j]``: the sub-model's state index of the full state's entry ``j``, consecutive over each
    ``run`` entries.
    """

    def __init__(self, full: DynamicNetwork, channel: str):
        ch = full.channel(channel)
        if full._via(ch) is not None:
            raise ValueError(f"channel {channel}: readings ahead need a node on state variables, "
                             f"not on the transient {full._via(ch)}")
        need = list(full._obs_table(ch)[1])
        for v in need:  # grows while it is read: the closure under the transitions' parents
            need.extend(p.name for p in full.slice.cpts[v].parents if p.name not in need)
        cpts = [full.slice.cpts[v] for v in need]
        if ch.node not in need:
            cpts.append(full.slice.cpts[ch.node])
        self.variables = tuple(need)
        self.model = DynamicNetwork(BayesNet(cpts), {v: full.transitions[v] for v in need}, [ch])
        self.channel = ch
        grids = np.indices(full.shape).reshape(len(full.shape), full.size)
        self.code = np.ravel_multi_index(grids[[full.axis[v] for v in self.model.persistent]],
                                         self.model.shape).astype(np.int64)
        # the code runs over consecutive sub-model entries between the axes that are not the sub-model's
        self.run = int(np.gcd.reduce(np.append(np.flatnonzero(np.diff(self.code) != 1) + 1, full.size)))
        self.full_channel = full.compiled.channel_index[channel]
        self.card = self.model.slice.variables[ch.node].card  # the readings' states

    def likelihoods(self, m: int) -> tuple[np.ndarray, np.ndarray]:
        """Room to keep the tempered likelihoods of ``m`` readings, none kept yet (``ahead_tail``'s ``liks``,
        ``keys``)."""
        sub = self.model.compiled
        rows = int(sub.mi[sub.mi[K.I_CH] + 1])  # the channel's table rows
        return np.empty((m, rows)), np.full((m, 4), np.nan)

    def __repr__(self):
        return f"Ahead({self.channel.name}: {self.model!r})"


class Compiled:
    """The model as the flat arrays ``mi`` (int64) and ``mf`` (float64) of the kernels."""

    def __init__(self, model: DynamicNetwork):
        self.model = model
        ints: list = [0] * K.HEADER
        floats: list = []
        n = model.size
        shape = model.shape
        grids = np.indices(shape).reshape(len(shape), n) if shape else np.zeros((0, 1), np.int64)

        def put_i(arr) -> int:
            off = len(ints)
            ints.extend(int(x) for x in np.ravel(arr))
            return off

        def put_f(arr) -> int:
            off = len(floats)
            floats.extend(float(x) for x in np.ravel(arr))
            return off

        def codes(variables) -> np.ndarray:
            axes = [model.axis[v] for v in variables]
            if not axes:
                return np.zeros(n, np.int64)
            return np.ravel_multi_index(grids[axes], [shape[a] for a in axes])

        # output layout: every state axis, then every transient
        self.out_slices = {}
        off = 0
        for v in model.variables:
            k = model.slice.variables[v].card
            self.out_slices[v] = slice(off, off + k)
            off += k
        n_out = off

        kmax = max([model.slice.variables[v].card for v in model.persistent] + [1])
        kmat_rows = 4 * kmax  # scratch for the exponentials, then each chain's cached kernels
        ops = []
        for v in model.order:
            a = model.axis[v]
            k = shape[a]
            outer = math.prod(shape[:a])
            inner = math.prod(shape[a + 1:])
            tr = model.transitions[v]
            row = [0] * K.OP_W
            row[1:4] = [k, outer, inner]
            row[10] = put_f([tr.tick])
            if isinstance(tr, Relaxation):
                cpt = model.slice.cpts[v]
                table = cpt.table.reshape(-1, k)
                row[0] = K.OP_RELAX
                row[4] = table.shape[0]
                row[6] = put_f(table)
                rates = [math.inf if tr.tau == 0 else 1.0 / tr.tau,
                         math.inf if tr.length == 0 else 1.0 / tr.length]
                row[9] = put_f(rates)
                if table.shape[0] > 1:
                    # parent configuration at each (outer, inner) position, and
                    # the target C laid out like the state
                    cfg = codes([p.name for p in cpt.parents])
                    row[5] = put_i(cfg.reshape(outer, k, inner)[:, 0, :])
                    row[7] = put_f(table[cfg, grids[a]])
            elif isinstance(tr, CTMC) and tr._relaxation is not None:
                rate, pi = tr._relaxation
                row[0] = K.OP_RELAX
                row[4] = 1
                row[6] = put_f(pi)
                row[9] = put_f([rate, 0.0] if tr.clock == "time" else [0.0, rate])
            else:
                row[0] = K.OP_CHAIN
                if isinstance(tr, CTMC):
                    gens = [tr.generator]
                else:
                    cpt = model.slice.cpts[v]
                    gens = [tr.generator(r) for r in cpt.table.reshape(-1, k)]
                    if len(gens) > 1:
                        cfg = codes([p.name for p in cpt.parents]).reshape(outer, k, inner)[:, 0, :]
                        per_outer = bool(np.all(cfg == cfg[:, :1]))
                        row[5] = put_i(cfg[:, 0] if per_outer else cfg)
                        row[9] = int(per_outer)
                row[4] = len(gens)
                row[6] = kmat_rows
                kmat_rows += K.CHAIN_SLOTS * (1 + len(gens) * k)
                row[7] = put_f(gens)
                row[8] = 0 if tr.clock == "time" else 1
            ops.append(row)

        # marginals: the leading axes (long runs) are reduced outermost first down to the trailing
        # block (the axes of short runs), whose joint gives the trailing axes' marginals; the block
        # sums of one leading axis (the one that a transient's parents include with trailing axes)
        # serve that transient
        leading = [math.prod(shape[a + 1:]) >= K.BLOCK_MIN for a in range(len(shape))]
        n_lead = sum(leading)
        block = math.prod(shape[n_lead:])
        trailing_grid = np.indices(shape[n_lead:]).reshape(len(shape) - n_lead, block)
        lead_of = {v: [model.axis[p.name] for p in model.slice.cpts[v].parents if leading[model.axis[p.name]]]
                   for v in model.transient}
        prefix_of = {v: sorted(lp) == list(range(len(lp))) and len(lp) == len(model.slice.cpts[v].parents)
                     for v, lp in lead_of.items()}
        wanted = [lp[0] for v, lp in lead_of.items() if len(lp) == 1 and not prefix_of[v]]
        sum_axis = wanted[0] if wanted else -1
        work_off = block + (shape[sum_axis] if sum_axis >= 0 else 1) * block  # the trailing block's, the block sums

        transients = []
        state_off = K.S_CH + 2 * len(model.channels)
        for v in model.transient:
            cpt = model.slice.cpts[v]
            table = cpt.table.reshape(-1, cpt.variable.card)
            parents = [p.name for p in cpt.parents]
            pax = [model.axis[q] for q in parents]
            row = [cpt.variable.card, table.shape[0], put_i(codes(parents)), put_f(table), state_off,
                   self.out_slices[v].start, -2, 0]
            if prefix_of[v]:
                # the parents are the outermost axes: their joint is the sums of contiguous parts
                row[6] = -3
                row[7] = put_i(codes(parents)[::n // table.shape[0]])
            elif lead_of[v] in ([], [sum_axis]):
                lead = lead_of[v][0] if lead_of[v] else None
                k_lead = shape[lead] if lead is not None else 1
                cfg = np.zeros((k_lead, block), np.int64)
                for x in range(k_lead):
                    states = [x if a == lead else trailing_grid[a - n_lead] for a in pax]
                    cfg[x] = np.ravel_multi_index([np.broadcast_to(st, block) for st in states],
                                                  [shape[a] for a in pax])
                row[6] = lead if lead is not None else -1
                row[7] = put_i(cfg)
            transients.append(row)
            state_off += cpt.variable.card

        # the outermost axes reduced together in the marginals: a transient's parents when they are
        # the outermost axes (their joint is then the sums of the state's parts); a transient whose
        # block sums would come from one of them gets a pass of its own
        prefix = [len(model.slice.cpts[v].parents) for v, t in zip(model.transient, transients) if t[6] == -3]
        group = prefix[0] if prefix else 0
        if 0 <= sum_axis < group:
            for t in transients:
                if t[6] >= 0:
                    t[6] = -2
            sum_axis = -1

        chans = []
        self.channel_index = {}
        for i, ch in enumerate(model.channels.values()):
            self.channel_index[ch.name] = i
            table, rows = model._obs_table(ch)
            via = model._via(ch)
            row = [table.shape[1], table.shape[0], 0, put_f(table), -1, 0, 0, 0]
            with np.errstate(divide="ignore"):  # the logarithms of a hard reading's likelihoods, for tempering
                put_f(np.log((1.0 - ch.outlier) * table + ch.outlier / table.shape[1]))
            row[5] = put_f([ch.outlier, ch.decorrelation, ch.decorrelation_length])
            if via is None:
                row[2] = put_i(codes(rows))
                on = rows
            else:
                row[4] = model.transient.index(via)
                on = [p.name for p in model.slice.cpts[via].parents]
            last = max([model.axis[v] for v in on] + [-1])
            run = math.prod(shape[last + 1:])
            row[6] = run
            row[7] = put_i(codes(on)[::run])
            chans.append(row)

        axes = []
        for v in model.persistent:
            a = model.axis[v]
            axes.append([shape[a], math.prod(shape[:a]), math.prod(shape[a + 1:]), self.out_slices[v].start,
                         int(leading[a])])

        ints[K.I_N] = n
        ints[K.I_NOPS] = len(ops)
        ints[K.I_NCH] = len(chans)
        ints[K.I_NTR] = len(transients)
        ints[K.I_NAX] = len(axes)
        ints[K.I_OPS] = put_i(ops) if ops else len(ints)
        ints[K.I_CH] = put_i(chans) if chans else len(ints)
        ints[K.I_TR] = put_i(transients) if transients else len(ints)
        ints[K.I_AX] = put_i(axes) if axes else len(ints)
        ints[K.I_NOUT] = n_out
        ints[K.I_LCUR] = K.S_CH + 2 * len(model.channels)
        ints[K.I_BELIEF] = state_off
        ints[K.I_BLOCK] = block
        ints[K.I_BCFG] = work_off
        ints[K.I_SUMAX] = sum_axis
        ints[K.I_GROUP] = group
        n_cfg = max([t[1] for t in transients] + [0])
        # the marginals' scratch (two joints of n / 2 + 1), past the block sums and the transients'
        # configurations, and past a reading's likelihood and ratios
        free = max(work_off + n_cfg, max([r[1] for r in chans] + [0]) + n_cfg)
        ints[K.I_FREE] = free
        self.mi = np.array(ints, dtype=np.int64)
        self.mf = np.array(floats or [0.0], dtype=np.float64)
        self.n_out = n_out
        self.state_size = state_off + n
        self.belief = slice(state_off, state_off + n)
        widths = [r[1] * r[3] for r in ops] + [n] + [r[1] for r in chans]
        self.work_size = max(max(widths) + n_cfg, free + 2 * (n // 2 + 1) + n) + 8  # and the group's joint
        self.kmat_shape = (kmat_rows + 1, kmax)
        self.kmax_obs = max([r[0] for r in chans] + [1])
        self._initial = None

    def initial_state(self) -> np.ndarray:
        """A fresh filter's state (a copy of one made once: a fleet's thousands of drives each start one)."""
        if self._initial is None:
            state = np.zeros(self.state_size)
            state[K.S_CH:K.S_CH + 2 * len(self.model.channels)] = np.nan
            state[self.mi[K.I_LCUR]:self.belief.start] = 1.0
            state[self.belief] = self.model.prior()
            self._initial = state
        return self._initial.copy()

    def buffers(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return (np.zeros(self.work_size), np.zeros(self.kmat_shape), np.zeros(self.state_size))


STATUS_TEXT = {K.OK: "ok", K.REJECT_TIME: "time goes backwards",
               K.REJECT_DISTANCE: "odometer goes backwards",
               K.REJECT_ZERO: "evidence has probability zero",
               K.REJECT_OVERFLOW: "time or odometer is not finite"}


def _unfit(bad: int, card: int, more: str = "") -> ValueError:
    """The error for the readings ahead that ``ahead_problem`` found unfit (1 + the first one's index)."""
    return ValueError(f"ahead: reading {bad - 1} is not fit: odometers and times finite and in order, a state "
                      f"below {card} or -1 with a soft row in range{more}")


def _scaled(soft: np.ndarray, used: np.ndarray) -> np.ndarray:
    """``soft`` with its rows ``used`` checked and scaled to at most 1, as ``step`` scales a likelihood."""
    used = np.unique(used)
    if not used.size:
        return soft
    if not (np.all(np.isfinite(soft[used])) and np.all(soft[used] >= 0) and np.all(soft[used].max(axis=1) > 0)):
        raise ValueError("a soft likelihood row is not finite and non-negative, or all zero")
    soft = soft.copy()
    soft[used] /= soft[used].max(axis=1, keepdims=True)
    return soft


def is_belief(belief: np.ndarray) -> bool:
    """Whether ``belief`` is one a filter can hold: finite, non-negative and summing to 1."""
    return bool(np.all(np.isfinite(belief)) and np.all(belief >= 0) and abs(belief.sum() - 1.0) < 1e-9)


def _indices(values, name: str) -> np.ndarray:
    """``values`` as a contiguous int64 array; ``ValueError`` for what is not a whole number that fits (a float
    index such as 1.7 had been cut to 1)."""
    a = np.asarray(values)
    if a.dtype.kind == "f":
        bad = ~(np.isfinite(a) & (a == np.round(a)) & (np.abs(a) < 2.0 ** 62))
        if np.any(bad):
            raise ValueError(f"{name} must be whole numbers (indices), got {float(a[bad].flat[0])!r}")
    elif a.size and a.dtype.kind not in "iu":
        raise ValueError(f"{name} must be integer indices, not {a.dtype}")
    return np.ascontiguousarray(a, dtype=np.int64)


class ForwardFilter:
    """The exact forward filter of a :class:`DynamicNetwork`, one event at a time.

    ``step(t, s, channel, value=None, scores=None)`` advances to time ``t``
    (seconds) and odometer ``s`` (metres), then applies the reading; it
    returns the step's status code (0 = ok) and leaves the log-evidence in
    ``log_evidence``. ``marginals()`` gives every variable's marginal.
    """

    def __init__(self, model: DynamicNetwork, state: np.ndarray | None = None):
        self.model = model
        self.compiled = model.compiled
        self.state = self.compiled.initial_state() if state is None else np.array(state, dtype=np.float64)
        if self.state.shape != (self.compiled.state_size,):
            raise ValueError(f"a filter state for this model has {self.compiled.state_size} entries, "
                             f"got {self.state.shape}")
        if not is_belief(self.state[self.compiled.belief]):
            raise ValueError("a filter state's belief must be finite, non-negative and sum to 1 (a state that a "
                             "filter of this model had)")
        self._work, self._kmat, self._scratch = self.compiled.buffers()
        self._hard = {name: (c, model.slice.variables[model.channels[name].node].card)
                      for name, c in self.compiled.channel_index.items()}
        self._soft = np.zeros(self.compiled.kmax_obs)     # the unused likelihood of a hard reading
        self._soft_in = np.zeros(self.compiled.kmax_obs)  # a likelihood vector, scaled to at most 1
        self._ahead_bufs: dict = {}  # channel -> its ahead model and buffers (_ahead_buffers)
        self._kept_tail: _KeptTail | None = None

    @property
    def started(self) -> bool:
        return self.state[K.S_STARTED] != 0.0

    @property
    def time(self) -> float:
        return float(self.state[K.S_T]) if self.started else math.nan

    @property
    def odometer(self) -> float:
        return float(self.state[K.S_S]) if self.started else math.nan

    @property
    def log_evidence(self) -> float:
        return float(self.state[K.S_LOGEV])

    @property
    def belief(self) -> np.ndarray:
        """The joint over the state axes (a view: do not write)."""
        return self.state[self.compiled.belief]

    def step(self, t: float, s: float, channel: str | None = None, value: str | int | None = None,
             scores: Sequence[float] | np.ndarray | None = None) -> int:
        hard = self._hard.get(channel)  # a state index of a known channel: nothing to look up
        if hard is not None and scores is None and type(value) is int and 0 <= value < hard[1]:
            c, obs, soft = hard[0], value, self._soft
        elif channel is None:
            c, obs, soft = -1, 0, self._soft
        elif hard is not None and type(scores) is np.ndarray and scores.shape == (hard[1],) \
                and scores.dtype == np.float64 and K.scaled_into(scores, self._soft_in):
            c, obs, soft = hard[0], -1, self._soft_in  # a valid likelihood, scaled in one compiled call
        else:
            c = self.compiled.channel_index.get(channel)
            if c is None:
                self.model.channel(channel)
            obs, vec = self.model.observation_vector(channel, value, scores)
            soft = self._soft
            if vec is not None:
                soft = np.zeros(self.compiled.kmax_obs)
                soft[:vec.shape[0]] = vec
        return K.step(self.compiled.mi, self.compiled.mf, self.state, float(t), float(s), c, obs, soft,
                      self._work, self._kmat, self._scratch)

    def _ahead_args(self, ahead, n, soft) -> tuple:
        """``run``'s readings ahead as contiguous arrays, checked: (due, tau, values, soft rows, lo, hi);
        their soft rows' entries are checked and scaled with the events' (``_batch``)."""
        channel, due, tau, values, rows, lo, hi = ahead
        model = self._ahead_buffers(channel)[0]
        due, tau = (np.ascontiguousarray(a, dtype=np.float64) for a in (due, tau))
        values, rows, lo, hi = (_indices(a, name) for a, name in ((values, "ahead values"), (rows, "ahead soft rows"),
                                                                  (lo, "ahead lo"), (hi, "ahead hi")))
        m = due.shape[0]
        if not (tau.shape == values.shape == rows.shape == (m,) and lo.shape == hi.shape == (n,)):
            raise ValueError("ahead: due, tau, values and soft_rows need one entry per reading, lo and hi one "
                             "per event")
        if n and (lo.min() < 0 or np.any(hi < lo) or hi.max() > m):
            raise ValueError(f"ahead: every event needs 0 <= lo <= hi <= {m} (the readings ahead)")
        card = model.card
        rows_of = np.zeros((1, card)) if soft is None else np.asarray(soft)
        if rows_of.ndim != 2:
            raise ValueError(f"ahead: soft must be (rows, >= {card})")
        bad = S.ahead_problem(due, tau, values, rows, np.ascontiguousarray(rows_of, dtype=np.float64), card, 0, m,
                              False)
        if bad:
            raise _unfit(bad, card)
        return due, tau, values, rows, lo, hi

    def _batch(self, times, odometer, channels, values, soft, soft_rows, ahead_rows=None):
        """The batch arguments as contiguous arrays, checked; soft rows scaled to at most 1 as ``step`` does
        (and ``ahead_rows``, those of readings ahead)."""
        times = np.ascontiguousarray(times, dtype=np.float64)
        n = times.shape[0]
        odometer = np.ascontiguousarray(odometer, dtype=np.float64)
        channels = _indices(channels, "channels")
        values = _indices(values, "values")
        if not (odometer.shape == channels.shape == values.shape == (n,)):
            raise ValueError("times, odometer, channels and values must be 1-d arrays of one length")
        if np.any((channels < -1) | (channels >= len(self.compiled.channel_index))):
            raise ValueError("a channel index is out of range")
        if soft is None:
            soft = np.zeros((1, self.compiled.kmax_obs))
            soft_rows = np.full(n, -1, dtype=np.int64)
        soft = np.ascontiguousarray(soft, dtype=np.float64)
        soft_rows = _indices(soft_rows, "soft_rows")
        if soft.ndim != 2 or soft.shape[1] < self.compiled.kmax_obs or soft_rows.shape != (n,):
            raise ValueError(f"soft must be (rows, >= {self.compiled.kmax_obs}) and soft_rows one per event")
        if np.any((values < 0) & (channels >= 0) & (soft_rows < 0)):
            raise ValueError("an event with value -1 needs a soft likelihood row")
        cards = np.array([self.model.slice.variables[ch.node].card for ch in self.model.channels.values()]
                         + [1], dtype=np.int64)  # the last entry serves channel -1
        if np.any(values >= cards[channels]):
            raise ValueError("a state index is out of range for its channel's node")
        if np.any(soft_rows >= soft.shape[0]):
            raise ValueError(f"a soft row index is out of range (soft has {soft.shape[0]} rows)")
        used = soft_rows[(values < 0) & (channels >= 0)]
        soft = _scaled(soft, used if ahead_rows is None else np.concatenate([used, ahead_rows]))
        return times, odometer, channels, values, soft, soft_rows

    def run(self, times: Sequence[float] | np.ndarray, odometer: Sequence[float] | np.ndarray,
            channels: Sequence[int] | np.ndarray, values: Sequence[int] | np.ndarray, soft: np.ndarray | None = None,
            soft_rows: Sequence[int] | np.ndarray | None = None, want: Sequence[bool] | np.ndarray | None = None,
            ahead: tuple | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The batch kernel: every event in one compiled loop.

        ``channels`` are channel indices (``compiled.channel_index``; -1 to
        only advance), ``values`` state indices (-1 for soft evidence, whose
        likelihood is ``soft[soft_rows[e]]``). Returns (marginals, one row per
        event with the columns of ``compiled.out_slices``; log-evidence;
        status codes). ``want`` (default: every event) says after which
        events the marginals are needed: the others' rows are NaN, and cost
        no pass over the state. ``ahead`` = (channel, due, tau, values,
        soft_rows, lo, hi): after event e, readings lo[e]..hi[e]-1 of the
        channel wait for later slices (as in :meth:`marginal_row_ahead`), and
        its marginals are those given them too.
        """
        extra = None if ahead is None else self._ahead_args(ahead, len(times), soft)
        args = self._batch(times, odometer, channels, values, soft, soft_rows,
                           None if extra is None else extra[3][extra[2] < 0])
        n = args[0].shape[0]
        wanted = np.ones(n, np.bool_) if want is None else np.ascontiguousarray(want, dtype=np.bool_)
        if wanted.shape != (n,):
            raise ValueError("want must hold one flag per event")
        out = np.empty((n, self.compiled.n_out))
        logev = np.empty(n)
        status = np.empty(n, dtype=np.int8)
        if ahead is None:
            K.run(self.compiled.mi, self.compiled.mf, self.state, *args[:4], args[5], args[4], self._work,
                  self._kmat, self._scratch, out, logev, status, wanted)
        else:
            model, astate, awork, akmat, temp = self._ahead_buffers(ahead[0])
            sub = model.model.compiled
            store = np.empty((max(int(np.max(extra[5] - extra[4], initial=0)), 1), sub.model.size))
            S.run_ahead(self.compiled.mi, self.compiled.mf, self.state, *args[:4], args[5], args[4], self._work,
                        self._kmat, self._scratch, out, logev, status, wanted, sub.mi, sub.mf, astate, model.code,
                        model.run, model.full_channel, *extra, store, temp, awork, akmat,
                        *model.likelihoods(extra[0].shape[0]))
        if want is not None:
            out[~wanted] = np.nan
        return out, logev, status

    def smooth(self, times: Sequence[float] | np.ndarray, odometer: Sequence[float] | np.ndarray,
               channels: Sequence[int] | np.ndarray, values: Sequence[int] | np.ndarray,
               soft: np.ndarray | None = None, soft_rows: Sequence[int] | np.ndarray | None = None,
               lag: float | None = None, block: int = 1024, rows: bool = False,
               beta_end: np.ndarray | None = None) -> tuple[np.ndarray, ...]:
        """The smoother: ``run``'s arguments and results, each row conditioned on later readings too.

        With ``lag=None`` every row is the marginal given every event of the
        batch (forward-backward over the whole batch). With ``lag`` (seconds)
        the batch is cut into windows [T, T + lag) from its first time on,
        and a row in a window is conditioned on every event before T + 2 lag:
        between ``lag`` and ``2 lag`` seconds of look-ahead. The log-evidence
        and status columns are the filter's, and the filter leaves in its
        filtered state after the last event, as after ``run``.

        Rows of events in one slice are equal (one state); a rejected event
        gets the row of the slice it falls in. Memory: the filter's state
        every ``block`` events of a span, and ``block`` beliefs and slots;
        time: about 3.6 times ``run``'s for the whole batch, 6 with a lag (each event is in two windows).

        ``rows=True`` adds a fourth result for fitting (``dbn.fit``): per event, the posterior of the
        rows of its channel's table (its node's parents' configurations, for a node whose parents
        are persistent) given every event, for accepted readings; zeros elsewhere. ``beta_end`` (N):
        the message of what comes after the batch (readings still to fall due,
        :meth:`message_ahead`), which the windows that reach the batch's end start from.
        """
        if lag is not None and not (isinstance(lag, Real) and math.isfinite(lag) and lag >= MIN_LAG):
            raise ValueError(f"lag must be at least {MIN_LAG:g} seconds, or None (the whole batch), got {lag!r}")
        if block < 1:
            raise ValueError(f"block must be at least 1 event, got {block!r}")
        if beta_end is not None:
            beta_end = np.asarray(beta_end, dtype=np.float64)
            if beta_end.shape != (self.model.size,) or not (np.all(np.isfinite(beta_end)) and np.all(beta_end >= 0)
                                                            and beta_end.max() > 0):
                raise ValueError(f"beta_end must be {self.model.size} finite non-negative numbers, not all zero")
        args = self._batch(times, odometer, channels, values, soft, soft_rows)
        times = args[0]
        n = times.shape[0]
        c = self.compiled
        out = np.empty((n, c.n_out))
        logev = np.empty(n)
        status = np.empty(n, dtype=np.int8)
        moved = np.zeros(n, dtype=np.int8)
        # the rows' posteriors only when asked for (an empty array tells the kernel to skip them)
        rowpost = np.zeros((n, max(self.model._obs_table(ch)[0].shape[0] for ch in self.model.channels.values()))
                           if rows else (0, 1))
        if n == 0:
            return (out, logev, status, rowpost) if rows else (out, logev, status)
        start = self.state.copy()
        if lag is None:
            spans = [(0, n, n)]
        else:
            seen = np.fmax.accumulate(np.where(np.isfinite(times), times, -np.inf))
            first = seen[np.isfinite(seen)]
            window = np.zeros(n, dtype=np.int64)
            if first.size:
                window = np.floor(np.maximum(seen - first[0], 0.0) / lag).astype(np.int64)
            cuts = np.flatnonzero(np.diff(window)) + 1
            bounds = np.concatenate([[0], cuts, [n]])
            spans = []
            for i in range(len(bounds) - 1):
                lo, mid = int(bounds[i]), int(bounds[i + 1])
                ahead = np.searchsorted(window, window[lo] + 2, side="left")
                spans.append((lo, mid, int(ahead)))
        size = min(block, max(hi - lo for lo, _, hi in spans))
        longest = max(-(-(hi - lo) // size) for lo, _, hi in spans)
        # one set of buffers for every span: block slots and beliefs, checkpoints, a scratch state
        bufs = (np.empty((size + 1, c.belief.start)), np.empty((size, self.model.size)),
                np.empty((longest, c.state_size)), np.empty(c.state_size))
        beta = np.ones(self.model.size)
        first_beta = None
        for lo, mid, hi in spans:
            beta[:] = 1.0 if beta_end is None or hi < n else beta_end
            self.state = self._span(self.state, lo, mid, hi, size, beta, args, bufs, out, logev, status, moved,
                                    rowpost)
            if first_beta is None:
                first_beta = beta.copy()
        # a slice's rows are its last accepted event's (whose slot values have seen all its readings)
        accepted = status == K.OK
        opened = moved.astype(bool) & accepted
        ok = np.flatnonzero(accepted)
        continued = ok.size > 0 and not opened[ok[0]]  # the batch goes on in the slice the filter was in
        if continued:
            opened[ok[0]] = True
        sid = np.cumsum(opened) - 1
        last = np.full(int(sid[-1]) + 1, -1, dtype=np.int64)
        np.maximum.at(last, sid[ok], ok)
        have = sid >= 0
        out[have] = out[last[sid[have]]]
        if not np.all(have):  # rejected events before the first accepted one
            if continued:
                out[~have] = out[last[0]]
            else:  # the start state, given what follows
                p = start[c.belief] * first_beta
                if p.sum() > 0:
                    start[c.belief] = p / p.sum()
                row = np.empty(c.n_out)
                K.marginals(c.mi, c.mf, start, row, self._work)
                out[~have] = row
        return (out, logev, status, rowpost) if rows else (out, logev, status)

    def _span(self, state, lo, mid, hi, every, beta, args, bufs, out, logev, status, moved, rowpost):
        """Forward-backward over events [lo, hi) from ``state``, rows for [lo, mid), ``beta`` carried back
        from hi to lo; returns the filter's state after event mid - 1."""
        c = self.compiled
        times, odometer, channels, values, soft, soft_rows = args
        aux, alpha, checkpoints, temp = bufs
        at_mid = state.copy()
        count = -(-(hi - lo) // every)
        if count > 1:
            S.forward(c.mi, c.mf, state.copy(), times, odometer, channels, values, soft_rows, soft, lo, hi, every,
                      checkpoints, self._work, self._kmat, self._scratch)
        else:
            checkpoints[0] = state
        for b in range(count - 1, -1, -1):
            blo = lo + b * every
            bhi = min(hi, blo + every)
            S.smooth_span(c.mi, c.mf, checkpoints[b].copy(), times, odometer, channels, values, soft_rows, soft,
                          blo, max(blo, min(mid, bhi)), bhi, beta, aux, alpha, mid - 1, at_mid, self._work,
                          self._kmat, self._scratch, temp, out, logev, status, moved, rowpost)
        return at_mid

    def marginals(self) -> dict[str, np.ndarray]:
        out = self.marginal_row()
        return {v: out[sl] for v, sl in self.compiled.out_slices.items()}

    def marginal_row(self) -> np.ndarray:
        """Every variable's marginal in one fresh array, at ``compiled.out_slices``."""
        out = np.empty(self.compiled.n_out)
        K.marginals(self.compiled.mi, self.compiled.mf, self.state, out, self._work)
        return out

    def _ahead_buffers(self, channel: str) -> tuple:
        """The ahead model of ``channel``, a state array and buffers of it, and a full state array."""
        bufs = self._ahead_bufs
        if channel not in bufs:
            ahead = self.model.ahead(channel)
            sub = ahead.model.compiled
            bufs[channel] = (ahead, sub.initial_state(), *sub.buffers()[:2], np.empty(self.compiled.state_size))
        return bufs[channel]

    def marginal_row_ahead(self, channel: str, due: np.ndarray, tau: np.ndarray, values: np.ndarray,
                           soft: np.ndarray, soft_rows: np.ndarray, key: tuple | None = None) -> np.ndarray:
        """:meth:`marginal_row` given also readings of ``channel`` that fall due at later slices.

        Reading j's slice is at odometer ``due[j]`` and time ``max(tau[j], t)``, t the filter's time
        (both nondecreasing; ``due`` from the filter's odometer on); ``values[j]`` is its state index,
        or -1 for the likelihood ``soft[soft_rows[j]]`` (a row of a 2-d array, entries in [0, 1], not
        all zero). Readings that are not fit raise ``ValueError`` naming the first. Exact: their
        message is computed on :meth:`DynamicNetwork.ahead`'s sub-model with the transposed kernels,
        and no state of the filter changes. ``key`` = (owner,
        first, end): the readings are entries first..end-1 of something the caller never changes below
        ``end`` (``owner``, kept alive by the filter); a later call with the same owner and end and a
        first at least this one's reuses the part of the message that does not depend on the
        filter's time, as ``run`` does.
        """
        if len(due) == 0:
            return self.marginal_row()
        (ahead, astate, awork, akmat, temp), readings, tail = self._tail(channel, due, tau, values, soft, soft_rows,
                                                                         key)
        sub = ahead.model.compiled
        out = np.empty(self.compiled.n_out)
        S.ahead_row(self.compiled.mi, self.compiled.mf, self.state, sub.mi, sub.mf, astate, ahead.full_channel,
                    *readings, 0, tail, awork, akmat, ahead.code, ahead.run, out, temp, self._work)
        return out

    def message_ahead(self, channel: str, due: np.ndarray, tau: np.ndarray, values: np.ndarray, soft: np.ndarray,
                      soft_rows: np.ndarray, key: tuple | None = None) -> np.ndarray:
        """The likelihood of the readings of :meth:`marginal_row_ahead` given each entry of the state (N,
        scaled to at most 1): the backward message that they send to the filter's slice."""
        if len(due) == 0:
            return np.ones(self.model.size)
        (ahead, astate, awork, akmat, _), readings, tail = self._tail(channel, due, tau, values, soft, soft_rows, key)
        sub = ahead.model.compiled
        S.ahead_head(self.compiled.mi, self.state, sub.mi, sub.mf, astate, ahead.full_channel, *readings, 0, tail,
                     awork, akmat)
        beta = astate[sub.belief]
        return beta[ahead.code] / beta.max()

    def _tail(self, channel, due, tau, values, soft, soft_rows, key) -> tuple:
        """The buffers of ``channel``'s ahead model, the readings as the kernels take them, and their tail
        message at the first one's slice (:func:`dbn._smoother_kernels.ahead_tail`, or the one kept for
        ``key`` while it stands). Readings are checked (``ValueError`` naming the first unfit) unless
        they are those of the kept tail's key, which were checked then and have not changed since; the
        very arrays given last time are taken as they were converted then."""
        bufs = self._ahead_buffers(channel)
        ahead, astate, awork, akmat, _ = bufs
        kept = self._kept_tail
        # the same readings, and a state no earlier than the one the tail was last computed at (a state
        # put back to an earlier one, as for a late event, may sit before slices that were clamped then)
        same = (key is not None and kept is not None and kept.channel == channel and kept.owner is key[0]
                and kept.end == key[2] and key[1] >= kept.first and self.state[K.S_T] >= kept.t
                and self.state[K.S_S] >= kept.s)
        given = (due, tau, values, soft_rows, soft)
        if same and all(a is b for a, b in zip(given, kept.given)):  # the very arrays: as converted then
            readings = kept.readings
        else:
            due, tau, soft = (np.ascontiguousarray(a, dtype=np.float64) for a in (due, tau, soft))
            values, soft_rows = _indices(values, "ahead values"), _indices(soft_rows, "ahead soft rows")
            if soft.ndim != 2:
                raise ValueError(f"ahead: soft must be a 2-d array of likelihood rows, got shape {soft.shape}")
            k = due.shape[0]
            card = ahead.card
            bad = 1 if not tau.shape == values.shape == soft_rows.shape == (k,) \
                else 0 if same else S.ahead_problem(due, tau, values, soft_rows, soft, card, 0, k, True)
            if bad:
                raise _unfit(bad, card, " (entries in [0, 1], not all zero); one time, value and soft row per "
                                        "odometer")
            readings = (due, tau, values, soft_rows, soft)
        due, tau = readings[:2]
        k = due.shape[0]
        sub = ahead.model.compiled
        top = S.tail_top(self.state, due, tau, 0, k, kept.past) if same else k
        if top < k:  # rows from top on stand; those before it are computed again from top's
            off = key[1] - kept.first
            store = kept.store[off:]
            if top > 0:
                liks, keys = kept.liks
                S.ahead_tail(self.state, sub.mi, sub.mf, astate, *readings, 0, k, top, store, awork, akmat,
                             liks[off:], keys[off:])
                self._kept_tail = kept._replace(t=float(self.state[K.S_T]), s=float(self.state[K.S_S]),
                                                given=given, readings=readings)
            elif kept.given is not given:
                self._kept_tail = kept._replace(given=given, readings=readings)
            return bufs, readings, store[0]
        store = np.empty((k, sub.model.size))
        liks, keys = ahead.likelihoods(k)
        if key is not None and kept is not None and kept.channel == channel and kept.owner is key[0]:
            # the same readings' likelihoods kept before (the owner's entries never change), for their slices
            a, b = max(key[1], kept.first), min(key[2], kept.end)
            if b > a:
                liks[a - key[1]:b - key[1]] = kept.liks[0][a - kept.first:b - kept.first]
                keys[a - key[1]:b - key[1]] = kept.liks[1][a - kept.first:b - kept.first]
        S.ahead_tail(self.state, sub.mi, sub.mf, astate, *readings, 0, k, k - 1, store, awork, akmat, liks, keys)
        now = float(self.state[K.S_T])
        self._kept_tail = None if key is None else _KeptTail(channel, key[0], key[1], key[2], store,
                                                             bool(tau[-1] <= now), now, float(self.state[K.S_S]),
                                                             given, readings, (liks, keys))
        return bufs, readings, store[0]

    def copy(self) -> "ForwardFilter":
        return ForwardFilter(self.model, self.state)

"""Exact inference on a discrete Bayesian network.

The engine splits the nodes into the *interior* (nodes with children) and the
*leaves* (nodes without, in the paper's network the sensors). It holds the
joint over the interior as one flat array in C order over the interior
variables (in the network's topological order). A leaf never needs its own
axis: evidence on it is a likelihood over its parents' configurations, which
are all interior. A query is then one pass over the interior joint that
multiplies in each evidence likelihood and sums into the queried variable.

The interior joint is exact and dense, so the engine suits networks whose
interior state space fits comfortably in memory (the paper's has 2,304
states); it refuses one with more than ``MAX_STATES``.
"""
from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence

import numpy as np

from ._static_kernels import posterior_counts
from .network import BayesNet, parse_evidence

#: Largest interior state space the dense engine accepts.
MAX_STATES = 1 << 24


def expand(table: np.ndarray, axes: Sequence[int], ndim: int) -> np.ndarray:
    """View ``table`` (one axis per entry of ``axes``) broadcastable over ``ndim`` axes."""
    order = np.argsort(axes)
    shape = [1] * ndim
    moved = np.transpose(table, order)
    for k, i in enumerate(order):
        shape[axes[i]] = table.shape[i]
    return moved.reshape(shape)


def _unit(vec: np.ndarray) -> np.ndarray:
    """A soft-evidence likelihood divided by its largest entry: the posterior is the same, and a likelihood
    of tiny entries (1e-200 each) no longer underflows into evidence of probability zero."""
    top = float(np.max(vec))
    return vec / top if top > 0.0 else vec


class _Pattern:
    """The compiled form of one query shape: a query node and a set of evidence nodes.

    It holds the prior joint summed down to the interior axes that the query
    and the evidence touch, and each node's codes over that reduced space, so
    that a query costs one pass over the reduced joint, not the full one.
    """

    __slots__ = ("nodes", "offsets", "slices", "values", "prior", "maps", "qmap", "work", "out")

    def __init__(self, engine: "Engine", query: str, evidence_nodes: tuple[str, ...]):
        used = sorted({a for n in (query,) + evidence_nodes for a in engine.touches[n]})
        drop = tuple(a for a in range(len(engine.shape)) if a not in used)
        shape = tuple(engine.shape[a] for a in used)
        size = math.prod(shape)
        self.prior = np.ascontiguousarray(engine.prior.reshape(engine.shape).sum(axis=drop).ravel())
        grids = np.indices(shape).reshape(len(shape), size)
        pos = {a: i for i, a in enumerate(used)}

        def codes(name):
            axes = [pos[a] for a in engine.touches[name]]
            if name in engine.axis:
                return grids[axes[0]]
            cards = [engine.shape[a] for a in engine.touches[name]]
            return np.ravel_multi_index(grids[axes], cards) if axes else np.zeros(size, np.intp)

        self.maps = np.ascontiguousarray(np.array([codes(n) for n in evidence_nodes] or
                                                  np.zeros((0, size)), dtype=np.int32).reshape(-1, size))
        self.qmap = np.ascontiguousarray(codes(query), dtype=np.int32)
        lengths = [engine.n_codes[n] for n in evidence_nodes]
        self.nodes = np.arange(len(evidence_nodes), dtype=np.intp)
        self.offsets = np.zeros(len(lengths), dtype=np.intp)
        if lengths:
            np.cumsum(lengths[:-1], out=self.offsets[1:])
        self.slices = [slice(o, o + n) for o, n in zip(self.offsets.tolist(), lengths)]
        self.values = np.zeros(max(sum(lengths), 1))
        self.work = np.empty(size)
        self.out = np.empty(engine.n_codes[query])

    def run(self, vectors: Iterable[np.ndarray]) -> float:
        for sl, vec in zip(self.slices, vectors):
            self.values[sl] = vec
        return posterior_counts(self.prior, self.maps, self.nodes, self.offsets, self.values,
                                self.qmap, self.work, self.out)


class Engine:
    """Compiled exact queries on one :class:`BayesNet`."""

    #: Query shapes kept compiled; the least recently used is dropped beyond this.
    MAX_PATTERNS = 4096

    def __init__(self, net: BayesNet):
        self.net = net
        names = list(net.variables)
        self.interior = tuple(n for n in names if net.children(n))
        self.shape = tuple(net.variables[n].card for n in self.interior)
        size = math.prod(self.shape)
        if size > MAX_STATES:
            raise ValueError(
                f"the interior of this network has {size} joint states, more than the "
                f"dense engine's limit of {MAX_STATES}"
            )
        self.axis = {n: i for i, n in enumerate(self.interior)}
        ndim = len(self.shape)

        joint = np.ones(self.shape)
        for n in self.interior:
            cpt = net.cpts[n]
            axes = [self.axis[p.name] for p in cpt.parents] + [self.axis[n]]
            joint = joint * expand(cpt.table, axes, ndim)
        self.prior = np.ascontiguousarray(joint.ravel())

        # The interior axes that each node's evidence touches: its own axis, or
        # for a leaf its parents' axes (a leaf's parents are all interior).
        self.touches = {n: (self.axis[n],) if n in self.axis
                        else tuple(self.axis[p.name] for p in net.cpts[n].parents) for n in names}
        self.leaf_tables = {n: net.cpts[n].table.reshape(-1, net.variables[n].card)
                            for n in names if n not in self.axis}
        self.n_codes = {n: net.variables[n].card if n in self.axis else self.leaf_tables[n].shape[0]
                        for n in names}
        # Hard evidence vectors, precomputed: a one-hot for an interior node,
        # the CPT column of the observed state for a leaf.
        self._hard = {}
        for n in names:
            for s in range(net.variables[n].card):
                if n in self.axis:
                    vec = np.zeros(net.variables[n].card)
                    vec[s] = 1.0
                else:
                    vec = np.ascontiguousarray(self.leaf_tables[n][:, s])
                self._hard[n, s] = vec
        self._patterns: dict = {}

    def _vector(self, name, index, vec):
        """Likelihood of one evidence item over the node's codes (soft evidence scaled to a largest entry of
        1, :func:`_unit`)."""
        if index is not None:
            return self._hard[name, index]
        if name in self.axis:
            return _unit(vec)
        return self.leaf_tables[name] @ _unit(vec)

    def _pattern(self, query: str, items) -> _Pattern:
        key = (query,) + tuple(it[0] for it in items)
        pattern = self._patterns.pop(key, None)
        if pattern is None:
            pattern = _Pattern(self, query, key[1:])
        self._patterns[key] = pattern  # the most recently used is last
        while len(self._patterns) > self.MAX_PATTERNS:
            del self._patterns[next(iter(self._patterns))]
        return pattern

    @staticmethod
    def _zero(evidence_items):
        desc = ", ".join(f"{n}={i if i is not None else v.tolist()}" for n, i, v in evidence_items)
        return ValueError(f"the evidence has probability zero in this network ({desc})")

    def query(self, variables: str | Sequence[str],
              evidence: Mapping[str, object] | Iterable[tuple[str, object]] | None = None) -> np.ndarray:
        if isinstance(variables, str):
            self.net.variable(variables)
            return self._query_one(variables, parse_evidence(self.net, evidence))
        try:
            names = list(variables)
        except TypeError:
            raise ValueError(f"query takes a node's name or a list of names, got {variables!r}") from None
        if not names:
            raise ValueError("query needs at least one variable")
        for n in names:
            self.net.variable(n)
        if len(set(names)) != len(names):
            raise ValueError(f"query names a variable twice: {names}")
        items = parse_evidence(self.net, evidence)
        if len(names) == 1:
            return self._query_one(names[0], items)
        return self._query_joint(names, items)

    def _query_one(self, name: str, items) -> np.ndarray:
        if name in self.axis:
            pattern = self._pattern(name, items)
            if not pattern.run([self._vector(*it) for it in items]) > 0:
                raise self._zero(items)
            return pattern.out.copy()
        # A leaf: the posterior of its parents' configuration, pushed through
        # its CPT, times its own evidence if it has some.
        own = next((it for it in items if it[0] == name), None)
        rest = [it for it in items if it[0] != name]
        pattern = self._pattern(name, rest)
        if not pattern.run([self._vector(*it) for it in rest]) > 0:
            raise self._zero(rest)
        out = pattern.out @ self.leaf_tables[name]
        if own is not None:
            out = out * (np.eye(out.shape[0])[own[1]] if own[1] is not None else _unit(own[2]))
            if not out.sum() > 0:
                raise self._zero(items)
        return out / out.sum()

    def _query_joint(self, names, items) -> np.ndarray:
        queried_leaves = [n for n in names if n not in self.axis]
        leaf_ev = {it[0]: it for it in items if it[0] in queried_leaves}
        p = self.prior.reshape(self.shape)
        letters = {n: chr(ord("a") + i) for i, n in enumerate(self.interior)}
        for i, n in enumerate(queried_leaves):
            letters[n] = chr(ord("A") + i)
        operands = [p]
        subscripts = ["".join(letters[n] for n in self.interior)]
        for name, index, vec in items:
            if name not in leaf_ev:
                lik = self._vector(name, index, vec)
                operands.append(lik.reshape([self.shape[a] for a in self.touches[name]]))
                subscripts.append("".join(letters[self.interior[a]] for a in self.touches[name]))
        for n in queried_leaves:
            cpt = self.net.cpts[n]
            table = cpt.table
            if n in leaf_ev:
                _, index, vec = leaf_ev[n]
                table = table * (np.eye(cpt.variable.card)[index] if index is not None else _unit(vec))
            operands.append(table)
            subscripts.append("".join(letters[q.name] for q in cpt.parents) + letters[n])
        out = np.einsum(",".join(subscripts) + "->" + "".join(letters[n] for n in names), *operands,
                        optimize=True)
        z = out.sum()
        if not z > 0:
            raise self._zero(items)
        return out / z

    def evidence_probability(self, evidence: Mapping[str, object] | Iterable[tuple[str, object]] | None) -> float:
        """P(evidence); for soft evidence, the expected likelihood."""
        items = parse_evidence(self.net, evidence)
        if not items:
            return 1.0
        pattern = self._pattern(items[0][0] if items[0][0] in self.axis else self.interior[0], items)
        p = float(pattern.run([self._vector(*it) for it in items]))
        for _, index, vec in items:   # the soft likelihoods' scales, one at a time: never 0 times inf
            if index is None and p > 0.0:
                p *= float(np.max(vec))
        return p

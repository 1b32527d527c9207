"""Discrete Bayesian networks: variables with named states, CPTs, exact queries.

A :class:`BayesNet` is a list of :class:`CPT` objects, one per variable, each
naming its parents. It is immutable once built; queries go through a compiled
engine (:mod:`dbn.inference`) that the network builds on first use.
"""
from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from numbers import Integral
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from numpy.typing import ArrayLike

    from .inference import Engine

#: Largest deviation of a CPT row sum from 1 that validation accepts.
ROW_SUM_TOL = 1e-9


@dataclass(frozen=True)
class Variable:
    """A discrete variable: a name and its states, in order."""

    name: str
    states: tuple[str, ...]

    def __post_init__(self):
        object.__setattr__(self, "states", tuple(str(s) for s in self.states))
        object.__setattr__(self, "_positions", {s: i for i, s in enumerate(self.states)})
        if not self.name:
            raise ValueError("a variable needs a non-empty name")
        if len(self.states) == 0:
            raise ValueError(f"variable {self.name!r} has no states")
        if len(set(self.states)) != len(self.states):
            raise ValueError(f"variable {self.name!r} repeats a state name: {self.states}")

    @property
    def card(self) -> int:
        return len(self.states)

    def index(self, state: str | int) -> int:
        """Index of ``state``, given as its name or as an index."""
        if isinstance(state, str):
            try:
                return self._positions[state]
            except KeyError:
                raise ValueError(
                    f"{self.name} has no state {state!r}; its states are {list(self.states)}"
                ) from None
        if isinstance(state, Integral) and not isinstance(state, bool):
            if 0 <= state < self.card:
                return int(state)
            raise ValueError(
                f"state index {state} is out of range for {self.name}, "
                f"which has {self.card} states (0..{self.card - 1})"
            )
        raise ValueError(
            f"state {state!r} of {self.name}: give a state name or an integer index"
        )


def row_label(parents: Sequence[Variable], config: tuple[int, ...]) -> str:
    """The row name of a CPT: its parents' states joined by '/' ('' for a root)."""
    return "/".join(p.states[i] for p, i in zip(parents, config))


def check_table(name: str, variable: Variable, parents: Sequence[Variable], table: ArrayLike) -> np.ndarray:
    """Validate a conditional probability table and return it as float64.

    ``table`` has one axis per parent, in order, and the variable's own axis
    last. Raises ``ValueError`` naming the table and the offending row.
    """
    arr = np.array(table, dtype=np.float64)
    shape = tuple(p.card for p in parents) + (variable.card,)
    if arr.shape != shape:
        raise ValueError(
            f"table {name}: shape {arr.shape} does not match its parents and states, "
            f"expected {shape} ({', '.join(p.name for p in parents) or 'no parents'}; "
            f"{variable.card} states of {variable.name})"
        )
    for config in np.ndindex(shape[:-1]):
        row = arr[config]
        label = row_label(parents, config) or "(root)"
        if not np.all(np.isfinite(row)):
            raise ValueError(f"table {name}, row {label}: entries must be finite, got {row.tolist()}")
        if np.any(row < 0):
            raise ValueError(f"table {name}, row {label}: entries must be non-negative, got {row.tolist()}")
        total = float(row.sum())
        if abs(total - 1.0) > ROW_SUM_TOL:
            raise ValueError(
                f"table {name}, row {label}: sums to {total!r}, not 1 (tolerance {ROW_SUM_TOL:g})"
            )
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class CPT:
    """P(variable | parents) as an array: parent axes in order, own axis last."""

    variable: Variable
    parents: tuple[Variable, ...]
    table: np.ndarray
    source: str = ""
    name: str = field(default="")

    def __post_init__(self):
        object.__setattr__(self, "parents", tuple(self.parents))
        if not self.name:
            object.__setattr__(self, "name", self.variable.name)
        names = [p.name for p in self.parents]
        if self.variable.name in names or len(set(names)) != len(names):
            raise ValueError(f"table {self.name}: parents {names} repeat a name or include the variable")
        object.__setattr__(self, "table", check_table(self.name, self.variable, self.parents, self.table))


class BayesNet:
    """A discrete Bayesian network built from one CPT per variable.

    ``query(var, evidence)`` returns the exact posterior of one variable, or
    the joint of several, in the variables' state order. Evidence maps node
    names to a state name, a state index, or a likelihood vector over the
    node's states (soft, virtual evidence).
    """

    def __init__(self, cpts: Iterable[CPT]):
        cpts = list(cpts)
        by_name: dict[str, CPT] = {}
        for cpt in cpts:
            if cpt.variable.name in by_name:
                raise ValueError(f"variable {cpt.variable.name!r} has two CPTs")
            by_name[cpt.variable.name] = cpt
        for cpt in cpts:
            for p in cpt.parents:
                if p.name not in by_name:
                    raise ValueError(f"table {cpt.name}: parent {p.name!r} is not a variable of the network")
                if by_name[p.name].variable != p:
                    raise ValueError(
                        f"table {cpt.name}: parent {p.name!r} has states {list(p.states)}, "
                        f"but the network's {p.name} has {list(by_name[p.name].variable.states)}"
                    )
        self.cpts: dict[str, CPT] = {n: by_name[n] for n in _topological_order(by_name)}
        self.variables: dict[str, Variable] = {n: c.variable for n, c in self.cpts.items()}
        self._children = {n: tuple(m for m, c in self.cpts.items()
                                   if any(p.name == n for p in c.parents))
                          for n in self.cpts}
        self._engine = None

    def __repr__(self):
        return f"BayesNet({', '.join(self.variables)})"

    def __getitem__(self, name: str) -> Variable:
        return self.variable(name)

    def variable(self, name: str) -> Variable:
        try:
            return self.variables[name]
        except KeyError:
            raise ValueError(
                f"unknown node {name!r}; the network's nodes are {list(self.variables)}"
            ) from None

    def parents(self, name: str) -> tuple[str, ...]:
        self.variable(name)
        return tuple(p.name for p in self.cpts[name].parents)

    def children(self, name: str) -> tuple[str, ...]:
        self.variable(name)
        return self._children[name]

    def markov_blanket(self, name: str) -> tuple[str, ...]:
        """Parents, children and the children's other parents of ``name``."""
        blanket = set(self.parents(name)) | set(self.children(name))
        for child in self.children(name):
            blanket |= set(self.parents(child))
        blanket.discard(name)
        return tuple(n for n in self.variables if n in blanket)

    @property
    def engine(self) -> Engine:
        if self._engine is None:
            from .inference import Engine

            self._engine = Engine(self)
        return self._engine

    def query(self, variables: str | Sequence[str],
              evidence: Mapping[str, object] | Iterable[tuple[str, object]] | None = None) -> np.ndarray:
        """Exact posterior of ``variables`` given ``evidence``.

        One name gives a vector over its states; a sequence of names gives
        their joint, one axis per name in the order given.
        """
        return self.engine.query(variables, evidence)

    def evidence_probability(self, evidence: Mapping[str, object] | Iterable[tuple[str, object]] | None) -> float:
        """P(evidence): the likelihood of the evidence under the network."""
        return self.engine.evidence_probability(evidence)


def _topological_order(cpts: Mapping[str, CPT]) -> list[str]:
    """Kahn's algorithm, keeping the given order among ready nodes."""
    remaining = {n: {p.name for p in c.parents} for n, c in cpts.items()}
    order: list[str] = []
    while remaining:
        ready = [n for n, ps in remaining.items() if not ps]
        if not ready:
            raise ValueError(f"the network has a directed cycle among {sorted(remaining)}")
        for n in ready:
            del remaining[n]
            order.append(n)
        for ps in remaining.values():
            ps.difference_update(ready)
    return order


def parse_evidence(net: BayesNet, evidence: Mapping[str, object] | Iterable[tuple[str, object]] | None
                   ) -> list[tuple[str, int | None, np.ndarray | None]]:
    """Evidence as a list of (node, hard index or None, likelihood vector or None).

    ``evidence`` is a mapping or an iterable of (node, value) pairs; a value is
    a state name, an index, or a likelihood vector (soft evidence).
    """
    if not evidence:
        return []
    items = evidence.items() if isinstance(evidence, Mapping) else evidence
    variables = net.variables
    parsed = []
    seen = set()
    for item in items:
        try:
            name, value = item
        except (TypeError, ValueError):
            raise ValueError(f"evidence item {item!r} is not a (node, value) pair") from None
        var = variables.get(name) if isinstance(name, str) else None
        if var is None:
            var = net.variable(name)
        if name in seen:
            raise ValueError(f"evidence on node {name!r} is given twice; give each node once")
        seen.add(name)
        kind = type(value)
        if kind is int and 0 <= value < var.card:  # the common cases first
            parsed.append((name, value, None))
            continue
        if kind is str and value in var._positions:
            parsed.append((name, var._positions[value], None))
            continue
        if isinstance(value, (str, Integral)) and not isinstance(value, bool):
            parsed.append((name, var.index(value), None))
            continue
        not_evidence = ValueError(
            f"evidence on {name}: {value!r} is not a state name, an integer index or a likelihood vector"
        )
        if isinstance(value, bool) or np.ndim(value) == 0:
            raise not_evidence
        try:
            vec = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError):
            raise not_evidence from None
        if vec.ndim != 1 or vec.shape[0] != var.card:
            raise ValueError(
                f"evidence on {name}: a likelihood vector needs {var.card} entries "
                f"(one per state {list(var.states)}), got shape {vec.shape}"
            )
        if not np.all(np.isfinite(vec)) or np.any(vec < 0):
            raise ValueError(f"evidence on {name}: likelihoods must be finite and non-negative, got {vec.tolist()}")
        if not np.any(vec > 0):
            raise ValueError(f"evidence on {name}: the likelihood vector is all zero")
        parsed.append((name, None, vec))
    return parsed

"""Static inference on the paper's network, full sensor evidence, one query per call.

roadbn's ``net.query`` next to pyAgrum's LazyPropagation (evidence changed
between calls), pgmpy's VariableElimination and a numpy einsum of the dense
joint, on the same evidence sets, in one run.
"""
from __future__ import annotations

import numpy as np

import dbn
from dbn.domain import full_joint

from .common import time_calls

SENSORS = ("S_C", "S_T", "S_RCS1", "S_RCS2", "S_FO")
QUERY = "W"


def evidence_sets(net, count: int, seed: int = 7) -> list[dict]:
    """Random full sensor evidence with probability > 0, as state indices."""
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < count:
        ev = {s: int(rng.integers(net.variables[s].card)) for s in SENSORS}
        if net.evidence_probability(ev) > 0:
            out.append(ev)
    return out


class Roadbn:
    name = "roadbn"

    def __init__(self, net):
        self.net = net

    def posterior(self, ev):
        return self.net.query(QUERY, ev)


class Einsum:
    """The dense joint over all ten nodes, sliced by the evidence and summed."""

    name = "numpy einsum"

    def __init__(self, net):
        self.names = list(net.variables)
        self.joint = full_joint(net)
        self.q = self.names.index(QUERY)

    def posterior(self, ev):
        index = tuple(ev.get(n, slice(None)) for n in self.names)
        sub = self.joint[index]
        kept = [n for n in self.names if n not in ev]
        letters = "".join(chr(97 + i) for i in range(len(kept)))
        out = np.einsum(f"{letters}->{letters[kept.index(QUERY)]}", sub)
        return out / out.sum()


class PyAgrum:
    name = "pyAgrum LazyPropagation"

    def __init__(self, net):
        import pyagrum as gum

        from dbn.interop import to_pyagrum

        bn = to_pyagrum(net)
        self.ie = gum.LazyPropagation(bn)
        self.ie.setEvidence({s: 0 for s in SENSORS})

    def posterior(self, ev):
        self.ie.updateEvidence(ev)
        self.ie.makeInference()
        return np.array(self.ie.posterior(QUERY).toarray())


class Pgmpy:
    name = "pgmpy VariableElimination"

    def __init__(self, net):
        from pgmpy.factors.discrete import TabularCPD
        from pgmpy.inference import VariableElimination
        try:
            from pgmpy.models import DiscreteBayesianNetwork as Model
        except ImportError:  # pgmpy before 1.0
            from pgmpy.models import BayesianNetwork as Model

        model = Model([(p.name, n) for n, cpt in net.cpts.items() for p in cpt.parents])
        for n, cpt in net.cpts.items():
            card = cpt.variable.card
            values = cpt.table.reshape(-1, card).T  # pgmpy: rows are the variable's states
            model.add_cpds(TabularCPD(n, card, values, evidence=[p.name for p in cpt.parents] or None,
                                      evidence_card=[p.card for p in cpt.parents] or None))
        self.ve = VariableElimination(model)

    def posterior(self, ev):
        return self.ve.query([QUERY], evidence=ev, show_progress=False).values


PEERS = (Einsum, PyAgrum, Pgmpy)


def run(quick: bool) -> dict:
    net = dbn.paper_network()
    sets = evidence_sets(net, 64)
    engines = [Roadbn(net)]
    missing = {}
    for peer in PEERS:
        try:
            engines.append(peer(net))
        except ImportError as err:
            missing[peer.name] = f"not installed ({err.name}); pip install '.[bench]'"
    results = {}
    reference = [engines[0].posterior(ev) for ev in sets]
    for engine in engines:
        repeats = {"roadbn": 20000, "numpy einsum": 2000, "pyAgrum LazyPropagation": 5000,
                   "pgmpy VariableElimination": 300}[engine.name]
        if quick:
            repeats = max(100, repeats // 20)
        timing = time_calls(engine.posterior, [(ev,) for ev in sets], repeats=repeats)
        err = max(float(np.max(np.abs(np.asarray(engine.posterior(ev), dtype=float) - ref)))
                  for ev, ref in zip(sets, reference))
        results[engine.name] = {**timing, "max_abs_diff_to_roadbn": err}
    base = results["roadbn"]["median_us"]
    for r in results.values():
        r["ratio_to_roadbn"] = r["median_us"] / base
    return {"query": QUERY, "evidence": list(SENSORS), "results": results, "missing": missing}

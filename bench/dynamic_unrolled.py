"""General Bayesian-network engines on the dynamic model, unrolled over slices.

The two-slice network of the default road model is unrolled over T slices of
the 10 ms grid stream of :mod:`bench.dynamic_peers` and handed to pyAgrum's
LazyPropagation as one network: per slice the persistent variables, each
with its CPT P(x_t | x_{t-1}, parents_t) (the model's transition for one
grid step), and one virtual-evidence node per reading, a binary child of the
variables the reading's likelihood depends on, whose CPT carries that
likelihood (tempering and outlier floor included) and which is observed. The
filtered belief at the last slice is then P(x_{T-1} | readings 0..T-1),
which is compared with roadbn's at the same event; the time is that of one
inference over the T slices, which is what a general engine spends to give
the latest belief.

pgmpy's ``DBNInference`` gets what it can express: its CPDs are the same in
every slice, so a reading's likelihood cannot change from slice to slice (the
tempering of repeated readings is switched off on both sides) and it takes
hard evidence only. Both engines run in processes of their own with a capped
address space (``bench.common.in_child``): their memory grows with the slices.
"""
from __future__ import annotations

import time

import numpy as np

from .dynamic_peers import DT, grid_stream, likelihoods
from .streams_mix import SPEED


def _factor(model, lik: np.ndarray):
    """A likelihood over the state as (names of the axes it depends on, table over them)."""
    arr = lik.reshape(model.shape)
    names, index = [], []
    for a, name in enumerate(model.persistent):
        if np.ptp(arr, axis=a).max() > 0:
            names.append(name)
            index.append(slice(None))
        else:
            index.append(0)
    return names, arr[tuple(index)]


def unrolled(model, lik: np.ndarray, slices: int):
    """The unrolled network as a pyagrum.BayesNet, and the names of its evidence nodes."""
    import pyagrum as gum

    bn = gum.BayesNet("roadbn unrolled")
    var = model.slice.variables

    def name(v, t):
        return f"{v}_{t}"

    for t in range(slices):
        for v in model.order:
            bn.add(gum.LabelizedVariable(name(v, t), name(v, t), list(var[v].states)))
    kernels = {v: model.transition_tensor(v, DT, SPEED * DT) for v in model.order}
    for t in range(slices):
        for v in model.order:
            parents = [p.name for p in model.slice.cpts[v].parents]
            for p in parents:
                bn.addArc(name(p, t), name(v, t))
            if t:
                bn.addArc(name(v, t - 1), name(v, t))
            if t == 0:
                ours, table = [name(p, 0) for p in parents] + [name(v, 0)], model.slice.cpts[v].table
            else:
                ours = [name(p, t) for p in parents] + [name(v, t - 1), name(v, t)]
                table = kernels[v]
            _fill(bn, name(v, t), ours, table)
    evidence = []
    for t in range(slices):
        if np.all(lik[t] == lik[t][0]):
            continue
        axes, table = _factor(model, lik[t])
        e = f"E_{t}"
        bn.add(gum.LabelizedVariable(e, e, ["seen", "not"]))
        for a in axes:
            bn.addArc(name(a, t), e)
        seen = table / table.max()
        _fill(bn, e, [name(a, t) for a in axes] + [e], np.stack([seen, 1.0 - seen], axis=-1))
        evidence.append(e)
    return bn, evidence


def _fill(bn, node: str, ours: list, table: np.ndarray):
    """Fill a pyAgrum CPT from a table whose axes are ``ours`` (the child last)."""
    theirs = list(reversed(bn.cpt(node).names))  # pyAgrum: the child varies fastest in a flat fill
    bn.cpt(node).fillWith(np.transpose(table, [ours.index(v) for v in theirs]).ravel().tolist())


def run_unrolled(slice_counts=(4, 8, 16, 32)) -> dict:
    import dbn

    try:
        import pyagrum as gum
    except ImportError as err:
        return {"pyAgrum LazyPropagation (unrolled)": {"missing": f"not installed ({err})"}}
    model = dbn.road_model(slow_tick=0.0)  # one kernel per slice: continuous clocks
    events = max(slice_counts)
    times, odo, channels, values = grid_stream(model, events)
    lik = likelihoods(model, times, odo, channels, values)
    index = model.compiled.channel_index
    ch_idx = np.array([index[c] if c is not None else -1 for c in channels], dtype=np.int64)
    out, _, _ = model.filter().run(times, odo, ch_idx, values)
    sl = model.compiled.out_slices
    rows = []
    for slices in slice_counts:
        bn, evidence = unrolled(model, lik, slices)
        t0 = time.perf_counter()
        try:
            ie = gum.LazyPropagation(bn)
            ie.setEvidence({e: 0 for e in evidence})
            ie.makeInference()
            theirs = {v: np.array(ie.posterior(f"{v}_{slices - 1}").toarray()) for v in model.persistent}
        except Exception as err:  # e.g. std::bad_alloc: the junction tree does not fit in memory
            rows.append({"slices": slices, "nodes": bn.size(), "failed": f"{type(err).__name__}: {err}",
                         "seconds": time.perf_counter() - t0})
            break
        seconds = time.perf_counter() - t0
        diff = max(float(np.abs(theirs[v] - out[slices - 1, sl[v]]).max()) for v in model.persistent)
        rows.append({"slices": slices, "seconds": seconds, "nodes": bn.size(), "max_abs_diff_to_roadbn": diff})
    return {"pyAgrum LazyPropagation (unrolled)": {"runs": rows, "version": gum.__version__}}


def _pgmpy_dbn(model):
    """The road model as a pgmpy 2-TBN: per slice the persistent variables, mu_max, and one observed
    node per channel (its CPT with the outlier floor); transitions for one grid step."""
    from pgmpy.factors.discrete import TabularCPD
    from pgmpy.models import DynamicBayesianNetwork

    var = model.slice.variables
    dbn_ = DynamicBayesianNetwork()
    kernels = {v: model.transition_tensor(v, DT, SPEED * DT) for v in model.order}
    obs_node = {}
    cpds = []

    def cpd(node, t, parents, table):
        """TabularCPD of (node, t) from a table over (parents..., node)."""
        k = table.shape[-1]
        values = table.reshape(-1, k).T
        if not parents:
            return TabularCPD((node, t), k, values)
        return TabularCPD((node, t), k, values, evidence=list(parents),
                          evidence_card=[var[p].card for p, _ in parents])

    for v in list(model.order) + list(model.transient):
        for p in model.slice.cpts[v].parents:
            dbn_.add_edge((p.name, 0), (v, 0))
    for v in model.order:
        dbn_.add_edge((v, 0), (v, 1))
    for name, ch in model.channels.items():
        table = model.slice.cpts[ch.node].table if ch.node not in model.axis else np.eye(var[ch.node].card)
        parents = ([p.name for p in model.slice.cpts[ch.node].parents] if ch.node not in model.axis
                   else [ch.node])
        node = f"obs_{name}"
        obs_node[name] = node
        for p in parents:
            dbn_.add_edge((p, 0), (node, 0))
        k = table.shape[-1]
        mixed = (1.0 - ch.outlier) * table + ch.outlier / k
        for t in (0, 1):
            cpds.append(cpd(node, t, [(p, t) for p in parents], mixed))
    for v in model.order:
        parents = [p.name for p in model.slice.cpts[v].parents]
        cpds.append(cpd(v, 0, [(p, 0) for p in parents], model.slice.cpts[v].table))
        cpds.append(cpd(v, 1, [(p, 1) for p in parents] + [(v, 0)], kernels[v]))
    for v in model.transient:
        parents = [p.name for p in model.slice.cpts[v].parents]
        for t in (0, 1):
            cpds.append(cpd(v, t, [(p, t) for p in parents], model.slice.cpts[v].table))
    dbn_.add_cpds(*cpds)
    dbn_.initialize_initial_state()
    return dbn_, obs_node


def run_pgmpy(slice_counts=(2, 4, 8)) -> dict:
    """pgmpy's DBNInference on what it can express: the road model without tempering, hard readings."""
    import dbn

    try:
        from pgmpy.inference import DBNInference
    except ImportError as err:
        return {"pgmpy DBNInference": {"missing": f"not installed ({err})"}}
    model = dbn.road_model(tempering=False, slow_tick=0.0)  # the same CPDs in every slice: continuous clocks
    events = max(slice_counts)
    times, odo, channels, values = grid_stream(model, events)
    index = model.compiled.channel_index
    ch_idx = np.array([index[c] if c is not None else -1 for c in channels], dtype=np.int64)
    out, _, _ = model.filter().run(times, odo, ch_idx, values)
    sl = model.compiled.out_slices
    net, obs_node = _pgmpy_dbn(model)
    rows = []
    for slices in slice_counts:
        evidence = {(obs_node[c], t): int(values[t]) for t, c in enumerate(channels[:slices]) if c is not None}
        t0 = time.perf_counter()
        try:
            got = DBNInference(net).forward_inference([(v, slices - 1) for v in model.persistent], evidence)
        except Exception as err:  # report what the engine does, whatever it is
            rows.append({"slices": slices, "failed": f"{type(err).__name__}: {err}"[:300],
                         "seconds": time.perf_counter() - t0})
            break
        seconds = time.perf_counter() - t0
        diff = max(float(np.abs(np.asarray(got[(v, slices - 1)].values) - out[slices - 1, sl[v]]).max())
                   for v in model.persistent)
        rows.append({"slices": slices, "seconds": seconds, "max_abs_diff_to_roadbn": diff})
    return {"pgmpy DBNInference": {"runs": rows, "model": "tempering off (pgmpy cannot express it); hard "
                                   "readings"}}

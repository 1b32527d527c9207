"""Slow, obvious reference implementations for the tests.

Nothing here uses roadbn's inference engine: the joint distribution is
enumerated assignment by assignment with ``itertools.product``, multiplying
one CPT entry per node.
"""
from __future__ import annotations

import itertools

import numpy as np


def enumerate_joint(net) -> tuple[list[str], np.ndarray]:
    """The full joint by brute-force enumeration: (node names, array with one axis per node)."""
    names = list(net.variables)
    cards = [net.variables[n].card for n in names]
    pos = {n: i for i, n in enumerate(names)}
    plan = [(net.cpts[n].table, [pos[p.name] for p in net.cpts[n].parents], pos[n]) for n in names]
    joint = np.empty(cards)
    for assignment in itertools.product(*(range(c) for c in cards)):
        p = 1.0
        for table, parents, own in plan:
            p *= table[tuple(assignment[a] for a in parents) + (assignment[own],)]
            if p == 0.0:
                break
        joint[assignment] = p
    return names, joint


def posterior(names, joint, query, evidence) -> np.ndarray:
    """P(query | evidence) from an enumerated joint.

    ``query`` is a name or a list of names; evidence maps names to a state
    index or a likelihood vector. Returns None when the evidence has
    probability zero.
    """
    weighted = joint
    for name, value in evidence.items():
        axis = names.index(name)
        lik = np.zeros(joint.shape[axis])
        if isinstance(value, (int, np.integer)):
            lik[value] = 1.0
        else:
            lik[:] = value
        shape = [1] * joint.ndim
        shape[axis] = -1
        weighted = weighted * lik.reshape(shape)
    qs = [query] if isinstance(query, str) else list(query)
    axes = [names.index(q) for q in qs]
    keep = weighted.sum(axis=tuple(a for a in range(joint.ndim) if a not in axes))
    # the summed array has the kept axes in ascending order; put them in query order
    keep = np.transpose(keep, np.argsort(np.argsort(axes)))
    z = keep.sum()
    if z == 0.0:
        return None
    return keep / z


class DenseFilter:
    """The forward filter in plain numpy on the dense views of a DynamicNetwork.

    N x N transitions from ``model.dense_transition`` (scipy's expm for the
    chains), likelihoods over the whole state, and the slice rule for
    transient variables written out densely: readings on a transient's child
    in one slice share one draw of the transient.
    """

    def __init__(self, model):
        self.model = model
        self.p = model.prior()
        self.t = None
        self.s = None
        self.last = {}
        self.slice_lik = {v: np.ones(model.slice.variables[v].card) for v in model.transient}
        self.log_evidence = 0.0

    def _transient_factor(self, var, lik_v):
        cpt = self.model.slice.cpts[var]
        table = cpt.table.reshape(-1, cpt.variable.card)
        g_old = table @ self.slice_lik[var]
        g_new = table @ (self.slice_lik[var] * lik_v)
        ratio = np.divide(g_new, g_old, out=np.zeros_like(g_new), where=g_old > 0)
        return self._over_state(ratio, [p.name for p in cpt.parents])

    def _over_state(self, vec, names):
        m = self.model
        shape = [m.shape[m.axis[n]] for n in names]
        arr = vec.reshape(shape)
        order = np.argsort([m.axis[n] for n in names])
        full = [1] * len(m.shape)
        for n in names:
            full[m.axis[n]] = m.shape[m.axis[n]]
        return np.broadcast_to(np.transpose(arr, order).reshape(full), m.shape).ravel()

    def step(self, t, s, channel=None, value=None, scores=None):
        m = self.model
        if self.t is None:
            self.t, self.s = t, s
        dt, ds = t - self.t, s - self.s
        if dt > 0 or ds > 0:
            self.p = self.p @ m.dense_transition(dt, ds)
            self.t, self.s = t, s
            for v in self.slice_lik:
                self.slice_lik[v] = np.ones_like(self.slice_lik[v])
        self.log_evidence = 0.0
        if channel is None:
            return
        ch = m.channels[channel]
        power = 1.0
        if ch.decorrelation > 0 and channel in self.last:
            power = 1.0 - np.exp(-(t - self.last[channel]) / ch.decorrelation)
        parents = m.slice.parents(ch.node) if ch.node not in m.axis else ()
        if len(parents) == 1 and parents[0] in m.transient:
            var = parents[0]
            table = m.slice.cpts[ch.node].table
            k = table.shape[-1]
            lam = np.eye(k)[value] if scores is None else np.asarray(scores, dtype=float)
            lik_v = ((1 - ch.outlier) * (table @ lam) + ch.outlier * lam.mean()) ** power
            factor = self._transient_factor(var, lik_v)
            self.slice_lik[var] = self.slice_lik[var] * lik_v
        else:
            factor = m.dense_likelihood(channel, value, scores, power=power)
        z = float(self.p @ factor)
        self.p = self.p * factor / z
        self.log_evidence = np.log(z)
        self.last[channel] = t

    def marginals(self):
        m = self.model
        out = {v: m.marginal(v, self.p) for v in m.persistent}
        for v in m.transient:
            cpt = m.slice.cpts[v]
            table = cpt.table.reshape(-1, cpt.variable.card)
            g = table @ self.slice_lik[v]
            names = [p.name for p in cpt.parents]
            joint = self.p.reshape(m.shape)
            axes = [m.axis[n] for n in names]
            pa = joint.sum(axis=tuple(i for i in range(len(m.shape)) if i not in axes))
            pa = np.transpose(pa, np.argsort(np.argsort(axes))).ravel()
            w = np.divide(pa, g, out=np.zeros_like(pa), where=g > 0)
            post = (w @ table) * self.slice_lik[v]
            out[v] = post / post.sum()
        return out

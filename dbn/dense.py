"""A forward filter in plain numpy on the dense views of a DynamicNetwork.

It is the slow, obvious reference that the compiled filter is checked
against (and the dense peer of the benchmarks): N x N transitions from
``model.dense_transition`` (scipy's expm for the chains), likelihoods over the
whole state from ``model.dense_likelihood``, and the slice rule for transient
variables written out densely.
"""
from __future__ import annotations

from collections.abc import Sequence

import numpy as np


class DenseFilter:
    """The dense forward filter: ``step`` and ``marginals`` as on :class:`~dbn.dynamic.ForwardFilter`.

    Readings on a transient's child in one slice share one draw of the
    transient.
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

    def step(self, t: float, s: float, channel: str | None = None, value: str | int | None = None,
             scores: Sequence[float] | np.ndarray | None = None) -> None:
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
        if channel in self.last:
            power = ch.power(t - self.last[channel][0], s - self.last[channel][1])
        parents = m.slice.parents(ch.node) if ch.node not in m.axis else ()
        if len(parents) == 1 and parents[0] in m.transient:
            var = parents[0]
            table = m.slice.cpts[ch.node].table
            k = table.shape[-1]
            obs, vec = m.observation_vector(channel, value, scores)
            lam = np.eye(k)[obs] if vec is None else vec
            lik_v = ((1 - ch.outlier) * (table @ lam) + ch.outlier * lam.mean()) ** power
            factor = self._transient_factor(var, lik_v)
            self.slice_lik[var] = self.slice_lik[var] * lik_v
        else:
            factor = m.dense_likelihood(channel, value, scores, power=power)
        z = float(self.p @ factor)
        self.p = self.p * factor / z
        self.log_evidence = np.log(z)
        self.last[channel] = (t, s)

    def marginals(self) -> dict[str, np.ndarray]:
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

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
            self.p = self.p @ m.dense_transition(dt, ds, (self.t, t))
            self.t, self.s = t, s
            for v in self.slice_lik:
                self.slice_lik[v] = np.ones_like(self.slice_lik[v])
        self.log_evidence = 0.0
        self.factor = np.ones(m.size)  # the last reading's factor over the state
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
        self.factor = factor
        self.log_evidence = np.log(z)
        self.last[channel] = (t, s)

    def marginals(self) -> dict[str, np.ndarray]:
        return _marginals(self.model, self.p, self.slice_lik)


def _marginals(m, p: np.ndarray, slice_lik: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Every variable's marginal for the belief ``p`` and the transients' slice likelihoods."""
    out = {v: m.marginal(v, p) for v in m.persistent}
    for v in m.transient:
        cpt = m.slice.cpts[v]
        table = cpt.table.reshape(-1, cpt.variable.card)
        g = table @ slice_lik[v]
        names = [q.name for q in cpt.parents]
        joint = p.reshape(m.shape)
        axes = [m.axis[n] for n in names]
        pa = joint.sum(axis=tuple(i for i in range(len(m.shape)) if i not in axes))
        pa = np.transpose(pa, np.argsort(np.argsort(axes))).ravel()
        w = np.divide(pa, g, out=np.zeros_like(pa), where=g > 0)
        post = (w @ table) * slice_lik[v]
        out[v] = post / post.sum()
    return out


def dense_smooth(model, events: Sequence[tuple]) -> list[dict[str, np.ndarray]]:
    """Forward-backward on the dense views: every event's marginals given every event.

    ``events`` are ``(t, s, channel, value, scores)`` tuples in order, as
    :meth:`DenseFilter.step` takes them (all of them valid). The backward
    message runs through the same dense N x N transitions and reading
    factors as the forward pass; a transient's marginal takes the likelihood
    of every reading of its slice.
    """
    f = DenseFilter(model)
    alphas, factors, moves, slices, liks = [], [], [], [], []
    for t, s, channel, value, scores in events:
        t0 = f.t
        dt, ds = (0.0, 0.0) if t0 is None else (t - t0, s - f.s)
        if not liks or dt > 0 or ds > 0:
            liks.append(None)
        f.step(t, s, channel, value, scores)
        moves.append(model.dense_transition(dt, ds, (t0, t)) if dt > 0 or ds > 0 else None)
        factors.append(f.factor)
        alphas.append(f.p.copy())
        slices.append(len(liks) - 1)
        liks[-1] = {v: lik.copy() for v, lik in f.slice_lik.items()}  # the slice's, as it grows
    beta = np.ones(model.size)
    out = [None] * len(alphas)
    for e in range(len(alphas) - 1, -1, -1):
        g = alphas[e] * beta
        out[e] = _marginals(model, g / g.sum(), liks[slices[e]])
        beta = factors[e] * beta
        if moves[e] is not None:
            beta = moves[e] @ beta
        beta = beta / beta.sum()
    return out

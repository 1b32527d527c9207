"""Compiled kernels of the smoother: the filter's transitions transposed, and forward-backward over a span.

The forward filter applies ``p <- p K`` with K the product of one factored
kernel per persistent variable, in topological order. The backward message of
the smoother needs ``b <- K b``: the same kernels, transposed, in the reverse
order (:func:`predict_t`), so that no N x N matrix is ever formed. A
reading's factor is applied to the message by the filter's own ``update``
on a copy of the state as the filter had it before that reading, so that the
tempering, the outlier floor, the transients' slice likelihoods, the
normalisation and the flushing are exactly the filter's.
"""
import math

import numpy as np

from ._filter_kernels import (CH_W, FLOOR, I_BELIEF, I_CH, I_LCUR, I_N, I_NOPS, I_OPS, OK, OP_RELAX, OP_W, REJECT_ZERO,
                              S_LOGEV, S_S, S_STARTED, S_T, apply_matrix, chain_kernels, copy_into, marginals, op_hazard,
                              op_time, step, update)
from ._numba import jit


@jit
def relax_t(p, outer, k, inner, stay, move, mf, tab, ncfg, full, m):
    """The transpose of ``relax``: p[o, x, i] <- stay p[o, x, i] + move sum_x' C[cfg(o, i), x'] p[o, x', i]."""
    mv = m[:inner]
    for o in range(outer):
        mv[:] = 0.0
        for x in range(k):
            j = (o * k + x) * inner
            row = p[j:j + inner]
            if ncfg == 1:
                c = mf[tab + x]
                for i in range(inner):
                    mv[i] += c * row[i]
            else:
                target = mf[full + j:full + j + inner]
                for i in range(inner):
                    mv[i] += target[i] * row[i]
        for x in range(k):
            row = p[(o * k + x) * inner:(o * k + x + 1) * inner]
            for i in range(inner):
                row[i] = stay * row[i] + move * mv[i]


@jit
def apply_chain_t(mi, r, p, work, kmat):
    """The transpose of ``apply_chain``: p[o, :, i] <- K_cfg(o, i) p[o, :, i]."""
    k = mi[r + 1]
    outer = mi[r + 2]
    inner = mi[r + 3]
    ncfg = mi[r + 4]
    codes = mi[r + 5]
    base = mi[r + 6] + 1
    if ncfg == 1:
        apply_matrix(p, outer, k, inner, kmat[base:base + k, :k].T, work)
    elif mi[r + 9] == 1:
        for o in range(outer):
            at = base + mi[codes + o] * k
            apply_matrix(p[o * k * inner:(o + 1) * k * inner], 1, k, inner, kmat[at:at + k, :k].T, work)
    else:
        for o in range(outer):
            for i in range(inner):
                at = base + mi[codes + o * inner + i] * k
                for x in range(k):
                    acc = 0.0
                    for xn in range(k):
                        acc += kmat[at + x, xn] * p[(o * k + xn) * inner + i]
                    work[x] = acc
                for x in range(k):
                    p[(o * k + x) * inner + i] = work[x]


@jit
def predict_t(mi, mf, p, t0, t1, ds, work, kmat):
    """``p <- K p`` for the transition from ``t0`` to ``t1`` over ``ds``: every variable's kernel
    transposed, in reverse order."""
    for op in range(mi[I_NOPS] - 1, -1, -1):
        r = mi[I_OPS] + op * OP_W
        if mi[r] == OP_RELAX:
            h = op_hazard(mi, mf, r, t0, t1, ds)
            if h == 0.0:
                continue
            relax_t(p, mi[r + 2], mi[r + 1], mi[r + 3], math.exp(-h), -math.expm1(-h), mf, mi[r + 6], mi[r + 4],
                    mi[r + 7], work)
            continue
        tt = op_time(mi, mf, r, t0, t1) if mi[r + 8] == 0 else ds
        if tt <= 0.0:
            continue
        chain_kernels(mi, mf, r, tt, kmat)
        apply_chain_t(mi, r, p, work, kmat)


@jit
def forward(mi, mf, state, times, odometer, channels, obs, soft_rows, soft, lo, hi, every, checkpoints,
            work, kmat, scratch):
    """Filter events [lo, hi), keeping the state before every ``every``-th of them in ``checkpoints``."""
    for e in range(lo, hi):
        if (e - lo) % every == 0:
            checkpoints[(e - lo) // every, :] = state
        row = soft_rows[e]
        step(mi, mf, state, times[e], odometer[e], channels[e], obs[e], soft[row] if row >= 0 else soft[0],
             work, kmat, scratch)


@jit
def smooth_span(mi, mf, state, times, odometer, channels, obs, soft_rows, soft, lo, mid, hi, beta, aux, alpha,
                keep, kept, work, kmat, scratch, temp, out, logev, status, moved, rowpost):
    """Forward-backward over events [lo, hi) from ``state`` (the filter's state before event lo).

    Forward: every event is filtered as ``run`` does, its status and log-evidence are recorded as
    ``run`` records them, and
    so are the state's slots before it (``aux[e - lo]``; ``aux[hi - lo]``: after the last) and its
    belief after it (``alpha[e - lo]``); ``kept`` gets the state after event ``keep``. Backward:
    ``beta`` holds the backward message after event ``hi - 1`` (ones at the end of what is known) and
    leaves holding it before event ``lo``. For each accepted event in [lo, mid), ``out[e]`` gets the
    marginals of the belief given every reading of [lo, hi) and beyond (``beta``); ``moved[e]`` is 1
    where an accepted event opened a slice (the first event, or time or odometer moved on). Unless
    ``rowpost`` is empty, an accepted reading of a channel whose node has persistent parents also
    gets the posterior of its table's rows in ``rowpost[e]``.
    """
    n = mi[I_N]
    b0 = mi[I_BELIEF]
    for e in range(lo, hi):
        copy_into(aux[e - lo], state[:b0])
        row = soft_rows[e]
        st = step(mi, mf, state, times[e], odometer[e], channels[e], obs[e], soft[row] if row >= 0 else soft[0],
                  work, kmat, scratch)
        status[e] = st
        logev[e] = state[S_LOGEV] if st == OK else (-np.inf if st == REJECT_ZERO else np.nan)
        copy_into(alpha[e - lo], state[b0:b0 + n])
        if e == keep:
            copy_into(kept, state)
    copy_into(aux[hi - lo], state[:b0])
    g = temp[b0:b0 + n]
    for e in range(hi - 1, lo - 1, -1):
        moved[e] = 0
        if status[e] != OK:
            continue
        if e < mid:
            z = 0.0
            for j in range(n):
                v = alpha[e - lo, j] * beta[j]
                g[j] = v
                z += v
            if not z > 0.0:  # the future is impossible under a flushed message: fall back on the filter's
                for j in range(n):
                    g[j] = alpha[e - lo, j]
                z = 1.0
            inv = 1.0 / z
            for j in range(n):
                v = g[j] * inv
                g[j] = v if v >= FLOOR else 0.0
            temp[:b0] = aux[e - lo + 1]
            marginals(mi, mf, temp, out[e], work)
            c = channels[e]
            if rowpost.shape[0] > 0 and c >= 0 and mi[mi[I_CH] + c * CH_W + 4] < 0:
                r = mi[I_CH] + c * CH_W
                rp = rowpost[e]
                rp[:] = 0.0
                codes = mi[mi[r + 2]:mi[r + 2] + n]
                for j in range(n):
                    rp[codes[j]] += g[j]
        # the backward message through event e: its reading's factor, then the transposed transition
        temp[:b0] = aux[e - lo]
        t0 = temp[S_T]
        dt = 0.0
        ds = 0.0
        if temp[S_STARTED] == 0.0:
            moved[e] = 1
            temp[S_STARTED] = 1.0
        else:
            dt = times[e] - temp[S_T]
            ds = odometer[e] - temp[S_S]
            if dt > 0.0 or ds > 0.0:
                moved[e] = 1
                for j in range(mi[I_LCUR], b0):
                    temp[j] = 1.0
        temp[S_T] = times[e]
        temp[S_S] = odometer[e]
        if channels[e] >= 0:
            for j in range(n):
                g[j] = beta[j]
            row = soft_rows[e]
            if update(mi, mf, temp, channels[e], obs[e], soft[row] if row >= 0 else soft[0], times[e],
                      work) == -np.inf:
                for j in range(n):
                    g[j] = 1.0
            for j in range(n):
                beta[j] = g[j]
        if dt > 0.0 or ds > 0.0:
            predict_t(mi, mf, beta, t0, times[e], ds, work, kmat)

"""Compiled kernels of the smoother: the filter's transitions transposed, and forward-backward over a span.

The forward filter applies ``p <- p K`` with K the product of one factored
kernel per persistent variable, in topological order. The backward message of
the smoother needs ``b <- K b``: the same kernels, transposed, in the reverse
order (:func:`predict_t`), so that no N x N matrix is ever formed. A
reading's factor is applied to the message by the filter's own ``update``
on a copy of the state as the filter had it before that reading, so that the
tempering, the outlier floor, the transients' slice likelihoods, the
normalisation and the flushing are exactly the filter's.

The same transposed kernels give the message of readings that are taken
before the slices they describe (a camera's frames of the road ahead):
:func:`ahead_tail` and :func:`ahead_head` compute it on the sub-model that
carries it (``dbn.dynamic.Ahead``) and :func:`weigh` weighs the filter's
belief with it.
"""
import math

import numpy as np

from ._filter_kernels import (AX_W, CH_W, FLOOR, I_AX, I_BELIEF, I_CH, I_LCUR, I_N, I_NAX, I_NCH, I_NOPS, I_OPS, OK,
                              OP_RELAX, OP_W, REJECT_ZERO, S_CH, S_LOGEV, S_S, S_STARTED, S_T, apply_matrix,
                              apply_matrix4, chain_kernels, copy_into, channel_likelihood, marginals, op_hazard,
                              op_time, scale_runs, stay_move, step, sum8, update)
from ._numba import jit


@jit
def relax_t(p, outer, k, inner, stay, move, mf, tab, ncfg, full, m):
    """The transpose of ``relax``: p[o, x, i] <- stay p[o, x, i] + move sum_x' C[cfg(o, i), x'] p[o, x', i].

    Two and three states over a long inner run take loops that vectorise (as ``relax`` does); a short
    run takes a scalar loop over its columns, without a scratch row."""
    n = outer * k * inner
    if inner >= 8 and (k == 2 or k == 3):
        if k == 2:
            relax2_t(p, outer, inner, stay, move, mf[full:full + n] if ncfg > 1 else mf[tab:tab + 2], ncfg > 1)
        else:
            relax3_t(p, outer, inner, stay, move, mf[full:full + n] if ncfg > 1 else mf[tab:tab + 3], ncfg > 1)
        return
    if inner < 8:
        if k == 2 and ncfg == 1:
            relax_short2_t(p, outer, inner, stay, move * mf[tab], move * mf[tab + 1])
            return
        if k == 3 and ncfg == 1:
            relax_short3_t(p, outer, inner, stay, move * mf[tab], move * mf[tab + 1], move * mf[tab + 2])
            return
        for o in range(outer):
            for i in range(inner):
                dot = 0.0
                for x in range(k):
                    j = (o * k + x) * inner + i
                    dot += (mf[full + j] if ncfg > 1 else mf[tab + x]) * p[j]
                dot *= move
                for x in range(k):
                    j = (o * k + x) * inner + i
                    p[j] = stay * p[j] + dot
        return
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
def relax_short2_t(p, outer, inner, stay, c0, c1):
    """``relax_t`` for two states, one target (``move`` times it in c0, c1) and a short inner run."""
    if inner == 1:
        for o in range(outer):
            a0 = p[2 * o]
            a1 = p[2 * o + 1]
            dot = c0 * a0 + c1 * a1
            p[2 * o] = stay * a0 + dot
            p[2 * o + 1] = stay * a1 + dot
        return
    for o in range(outer):
        base = o * 2 * inner
        for i in range(inner):
            a0 = p[base + i]
            a1 = p[base + inner + i]
            dot = c0 * a0 + c1 * a1
            p[base + i] = stay * a0 + dot
            p[base + inner + i] = stay * a1 + dot


@jit
def relax_short3_t(p, outer, inner, stay, c0, c1, c2):
    """``relax_short2_t`` for three states."""
    for o in range(outer):
        base = o * 3 * inner
        for i in range(inner):
            a0 = p[base + i]
            a1 = p[base + inner + i]
            a2 = p[base + 2 * inner + i]
            dot = c0 * a0 + c1 * a1 + c2 * a2
            p[base + i] = stay * a0 + dot
            p[base + inner + i] = stay * a1 + dot
            p[base + 2 * inner + i] = stay * a2 + dot


@jit
def relax2_t(p, outer, inner, stay, move, target, per_entry):
    """``relax_t`` for two states and a long inner run: the target as two numbers, or per entry (laid out
    like the state)."""
    c0 = target[0]
    c1 = target[1]
    for o in range(outer):
        j = o * 2 * inner
        r0 = p[j:j + inner]
        r1 = p[j + inner:j + 2 * inner]
        if per_entry:
            t0 = target[j:j + inner]
            t1 = target[j + inner:j + 2 * inner]
            for i in range(inner):
                a0 = r0[i]
                a1 = r1[i]
                dot = move * (t0[i] * a0 + t1[i] * a1)
                r0[i] = stay * a0 + dot
                r1[i] = stay * a1 + dot
        else:
            for i in range(inner):
                a0 = r0[i]
                a1 = r1[i]
                dot = move * (c0 * a0 + c1 * a1)
                r0[i] = stay * a0 + dot
                r1[i] = stay * a1 + dot


@jit
def relax3_t(p, outer, inner, stay, move, target, per_entry):
    """``relax2_t`` for three states."""
    c0 = target[0]
    c1 = target[1]
    c2 = target[2]
    for o in range(outer):
        j = o * 3 * inner
        r0 = p[j:j + inner]
        r1 = p[j + inner:j + 2 * inner]
        r2 = p[j + 2 * inner:j + 3 * inner]
        if per_entry:
            t0 = target[j:j + inner]
            t1 = target[j + inner:j + 2 * inner]
            t2 = target[j + 2 * inner:j + 3 * inner]
            for i in range(inner):
                a0 = r0[i]
                a1 = r1[i]
                a2 = r2[i]
                dot = move * (t0[i] * a0 + t1[i] * a1 + t2[i] * a2)
                r0[i] = stay * a0 + dot
                r1[i] = stay * a1 + dot
                r2[i] = stay * a2 + dot
        else:
            for i in range(inner):
                a0 = r0[i]
                a1 = r1[i]
                a2 = r2[i]
                dot = move * (c0 * a0 + c1 * a1 + c2 * a2)
                r0[i] = stay * a0 + dot
                r1[i] = stay * a1 + dot
                r2[i] = stay * a2 + dot


@jit
def apply_chain_t(mi, r, p, work, kmat, base):
    """The transpose of ``apply_chain``: p[o, :, i] <- K_cfg(o, i) p[o, :, i]."""
    k = mi[r + 1]
    outer = mi[r + 2]
    inner = mi[r + 3]
    ncfg = mi[r + 4]
    codes = mi[r + 5]
    if k == 4 and (ncfg == 1 or mi[r + 9] == 1):
        apply_matrix4(p, outer, inner, kmat, base, mi, codes if ncfg > 1 else -1, True)
    elif ncfg == 1:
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
            stay, move = stay_move(h)
            relax_t(p, mi[r + 2], mi[r + 1], mi[r + 3], stay, move, mf, mi[r + 6], mi[r + 4],
                    mi[r + 7], work)
            continue
        tt = op_time(mi, mf, r, t0, t1) if mi[r + 8] == 0 else ds
        if tt <= 0.0:
            continue
        apply_chain_t(mi, r, p, work, kmat, chain_kernels(mi, mf, r, tt, kmat))


@jit(sums=True)
def product_sum(a, b, out):
    """``out`` <- a b entrywise (non-negative entries); returns the sum of ``out``."""
    z = 0.0
    for j in range(out.shape[0]):
        v = a[j] * b[j]
        out[j] = v
        z += v
    return z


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
            z = product_sum(alpha[e - lo], beta, g)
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


@jit
def _factor(ami, amf, astate, obs, soft, t, lik, beta):
    """The ahead model's reading factor (its one channel, tempered by the slots in ``astate``) multiplied
    into ``beta`` as the filter's ``update`` multiplies it, without the normalisation: the message's
    scale is free, and every factor is at most 1 (``ahead_problem``) and, with an outlier floor, far
    from 0, so that the ``AHEAD_SCALE`` readings between two rescalings cannot underflow."""
    channel_likelihood(ami, amf, astate, 0, obs, soft, t, lik)
    r = ami[I_CH]
    scale_runs(beta, lik, ami, ami[r + 7], ami[r + 6])


@jit
def _rescale(beta):
    """``beta`` scaled to a largest entry of 1 (all ones if it has none above 0)."""
    top = max8(beta)
    if not (top > 0.0 and top < np.inf):
        for j in range(beta.shape[0]):
            beta[j] = 1.0
        return
    inv = 1.0 / top
    for j in range(beta.shape[0]):
        beta[j] *= inv


#: Readings between two rescalings of a message ahead: with an outlier probability of at least 1e-9 every
#: factor is at least 1e-10, so that 8 of them stay far above the smallest float64.
AHEAD_SCALE = 8


@jit
def _reading_factor(ami, amf, astate, t, odo, t_prev, odo_prev, obs, soft, awork, beta):
    """A reading ahead's factor multiplied into ``beta`` (:func:`_factor`): its slice at time ``t`` and
    odometer ``odo``, tempered against the channel's reading before it at ``t_prev``, ``odo_prev``."""
    astate[S_T] = t
    astate[S_S] = odo
    astate[S_STARTED] = 1.0
    astate[S_CH] = t_prev
    astate[S_CH + ami[I_NCH]] = odo_prev
    _factor(ami, amf, astate, obs, soft, t, awork, beta)


@jit
def _kept_factor(ami, amf, astate, t, odo, t_prev, odo_prev, obs, soft, beta, liks, keys, e):
    """:func:`_reading_factor` of reading e, with its likelihood kept in ``liks[e]`` and the slice it was
    computed for in ``keys[e]`` (t, odo, t_prev, odo_prev; NaN: none yet): for the same slice again it is
    taken as it was, since a reading's tempered likelihood depends on nothing else (``e`` indexes the
    readings, as in ``obs``)."""
    k = keys[e]
    lik = liks[e]
    if not (k[0] == t and k[1] == odo and k[2] == t_prev and k[3] == odo_prev):
        astate[S_T] = t
        astate[S_S] = odo
        astate[S_STARTED] = 1.0
        astate[S_CH] = t_prev
        astate[S_CH + ami[I_NCH]] = odo_prev
        channel_likelihood(ami, amf, astate, 0, obs, soft, t, lik)
        k[0] = t
        k[1] = odo
        k[2] = t_prev
        k[3] = odo_prev
    r = ami[I_CH]
    scale_runs(beta, lik, ami, ami[r + 7], ami[r + 6])


@jit
def ahead_tail(state, ami, amf, astate, due, tau, obs, rows, soft, lo, hi, top, store, awork, akmat, liks, keys):
    """``store[j - lo]`` <- for j in [lo, top) (``top`` at most hi - 1: all of [lo, hi)): the message at
    reading j's slice of readings j+1..hi-1, which fall due at later slices than ``state``'s; the rows
    from ``top`` on are kept as they are and the new ones computed from row ``top``'s.

    Reading j's slice is at odometer ``max(due[j], s)`` and time ``max(tau[j], t)``, s and t the state's
    odometer and time (``due`` and ``tau`` nondecreasing); ``obs``, ``rows`` and
    ``soft`` give its state or likelihood as ``run`` takes them. Computed on the ahead model (``ami``,
    ``amf``; ``astate`` a state array of it to work in, ``awork``, ``akmat`` its buffers), the last
    reading first: its factor as the filter's ``update`` applies it (tempered against the reading
    before it), then the transition back to that reading's slice, transposed. ``store[j - lo]`` does
    not depend on the state's time and odometer where ``tau[j]`` and ``due[j]`` are at least them
    (:func:`tail_top`), and a row computed from a kept one is the one computed from scratch. Reading j's
    tempered likelihood is kept in ``liks[j]`` for the slice it was computed for (``keys[j]``,
    :func:`_kept_factor`), so that a tail computed again takes it as it was where the slice stands.
    """
    ba = ami[I_BELIEF]
    beta = astate[ba:ba + ami[I_N]]
    if top >= hi - 1:
        top = hi - 1
        beta[:] = 1.0
        copy_into(store[hi - 1 - lo], beta)
    else:
        copy_into(beta, store[top - lo])
    now_t = state[S_T]
    now_s = state[S_S]
    for e in range(top, lo, -1):
        te = max(tau[e], now_t)
        tp = max(tau[e - 1], now_t)
        de = max(due[e], now_s)
        dp = max(due[e - 1], now_s)
        row = rows[e]
        _kept_factor(ami, amf, astate, te, de, tp, dp, obs[e], soft[row] if row >= 0 else soft[0], beta, liks, keys, e)
        if te > tp or de > dp:
            predict_t(ami, amf, beta, tp, te, de - dp, awork, akmat)
        if (hi - e) % AHEAD_SCALE == 0:
            _rescale(beta)
        copy_into(store[e - 1 - lo], beta)


@jit
def tail_top(state, due, tau, a, b, past):
    """For a tail that :func:`ahead_tail` computed for readings from at most ``a`` to ``b`` (still the
    same readings; ``past``: every time of theirs had been passed when it was computed): the first
    reading from ``a`` on whose row is what :func:`ahead_tail` would compute now, at ``state``'s time
    and odometer, from which on all are; ``b`` if none is.

    A row depends on the state's odometer and time only through the readings whose odometer or time
    the state has overtaken: their slices sit at the state's. No odometer of the readings from ``a`` on
    has been (else every row is refused, ``b``); the rows of readings whose times have not been passed
    stand (nor had they been passed when computed: time only grows). If every time had already been
    passed when the tail was computed, every row stands: each slice sat at the state's time, and a tail
    holds only the differences between its slices' times, all zero whatever that time is (a vehicle
    that slowed down or stopped short of the road its frames show)."""
    if state[S_S] > due[a]:
        return b
    if past:
        return a
    m = a
    while m < b and tau[m] < state[S_T]:
        m += 1
    return m


@jit
def ahead_head(mi, state, ami, amf, astate, c, due, tau, obs, rows, soft, lo, tail, awork, akmat):
    """``astate``'s belief <- the message at ``state``'s slice of readings lo.. (``tail``: their
    :func:`ahead_tail` message at reading lo's slice): reading lo's factor, tempered against channel
    ``c``'s latest reading in ``state`` (of the model of ``mi``), then the transition back to the
    state's slice. Not rescaled: its entries are at most 1 and at least a product of at most
    ``AHEAD_SCALE`` factors, and its users (:func:`weigh`, ``message_ahead``) take it at any scale."""
    ba = ami[I_BELIEF]
    beta = astate[ba:ba + ami[I_N]]
    copy_into(beta, tail)
    now_t = state[S_T]
    now_s = state[S_S]
    te = max(tau[lo], now_t)
    row = rows[lo]
    _reading_factor(ami, amf, astate, te, max(due[lo], now_s), state[S_CH + c], state[S_CH + mi[I_NCH] + c],
                    obs[lo], soft[row] if row >= 0 else soft[0], awork, beta)
    if te > now_t or due[lo] > now_s:  # (a reading due before the state's odometer is taken at it)
        predict_t(ami, amf, beta, now_t, te, max(due[lo] - now_s, 0.0), awork, akmat)


@jit
def ahead_row(mi, mf, state, ami, amf, astate, c, due, tau, obs, rows, soft, lo, tail, awork, akmat, code, run, out,
              temp, work):
    """``out`` <- the marginals of ``state``'s belief given also readings lo.. ahead (``tail``: their
    :func:`ahead_tail` message at reading lo's slice): :func:`ahead_head`, then :func:`weigh`."""
    ahead_head(mi, state, ami, amf, astate, c, due, tau, obs, rows, soft, lo, tail, awork, akmat)
    ba = ami[I_BELIEF]
    weigh(mi, mf, state, astate[ba:ba + ami[I_N]], code, run, out, temp, work)


@jit
def max8(v):
    """The largest of ``v``'s entries and 0 (as ``max`` compares: a NaN is passed over), in eight chains
    of comparisons."""
    m = v.shape[0]
    m8 = m - m % 8
    t0 = t1 = t2 = t3 = t4 = t5 = t6 = t7 = 0.0
    for i in range(0, m8, 8):
        t0 = max(t0, v[i])
        t1 = max(t1, v[i + 1])
        t2 = max(t2, v[i + 2])
        t3 = max(t3, v[i + 3])
        t4 = max(t4, v[i + 4])
        t5 = max(t5, v[i + 5])
        t6 = max(t6, v[i + 6])
        t7 = max(t7, v[i + 7])
    for i in range(m8, m):
        t0 = max(t0, v[i])
    return max(max(max(t0, t1), max(t2, t3)), max(max(t4, t5), max(t6, t7)))


#: The least total of a weighed belief whose marginals are taken before it is normalised: far above the
#: subnormal numbers, where the sums of the marginals would lose digits.
TINY = 1e-250
#: 2^600 (about 4e180): a message whose weighed total is below TINY, times it, is far from both ends of the
#: floating-point range.
UP = 2.0 ** 600


@jit
def weigh(mi, mf, state, beta, code, run, out, temp, work):
    """``out`` <- the marginals of the belief in ``state`` weighed by the ahead model's message ``beta``
    (``code[j]``: the ahead model's state of the full state's entry j, consecutive over each ``run``
    entries; ``temp``: a full state array).

    The weighed belief is not normalised before its marginals are taken: a state axis's marginal is a
    sum of its entries, so each is divided by their total afterwards, and a transient's marginal is
    normalised by ``marginals`` itself; the two passes of a normalisation are saved."""
    n = mi[I_N]
    b0 = mi[I_BELIEF]
    copy_into(temp[:b0], state[:b0])
    g = temp[b0:b0 + n]
    p = state[b0:b0 + n]
    for q in range(0, n, run):  # through views of each run, so that the loop vectorises
        b = beta[code[q]:code[q] + run]
        gq = g[q:q + run]
        pq = p[q:q + run]
        for i in range(run):
            gq[i] = pq[i] * b[i]
    marginals(mi, mf, temp, out, work)
    first = mi[I_AX]
    z = 0.0
    for x in range(mi[first]):
        z += out[mi[first + 3] + x]
    if not z > TINY:  # a message that the belief barely meets: normalised first
        if not z > 0.0:  # or cannot meet (flushed to zero): the filter's own belief
            marginals(mi, mf, state, out, work)
            return
        for q in range(0, n, run):  # weighed again by the message times a power of two (exact), so that no
            b = beta[code[q]:code[q] + run]  # product underflows and the total has a finite inverse
            gq = g[q:q + run]
            pq = p[q:q + run]
            for i in range(run):
                gq[i] = pq[i] * (b[i] * UP)
        inv = 1.0 / sum8(g)
        for j in range(n):
            g[j] *= inv
        marginals(mi, mf, temp, out, work)
        return
    inv = 1.0 / z
    for a in range(mi[I_NAX]):
        r = first + a * AX_W
        for x in range(mi[r]):
            out[mi[r + 3] + x] *= inv


@jit
def run_ahead(mi, mf, state, times, odometer, channels, obs, soft_rows, soft, work, kmat, scratch, out, logev, status,
              want, ami, amf, astate, code, run, c, due, tau, q_obs, q_rows, lo, hi, store, temp, awork, akmat, liks,
              keys):
    """The batch kernel (``run``), where after event e the readings lo[e]..hi[e]-1 of channel ``c``
    wait for later slices: its marginals are those given them too (:func:`ahead_tail`,
    :func:`ahead_row`). The tail messages are kept while the last reading stays the same, and computed
    again only from the first of them that still stands (:func:`tail_top`; ``store``: a row for each
    reading an event waits for, at most), and each reading's likelihood is kept for its slice (``liks``,
    ``keys``: a row for each reading, as :func:`ahead_tail` takes them)."""
    c_lo = 0
    c_hi = -1  # no tail kept
    c_past = False
    for e in range(times.shape[0]):
        row = soft_rows[e]
        vec = soft[row] if row >= 0 else soft[0]
        st = step(mi, mf, state, times[e], odometer[e], channels[e], obs[e], vec, work, kmat, scratch)
        status[e] = st
        logev[e] = state[S_LOGEV] if st == OK else (-np.inf if st == REJECT_ZERO else np.nan)
        if not want[e]:
            continue
        a, b = lo[e], hi[e]
        if b <= a:
            marginals(mi, mf, state, out[e], work)
            continue
        top = tail_top(state, due, tau, a, b, c_past) if b == c_hi and a >= c_lo else b
        if top < b:  # rows from top on stand; those before it are computed again from top's
            if top > a:
                ahead_tail(state, ami, amf, astate, due, tau, q_obs, q_rows, soft, a, b, top, store[a - c_lo:], awork,
                           akmat, liks, keys)
        else:
            ahead_tail(state, ami, amf, astate, due, tau, q_obs, q_rows, soft, a, b, b - 1, store, awork, akmat,
                       liks, keys)
            c_lo, c_hi = a, b
            c_past = tau[b - 1] <= state[S_T]
        ahead_row(mi, mf, state, ami, amf, astate, c, due, tau, q_obs, q_rows, soft, a, store[a - c_lo], awork, akmat,
                  code, run, out[e], temp, work)


@jit
def ahead_problem(due, tau, values, rows, soft, card, lo, hi, scaled):
    """0 if readings lo..hi-1 ahead are fit (odometers and times finite and in order, states below
    ``card``, or -1 with a row of ``soft``, whose first ``card`` entries are, with ``scaled``, finite,
    non-negative and at most 1, not all zero); else 1 + the first unfit one's index."""
    for e in range(lo, hi):
        if not (math.isfinite(due[e]) and math.isfinite(tau[e])) or values[e] >= card \
                or (e > lo and (due[e] < due[e - 1] or tau[e] < tau[e - 1])):
            return e + 1
        if values[e] < 0:
            r = rows[e]
            if r < 0 or r >= soft.shape[0] or soft.shape[1] < card:
                return e + 1
            if not scaled:
                continue
            top = 0.0
            for j in range(card):
                v = soft[r, j]
                if not (v >= 0.0 and v <= 1.0):
                    return e + 1
                top = max(top, v)
            if top == 0.0:
                return e + 1
    return 0

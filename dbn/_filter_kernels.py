"""Compiled kernels of the forward filter: arrays and scalars in, arrays out.

The model arrives as two flat arrays built by :mod:`dbn.dynamic`: ``mi``
(int64) and ``mf`` (float64). ``mi`` starts with a header of the slots
``I_*``; it points at one row of ``OP_W`` ints per transition (in topological
order), ``CH_W`` per evidence channel, ``TR_W`` per transient variable
(summed out of the state, see :mod:`dbn.dynamic`) and ``AX_W`` per state
axis. The filter's state is one float64 array with the slots ``S_*`` then the
channels' last-evidence times and odometer readings, the transients' slice
likelihoods and the belief (N entries, C order over the state axes).
"""
import math

import numpy as np

from ._numba import jit

# model header slots (mi)
(I_N, I_NOPS, I_NCH, I_NTR, I_NAX, I_OPS, I_CH, I_TR, I_AX, I_NOUT, I_BELIEF, I_LCUR, I_BLOCK,
 I_BCFG, I_SUMAX, I_FREE, I_GROUP) = range(17)
HEADER = 17
# transition rows: kind, k, outer, inner, n_cfg, cfg_off (parent configuration at each
# (outer, inner) position; a chain whose parents are all outer axes: at each outer index),
# then for a relaxation: tab_off (C, n_cfg x k), full_off (C laid out like the state), -,
# rate_off (1/tau, 1/L); for a chain: kmat_row (its cached kernels: a row holding the clock
# value they are for, then n_cfg k x k matrices), gen_off (n_cfg generators), clock (0 time,
# 1 distance), per_outer (1: cfg_off is indexed by the outer index alone); last, tick_off (its
# tick in seconds, 0 for a continuous clock)
OP_W = 11
OP_RELAX, OP_CHAIN = 0, 1
# channel rows: k_obs, n_rows (of its table), code_off (its rows' code at each state entry),
# tab_off (the table, then the logarithms of its entries under the outlier floor), via (the
# transient it hangs on, or -1), f_off (outlier, decorrelation time, decorrelation length), run
# (the factor that a reading multiplies into the belief is constant over contiguous runs of this
# many entries: the last axes, on which it does not depend), and run_code_off (the factor's code
# for each run)
CH_W = 8
# transient rows: k, n_cfg, code_off, c_off, lcur_off (into state), out_off,
# then how its parents' marginal is found: from the block sums of the leading
# axis I_SUMAX (lead >= 0) or of the trailing block (lead = -1) through
# block_code_off, (lead = -3, parents the outermost axes) from the sums of the
# state's contiguous parts, whose configurations block_code_off holds, or
# (lead = -2) by a pass over the state through code_off
TR_W = 8
# axis rows: k, outer, inner, out_off, leading (1: inner >= BLOCK_MIN)
AX_W = 5
#: Axes with a shorter inner run than this are "trailing": their marginals come
#: from the summed trailing block (of I_BLOCK entries) instead of their own pass.
BLOCK_MIN = 8
# state slots
S_T, S_S, S_STARTED, S_LOGEV = range(4)
S_CH = 4

#: Belief entries below this (after normalisation) are flushed to zero, so that
#: long streams never compute on subnormal numbers.
FLOOR = 1e-200
#: The codes of a kernel that does not change with its parents (``apply_matrix4``).
_NO_CODES = np.zeros(1, np.int64)
#: Step results
OK, REJECT_TIME, REJECT_DISTANCE, REJECT_ZERO, REJECT_OVERFLOW = 0, 1, 2, 3, 4


@jit
def copy_into(dst, src):
    """``dst[:] = src`` for arrays of one length, without the shape check whose error message alone
    costs numba seconds to compile (for every caller, when the cache is empty)."""
    for i in range(dst.shape[0]):
        dst[i] = src[i]


@jit
def expm_small(q, k, t, out, tmp, term):
    """expm(Q t) of a k x k generator by uniformisation with scaling and squaring (overwrites q).

    With A = Q t / 2^s = r (P - I), r <= 0.5 and P >= 0 entrywise, expm(A) =
    e^-r sum_n r^n / n! P^n: every term is non-negative, so even the smallest
    entries come out with full relative accuracy (an eigendecomposition only
    gets them to within an absolute 1e-16, which evidence can amplify). The
    series stops when a term no longer moves the smallest positive entry;
    then the result is squared s times, its rows renormalised each time.
    """
    rate = 0.0
    for i in range(k):
        rate = max(rate, -q[i, i])
    r = rate * t
    s = 0
    if r == np.inf:  # rate * t overflows: scale t down by 2^1024 first (exact), square 1024 times more
        r = rate * (t * 2.0 ** -1024)
        s = 1024
    while r > 0.5:
        r *= 0.5
        s += 1
    if rate == 0.0:
        for i in range(k):
            for j in range(k):
                out[i, j] = 1.0 if i == j else 0.0
        return
    # P = I + Q / rate (non-negative), in place of Q; term_0 = I
    for i in range(k):
        for j in range(k):
            q[i, j] = q[i, j] / rate + (1.0 if i == j else 0.0)
            term[i, j] = 1.0 if i == j else 0.0
            out[i, j] = term[i, j]
    for n in range(1, 60):
        f = r / n
        for i in range(k):
            for j in range(k):
                acc = 0.0
                for l in range(k):
                    acc += term[i, l] * q[l, j]
                tmp[i, j] = acc * f
        biggest = 0.0
        smallest = np.inf
        for i in range(k):
            for j in range(k):
                term[i, j] = tmp[i, j]
                out[i, j] += tmp[i, j]
                biggest = max(biggest, tmp[i, j])
                if out[i, j] > 0.0:
                    smallest = min(smallest, out[i, j])
        if n >= k and biggest <= 1e-18 * smallest:
            break
    normalise_rows(out, k)
    for _ in range(s):
        for i in range(k):
            for j in range(k):
                acc = 0.0
                for l in range(k):
                    acc += out[i, l] * out[l, j]
                tmp[i, j] = acc
        for i in range(k):
            for j in range(k):
                out[i, j] = tmp[i, j]
        normalise_rows(out, k)


@jit
def normalise_rows(m, k):
    """Rows of a stochastic matrix sum to 1; restoring that keeps squaring from drifting.

    (It also stands for the factor e^-r of the series.)"""
    for i in range(k):
        tot = 0.0
        for j in range(k):
            tot += m[i, j]
        for j in range(k):
            m[i, j] /= tot


@jit
def relax(p, outer, k, inner, stay, move, mf, tab, ncfg, mi, pco, full, m):
    """p[o, x, i] <- stay p[o, x, i] + move C[cfg(o, i), x] sum_x' p[o, x', i].

    Inner loops run over contiguous slices so that they vectorise; a short
    ``inner`` takes a scalar path instead.
    """
    if inner < 8:
        if k == 2:
            relax_short2(p, outer, inner, stay, move, mf, tab, ncfg, mi, pco)
        elif k == 3:
            relax_short3(p, outer, inner, stay, move, mf, tab, ncfg, mi, pco)
        else:
            for o in range(outer):
                for i in range(inner):
                    tot = 0.0
                    for x in range(k):
                        tot += p[(o * k + x) * inner + i]
                    cfg = mi[pco + o * inner + i] if ncfg > 1 else 0
                    for x in range(k):
                        j = (o * k + x) * inner + i
                        p[j] = stay * p[j] + move * mf[tab + cfg * k + x] * tot
        return
    if k == 2 or k == 3:  # separate functions: one kind of loop each vectorises, a branch between them did not
        n = outer * k * inner
        if k == 2 and ncfg == 1:
            relax2_fixed(p, outer, inner, stay, move * mf[tab], move * mf[tab + 1])
        elif k == 2:
            relax2_full(p, outer, inner, stay, move, mf[full:full + n])
        elif ncfg == 1:
            relax3_fixed(p, outer, inner, stay, move * mf[tab], move * mf[tab + 1], move * mf[tab + 2])
        else:
            relax3_full(p, outer, inner, stay, move, mf[full:full + n])
        return
    mv = m[:inner]
    for o in range(outer):
        mv[:] = 0.0
        for x in range(k):
            row = p[(o * k + x) * inner:(o * k + x + 1) * inner]
            for i in range(inner):
                mv[i] += row[i]
        if ncfg == 1:
            for x in range(k):
                row = p[(o * k + x) * inner:(o * k + x + 1) * inner]
                c = move * mf[tab + x]
                for i in range(inner):
                    row[i] = stay * row[i] + c * mv[i]
        else:
            # the target C[cfg(o, i), x], laid out like the state (``full``)
            for x in range(k):
                j = (o * k + x) * inner
                row = p[j:j + inner]
                target = mf[full + j:full + j + inner]
                for i in range(inner):
                    row[i] = stay * row[i] + move * target[i] * mv[i]


@jit
def relax2_fixed(p, outer, inner, stay, c0, c1):
    """``relax`` for two states, one target (``move`` times it in c0, c1) and a long inner run: each
    column read and written once, through views of its rows, so that the loop vectorises."""
    for o in range(outer):
        j = o * 2 * inner
        r0 = p[j:j + inner]
        r1 = p[j + inner:j + 2 * inner]
        for i in range(inner):
            a0 = r0[i]
            a1 = r1[i]
            tot = a0 + a1
            r0[i] = stay * a0 + c0 * tot
            r1[i] = stay * a1 + c1 * tot


@jit
def relax2_full(p, outer, inner, stay, move, target):
    """``relax2_fixed`` with a target per entry (``target`` laid out like the state)."""
    for o in range(outer):
        j = o * 2 * inner
        r0 = p[j:j + inner]
        r1 = p[j + inner:j + 2 * inner]
        t0 = target[j:j + inner]
        t1 = target[j + inner:j + 2 * inner]
        for i in range(inner):
            a0 = r0[i]
            a1 = r1[i]
            tot = move * (a0 + a1)
            r0[i] = stay * a0 + t0[i] * tot
            r1[i] = stay * a1 + t1[i] * tot


@jit
def relax3_fixed(p, outer, inner, stay, c0, c1, c2):
    """``relax2_fixed`` for three states."""
    for o in range(outer):
        j = o * 3 * inner
        r0 = p[j:j + inner]
        r1 = p[j + inner:j + 2 * inner]
        r2 = p[j + 2 * inner:j + 3 * inner]
        for i in range(inner):
            a0 = r0[i]
            a1 = r1[i]
            a2 = r2[i]
            tot = a0 + a1 + a2
            r0[i] = stay * a0 + c0 * tot
            r1[i] = stay * a1 + c1 * tot
            r2[i] = stay * a2 + c2 * tot


@jit
def relax3_full(p, outer, inner, stay, move, target):
    """``relax2_full`` for three states."""
    for o in range(outer):
        j = o * 3 * inner
        r0 = p[j:j + inner]
        r1 = p[j + inner:j + 2 * inner]
        r2 = p[j + 2 * inner:j + 3 * inner]
        t0 = target[j:j + inner]
        t1 = target[j + inner:j + 2 * inner]
        t2 = target[j + 2 * inner:j + 3 * inner]
        for i in range(inner):
            a0 = r0[i]
            a1 = r1[i]
            a2 = r2[i]
            tot = move * (a0 + a1 + a2)
            r0[i] = stay * a0 + t0[i] * tot
            r1[i] = stay * a1 + t1[i] * tot
            r2[i] = stay * a2 + t2[i] * tot


@jit
def relax_short2(p, outer, inner, stay, move, mf, tab, ncfg, mi, pco):
    """``relax`` for two states and a short inner run, without branches in the loops."""
    if ncfg == 1:
        c0 = move * mf[tab]
        c1 = move * mf[tab + 1]
        if inner == 1:
            for o in range(outer):
                a0 = p[2 * o]
                a1 = p[2 * o + 1]
                tot = a0 + a1
                p[2 * o] = stay * a0 + c0 * tot
                p[2 * o + 1] = stay * a1 + c1 * tot
            return
        for o in range(outer):
            base = o * 2 * inner
            for i in range(inner):
                a0 = p[base + i]
                a1 = p[base + inner + i]
                tot = a0 + a1
                p[base + i] = stay * a0 + c0 * tot
                p[base + inner + i] = stay * a1 + c1 * tot
        return
    for o in range(outer):
        base = o * 2 * inner
        for i in range(inner):
            t = tab + mi[pco + o * inner + i] * 2
            a0 = p[base + i]
            a1 = p[base + inner + i]
            tot = move * (a0 + a1)
            p[base + i] = stay * a0 + mf[t] * tot
            p[base + inner + i] = stay * a1 + mf[t + 1] * tot


@jit
def relax_short3(p, outer, inner, stay, move, mf, tab, ncfg, mi, pco):
    """``relax`` for three states and a short inner run, without branches in the loops."""
    if ncfg == 1:
        c0 = move * mf[tab]
        c1 = move * mf[tab + 1]
        c2 = move * mf[tab + 2]
        if inner == 1:
            for o in range(outer):
                a0 = p[3 * o]
                a1 = p[3 * o + 1]
                a2 = p[3 * o + 2]
                tot = a0 + a1 + a2
                p[3 * o] = stay * a0 + c0 * tot
                p[3 * o + 1] = stay * a1 + c1 * tot
                p[3 * o + 2] = stay * a2 + c2 * tot
            return
        for o in range(outer):
            base = o * 3 * inner
            for i in range(inner):
                a0 = p[base + i]
                a1 = p[base + inner + i]
                a2 = p[base + 2 * inner + i]
                tot = a0 + a1 + a2
                p[base + i] = stay * a0 + c0 * tot
                p[base + inner + i] = stay * a1 + c1 * tot
                p[base + 2 * inner + i] = stay * a2 + c2 * tot
        return
    for o in range(outer):
        base = o * 3 * inner
        for i in range(inner):
            t = tab + mi[pco + o * inner + i] * 3
            a0 = p[base + i]
            a1 = p[base + inner + i]
            a2 = p[base + 2 * inner + i]
            tot = move * (a0 + a1 + a2)
            p[base + i] = stay * a0 + mf[t] * tot
            p[base + inner + i] = stay * a1 + mf[t + 1] * tot
            p[base + 2 * inner + i] = stay * a2 + mf[t + 2] * tot


@jit
def apply_matrix(p, outer, k, inner, kmat, tmp):
    """p[o, :, i] <- p[o, :, i] @ K for every (o, i)."""
    if k == 4:
        apply_matrix4(p, outer, inner, kmat, 0, _NO_CODES, -1, False)
        return
    buf = tmp[:k * inner]
    for o in range(outer):
        buf[:] = 0.0
        for x in range(k):
            src = p[(o * k + x) * inner:(o * k + x + 1) * inner]
            for xn in range(k):
                kx = kmat[x, xn]
                dst = buf[xn * inner:(xn + 1) * inner]
                for i in range(inner):
                    dst[i] += kx * src[i]
        block = p[o * k * inner:(o + 1) * k * inner]
        copy_into(block, buf)


@jit
def apply_matrix4(p, outer, inner, kmat, base, mi, codes, trans):
    """``apply_matrix`` for four states, each column read and written once, the kernel in registers: the
    one at rows ``base``.. of ``kmat`` (``codes < 0``), or outer index o's at ``base + 4 mi[codes + o]``,
    loaded once per outer index; a long inner run through views of its rows (so that the loop
    vectorises), a short one without (so that it costs no slices); with ``trans`` its transpose,
    p[o, :, i] <- K p[o, :, i] (the smoother's)."""
    for o in range(outer):
        at = base if codes < 0 else base + mi[codes + o] * 4
        if trans:
            k00, k01, k02, k03 = kmat[at, 0], kmat[at + 1, 0], kmat[at + 2, 0], kmat[at + 3, 0]
            k10, k11, k12, k13 = kmat[at, 1], kmat[at + 1, 1], kmat[at + 2, 1], kmat[at + 3, 1]
            k20, k21, k22, k23 = kmat[at, 2], kmat[at + 1, 2], kmat[at + 2, 2], kmat[at + 3, 2]
            k30, k31, k32, k33 = kmat[at, 3], kmat[at + 1, 3], kmat[at + 2, 3], kmat[at + 3, 3]
        else:
            k00, k01, k02, k03 = kmat[at, 0], kmat[at, 1], kmat[at, 2], kmat[at, 3]
            k10, k11, k12, k13 = kmat[at + 1, 0], kmat[at + 1, 1], kmat[at + 1, 2], kmat[at + 1, 3]
            k20, k21, k22, k23 = kmat[at + 2, 0], kmat[at + 2, 1], kmat[at + 2, 2], kmat[at + 2, 3]
            k30, k31, k32, k33 = kmat[at + 3, 0], kmat[at + 3, 1], kmat[at + 3, 2], kmat[at + 3, 3]
        j0 = o * 4 * inner
        if inner >= 8:  # through views of the four rows, so that the loop vectorises
            r0 = p[j0:j0 + inner]
            r1 = p[j0 + inner:j0 + 2 * inner]
            r2 = p[j0 + 2 * inner:j0 + 3 * inner]
            r3 = p[j0 + 3 * inner:j0 + 4 * inner]
            for i in range(inner):
                a0 = r0[i]
                a1 = r1[i]
                a2 = r2[i]
                a3 = r3[i]
                r0[i] = a0 * k00 + a1 * k10 + a2 * k20 + a3 * k30
                r1[i] = a0 * k01 + a1 * k11 + a2 * k21 + a3 * k31
                r2[i] = a0 * k02 + a1 * k12 + a2 * k22 + a3 * k32
                r3[i] = a0 * k03 + a1 * k13 + a2 * k23 + a3 * k33
            continue
        for j in range(j0, j0 + inner):
            a0 = p[j]
            a1 = p[j + inner]
            a2 = p[j + 2 * inner]
            a3 = p[j + 3 * inner]
            p[j] = a0 * k00 + a1 * k10 + a2 * k20 + a3 * k30
            p[j + inner] = a0 * k01 + a1 * k11 + a2 * k21 + a3 * k31
            p[j + 2 * inner] = a0 * k02 + a1 * k12 + a2 * k22 + a3 * k32
            p[j + 3 * inner] = a0 * k03 + a1 * k13 + a2 * k23 + a3 * k33


#: Kernels kept per chain: those of its last two distinct steps (one tick and two, say, which alternate
#: in a message ahead), each ``1 + configurations x k`` rows of ``kmat``: a row whose first entry is the
#: step (0: none), then the kernels. The stamp row of the first also holds, in its second entry, the
#: slot used last.
CHAIN_SLOTS = 2


@jit
def chain_kernels(mi, mf, r, tt, kmat):
    """The chain's kernels expm(Q_cfg tt) for every parent configuration, in ``kmat``; returns the row
    where the first configuration's begins (configuration cfg's begins cfg k rows later).

    The kernels of the last ``CHAIN_SLOTS`` distinct steps are kept, so that a repeated step (a
    sensor's fixed sample time, a tick) costs no exponential; a new step replaces the slot used least
    recently."""
    k = mi[r + 1]
    ncfg = mi[r + 4]
    base = mi[r + 6]
    width = 1 + ncfg * k
    for slot in range(CHAIN_SLOTS):
        at = base + slot * width
        if kmat[at, 0] == tt:
            kmat[base, 1] = slot
            return at + 1
    slot = (int(kmat[base, 1]) + 1) % CHAIN_SLOTS
    at = base + slot * width
    gen = mi[r + 7]
    q = kmat[k:2 * k, :k]
    for cfg in range(ncfg):
        for a in range(k):
            for b in range(k):
                q[a, b] = mf[gen + (cfg * k + a) * k + b]
        row = at + 1 + cfg * k
        expm_small(q, k, tt, kmat[row:row + k, :k], kmat[2 * k:3 * k, :k], kmat[3 * k:4 * k, :k])
    kmat[at, 0] = tt
    kmat[base, 1] = slot
    return at + 1


@jit
def apply_chain(mi, r, p, work, kmat, base):
    """p[o, :, i] <- p[o, :, i] @ K_cfg(o, i), with the kernels of ``chain_kernels`` at ``base``."""
    k = mi[r + 1]
    outer = mi[r + 2]
    inner = mi[r + 3]
    ncfg = mi[r + 4]
    codes = mi[r + 5]
    if ncfg == 1:
        apply_matrix(p, outer, k, inner, kmat[base:base + k, :k], work)
    elif mi[r + 9] == 1:
        if k == 4:
            apply_matrix4(p, outer, inner, kmat, base, mi, codes, False)
            return
        for o in range(outer):
            at = base + mi[codes + o] * k
            apply_matrix(p[o * k * inner:(o + 1) * k * inner], 1, k, inner, kmat[at:at + k, :k], work)
    else:
        for o in range(outer):
            for i in range(inner):
                at = base + mi[codes + o * inner + i] * k
                for xn in range(k):
                    acc = 0.0
                    for x in range(k):
                        acc += p[(o * k + x) * inner + i] * kmat[at + x, xn]
                    work[xn] = acc
                for xn in range(k):
                    p[(o * k + xn) * inner + i] = work[xn]


@jit
def op_time(mi, mf, r, t0, t1):
    """The time that transition row ``r`` moves over from ``t0`` to ``t1``: all of it, or on a ticked
    clock the ticks passed (``dbn.transitions.ticked``)."""
    tick = mf[mi[r + 10]]
    if tick > 0.0:
        v = tick * (np.floor(t1 / tick) - np.floor(t0 / tick))
        if v < np.inf:  # else a time over the tick overflowed: the step dwarfs any tick
            return v
    return t1 - t0


@jit
def op_hazard(mi, mf, r, t0, t1, ds):
    """A relaxation's hazard over the step: its time's over tau plus ds over its length."""
    rate = mi[r + 9]
    h = 0.0
    dt = op_time(mi, mf, r, t0, t1)
    if dt > 0.0:
        h += dt * mf[rate]
    if ds > 0.0:
        h += ds * mf[rate + 1]
    return h


@jit
def stay_move(h):
    """A relaxation's weights over a step of hazard h >= 0: exp(-h) and 1 - exp(-h), both to within two
    rounding errors relatively, from one exponential (the one below 1/2 computed, the other 1 minus it)."""
    if h < 0.6931471805599453:  # ln 2
        move = -math.expm1(-h)
        return 1.0 - move, move
    stay = math.exp(-h)
    return stay, 1.0 - stay


@jit
def transition(mi, mf, op, p, t0, t1, ds, work, kmat):
    """Apply transition ``op`` for the step from time ``t0`` to ``t1`` over ``ds`` metres to ``p`` in place."""
    r = mi[I_OPS] + op * OP_W
    if mi[r] == OP_RELAX:
        h = op_hazard(mi, mf, r, t0, t1, ds)
        if h == 0.0:
            return
        stay, move = stay_move(h)
        relax(p, mi[r + 2], mi[r + 1], mi[r + 3], stay, move, mf, mi[r + 6], mi[r + 4], mi, mi[r + 5], mi[r + 7],
              work)
        return
    tt = op_time(mi, mf, r, t0, t1) if mi[r + 8] == 0 else ds
    if tt <= 0.0:
        return
    apply_chain(mi, r, p, work, kmat, chain_kernels(mi, mf, r, tt, kmat))


@jit
def predict(mi, mf, p, t0, t1, ds, work, kmat):
    """Apply every transition for the step from ``t0`` to ``t1`` over ``ds`` to ``p`` in place, in
    topological order."""
    for op in range(mi[I_NOPS]):
        transition(mi, mf, op, p, t0, t1, ds, work, kmat)


@jit
def scaled_into(vec, out):
    """``vec / max(vec)`` into ``out`` (zeros after it) if ``vec`` is finite, non-negative and not all zero
    (``ForwardFilter.step``'s check of a likelihood vector); False, leaving ``out`` as it was, if not."""
    top = 0.0
    for v in vec:
        if not (v >= 0.0 and v < np.inf):
            return False
        top = max(top, v)
    if top == 0.0:
        return False
    for j in range(vec.shape[0]):
        out[j] = vec[j] / top
    for j in range(vec.shape[0], out.shape[0]):
        out[j] = 0.0
    return True


@jit
def channel_likelihood(mi, mf, state, c, obs, soft, t, lik):
    """The channel's likelihood over its table rows, with outlier and tempering, into ``lik``."""
    r = mi[I_CH] + c * CH_W
    kobs = mi[r]
    nrows = mi[r + 1]
    tab = mi[r + 3]
    f = mi[r + 5]
    eps = mf[f]
    tau = mf[f + 1]
    length = mf[f + 2]
    alpha = 1.0
    last = state[S_CH + c]
    if (tau > 0.0 or length > 0.0) and not math.isnan(last):
        h = 0.0
        if tau > 0.0:
            h += (t - last) / tau
        if length > 0.0:
            h += (state[S_S] - state[S_CH + mi[I_NCH] + c]) / length
        alpha = -math.expm1(-h)
    if obs >= 0:
        mean = 1.0 / kobs
    else:
        mean = 0.0
        for j in range(kobs):
            mean += soft[j]
        mean /= kobs
    logs = tab + nrows * kobs
    for row in range(nrows):
        if obs >= 0:
            v = mf[tab + row * kobs + obs]
        else:
            v = 0.0
            for j in range(kobs):
                v += mf[tab + row * kobs + j] * soft[j]
        v = (1.0 - eps) * v + eps * mean
        if alpha != 1.0:
            if obs >= 0 and v > 0.0 and alpha > 0.0:  # v ** alpha, from the stored logarithm
                v = math.exp(alpha * mf[logs + row * kobs + obs])
            else:
                v = v ** alpha
        lik[row] = v


@jit
def update(mi, mf, state, c, obs, soft, t, work):
    """Multiply a channel's evidence into the belief; returns the step's log-evidence.

    Returns -inf when the evidence has probability zero (possible only with
    a zero outlier probability); the belief is then zero and ``step``, which
    saved the state for just that case, restores it.
    """
    n = mi[I_N]
    p = state[mi[I_BELIEF]:mi[I_BELIEF] + n]
    r = mi[I_CH] + c * CH_W
    via = mi[r + 4]
    lik = work[:mi[r + 1]]
    channel_likelihood(mi, mf, state, c, obs, soft, t, lik)
    if via >= 0:
        # The channel's node hangs on a transient variable V: its slice
        # likelihood L(v) grows by this reading, and the belief over V's
        # parents is reweighted by g_new / g_old with g = C_V @ L.
        tr = mi[I_TR] + via * TR_W
        kv = mi[tr]
        ncfg = mi[tr + 1]
        cv = mi[tr + 3]
        lc = mi[tr + 4]
        ratio = work[mi[r + 1]:mi[r + 1] + ncfg]
        for cfg in range(ncfg):
            g_old = 0.0
            g_new = 0.0
            for v in range(kv):
                w = mf[cv + cfg * kv + v] * state[lc + v]
                g_old += w
                g_new += w * lik[v]
            ratio[cfg] = g_new / g_old if g_old > 0.0 else 0.0
        factors = ratio
    else:
        factors = lik
    z = scale_runs(p, factors, mi, mi[r + 7], mi[r + 6])
    inv = 1.0 / z
    if not (z > 0.0 and inv < np.inf):  # zero, subnormal or not finite now; step() restores the state it saved
        return -np.inf
    for j in range(n):
        v = p[j] * inv
        p[j] = v if v >= FLOOR else 0.0
    if via >= 0:
        tr = mi[I_TR] + via * TR_W
        lc = mi[tr + 4]
        s = 0.0
        for v in range(mi[tr]):
            state[lc + v] *= lik[v]
            s = max(s, state[lc + v])
        for v in range(mi[tr]):  # keep L at scale 1; only its ratios matter
            state[lc + v] /= s
    state[S_CH + c] = t
    state[S_CH + mi[I_NCH] + c] = state[S_S]
    return math.log(z)


@jit(sums=True)
def sum8(v):
    """The sum of ``v`` (non-negative entries), added in the machine's vector lanes (``_numba.SUMS``)."""
    s = 0.0
    for i in range(v.shape[0]):
        s += v[i]
    return s


@jit(sums=True)
def fold_parts(v, parts, sums, rest):
    """``v`` (non-negative entries) as ``parts`` contiguous parts: each part's sum into ``sums``, their
    elementwise sum into ``rest`` (apart from ``v``), in one pass."""
    size = v.shape[0] // parts
    for i in range(size):
        rest[i] = 0.0
    for q in range(parts):
        b = q * size
        s = 0.0
        for i in range(size):
            a = v[b + i]
            rest[i] += a
            s += a
        sums[q] = s


@jit(sums=True)
def scale_runs(p, factors, mi, rc, run):
    """p[q run + i] *= factors[mi[rc + q]] for every run q (non-negative entries and factors); returns the
    sum of the new p."""
    z = 0.0
    for q in range(p.shape[0] // run):
        f = factors[mi[rc + q]]
        seg = p[q * run:(q + 1) * run]
        s = 0.0  # a sum per run: one across the runs' loop does not vectorise
        for i in range(run):
            v = seg[i] * f
            seg[i] = v
            s += v
        z += s
    return z


@jit(sums=True)
def axis_marginal(joint, k, inner, out):
    """The marginal of the axis of ``k`` states and ``inner`` entries per state that ``joint`` (C order,
    non-negative) ends in, into ``out``."""
    for x in range(k):
        out[x] = 0.0
    for b in range(0, joint.shape[0], k * inner):
        for x in range(k):
            s = 0.0
            for i in range(b + x * inner, b + (x + 1) * inner):
                s += joint[i]
            out[x] += s


@jit
def marginals(mi, mf, state, out, work):
    """Every state axis's marginal, then every transient's, into ``out``.

    The leading axes (long contiguous runs) are reduced outermost first. The
    first ``I_GROUP`` of them (the parents of a transient, if they are the
    outermost axes) together: the state is their joint's number of
    contiguous parts, each part's sum is an entry of their joint (which gives
    their marginals and, when they are a transient's parents, its parents'
    marginal), and the parts' elementwise sum is the joint over the other
    axes. Then one axis at a time, alike. Every pass runs over contiguous
    stretches. What is left is the trailing block's joint, which gives the
    trailing axes' marginals; for the leading axis ``I_SUMAX`` the parts are
    also summed down to the trailing block (the block sums), which give a
    transient's parents' marginal.
    """
    n = mi[I_N]
    p = state[mi[I_BELIEF]:mi[I_BELIEF] + n]
    blk = mi[I_BLOCK]
    tb = work[:blk]
    sa = mi[I_SUMAX]
    ka = mi[mi[I_AX] + sa * AX_W] if sa >= 0 else 1
    sums = work[blk:blk + ka * blk]
    # scratch past the block sums: two joints of up to n / 2 entries
    free = mi[I_FREE]
    half = n // 2 + 1
    bufs = (work[free:free + half], work[free + half:free + 2 * half])
    cur = p
    g = mi[I_GROUP]
    nparts = 1
    for a in range(g):
        nparts *= mi[mi[I_AX] + a * AX_W]
    joint = work[free + 2 * half:free + 2 * half + nparts]
    nb = 0  # the buffer the next fold writes into: never the one it reads
    if g > 0:
        nxt = bufs[nb][:n // nparts]
        nb = 1
        fold_parts(p, nparts, joint, nxt)
        inner = nparts
        for a in range(g):
            r = mi[I_AX] + a * AX_W
            k = mi[r]
            off = mi[r + 3]
            inner //= k
            axis_marginal(joint, k, inner, out[off:off + k])
        cur = nxt
    for a in range(g, mi[I_NAX]):
        r = mi[I_AX] + a * AX_W
        if mi[r + 4] == 0:
            break
        k = mi[r]
        off = mi[r + 3]
        rest = cur.shape[0] // k
        nxt = bufs[nb][:rest]
        nb = 1 - nb
        fold_parts(cur, k, out[off:off + k], nxt)
        if a == sa:  # the parts summed down to the trailing block too: the block sums
            for x in range(k):
                part = cur[x * rest:(x + 1) * rest]
                sx = sums[x * blk:(x + 1) * blk]
                copy_into(sx, part[:blk])
                for c in range(1, rest // blk):
                    chunk = part[c * blk:(c + 1) * blk]
                    for j in range(blk):
                        sx[j] += chunk[j]
        cur = nxt
    copy_into(tb, cur)
    for a in range(mi[I_NAX]):
        r = mi[I_AX] + a * AX_W
        if mi[r + 4] == 1:
            continue
        off = mi[r + 3]
        axis_marginal(tb, mi[r], mi[r + 2], out[off:off + mi[r]])
    for v_ in range(mi[I_NTR]):
        tr = mi[I_TR] + v_ * TR_W
        kv = mi[tr]
        ncfg = mi[tr + 1]
        cv = mi[tr + 3]
        lc = mi[tr + 4]
        off = mi[tr + 5]
        lead = mi[tr + 6]
        bcode = mi[tr + 7]
        bcfg = work[mi[I_BCFG]:mi[I_BCFG] + ncfg]  # past every block sum
        bcfg[:] = 0.0
        if lead == -3 and g > 0 and ncfg == nparts:  # the parents are the group: their joint is at hand
            for q in range(ncfg):
                bcfg[mi[bcode + q]] = joint[q]
        elif lead == -3:
            size = n // ncfg
            for q in range(ncfg):
                bcfg[mi[bcode + q]] = sum8(p[q * size:(q + 1) * size])
        elif lead == -2:
            codes = mi[mi[tr + 2]:mi[tr + 2] + n]
            for j in range(n):
                bcfg[codes[j]] += p[j]
        elif lead == -1:
            for j in range(blk):
                bcfg[mi[bcode + j]] += tb[j]
        else:
            for j in range(ka * blk):
                bcfg[mi[bcode + j]] += sums[j]
        mv = out[off:off + kv]
        lv = state[lc:lc + kv]
        for v in range(kv):
            mv[v] = 0.0
        for cfg in range(ncfg):
            if bcfg[cfg] == 0.0:
                continue
            cr = mf[cv + cfg * kv:cv + (cfg + 1) * kv]
            g = 0.0
            for v in range(kv):
                g += cr[v] * lv[v]
            if g > 0.0:
                f = bcfg[cfg] / g
                for v in range(kv):
                    mv[v] += f * (cr[v] * lv[v])
        total = sum8(mv)
        if total > 0.0:
            for v in range(kv):
                mv[v] /= total


@jit
def step(mi, mf, state, t, s, c, obs, soft, work, kmat, scratch):
    """One event: advance to time ``t`` and odometer ``s``, then apply channel ``c``.

    ``c < 0`` only advances. ``obs >= 0`` is a state of the channel's node;
    ``obs < 0`` takes the likelihood vector ``soft``. Returns a status code;
    the step's log-evidence is left in ``state[S_LOGEV]``. A rejected step
    leaves the state unchanged.
    """
    n = mi[I_N]
    b0 = mi[I_BELIEF]
    if not (math.isfinite(t) and math.isfinite(s)):
        return REJECT_OVERFLOW
    if state[S_STARTED] == 0.0:
        state[S_T] = t
        state[S_S] = s
        state[S_STARTED] = 1.0
    dt = t - state[S_T]
    ds = s - state[S_S]
    if not dt >= 0.0:
        return REJECT_TIME
    if not ds >= 0.0:
        return REJECT_DISTANCE
    if not (dt < np.inf and ds < np.inf):
        return REJECT_OVERFLOW
    # With an outlier floor and a hard reading every factor lies in
    # [(outlier / k)^power, 1] (the tables' entries are probabilities) and the
    # belief sums to 1, so the step cannot fail. Without a floor, or with a
    # likelihood vector from outside, the state is saved first and restored
    # if the step would leave a belief that is zero or not finite.
    saved = c >= 0 and (obs < 0 or mf[mi[mi[I_CH] + c * CH_W + 5]] == 0.0)
    if saved:
        for j in range(state.shape[0]):
            scratch[j] = state[j]
    if dt > 0.0 or ds > 0.0:
        predict(mi, mf, state[b0:b0 + n], state[S_T], t, ds, work, kmat)
        state[S_T] = t
        state[S_S] = s
        for j in range(mi[I_LCUR], b0):
            state[j] = 1.0
    state[S_LOGEV] = 0.0
    if c >= 0:
        le = update(mi, mf, state, c, obs, soft, t, work)
        if le == -np.inf and saved:
            for j in range(state.shape[0]):
                state[j] = scratch[j]
            return REJECT_ZERO
        state[S_LOGEV] = le
    return OK


@jit
def run(mi, mf, state, times, odometer, channels, obs, soft_rows, soft, work, kmat, scratch,
        out, logev, status, want):
    """The batch kernel: every event in order, log-evidence per event and the marginals where ``want``."""
    for e in range(times.shape[0]):
        row = soft_rows[e]
        vec = soft[row] if row >= 0 else soft[0]
        st = step(mi, mf, state, times[e], odometer[e], channels[e], obs[e], vec, work, kmat, scratch)
        status[e] = st
        logev[e] = state[S_LOGEV] if st == OK else (-np.inf if st == REJECT_ZERO else np.nan)
        if want[e]:
            marginals(mi, mf, state, out[e], work)

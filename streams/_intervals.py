"""mu_max's means and credible intervals of many rows, compiled (``streams.filter.mu_means`` and
``mu_intervals``).

A row's mu_max classes are uniform within each class, so an interval's ends
are the row's CDF inverted by linear interpolation: exactly ``np.interp(q,
cdf, edges)`` on each row, ties and empty classes included, at a few dozen
nanoseconds a row (numpy's row-wise form took 0.2 µs, a tenth of replay's
time besides the filter).
"""
import numpy as np

from dbn._numba import jit


@jit
def means(mu, centres, out):
    """``out[i]`` <- the sum over j of ``mu[i, j] centres[j]``, in order of j."""
    for i in range(mu.shape[0]):
        acc = 0.0
        for j in range(mu.shape[1]):
            acc += mu[i, j] * centres[j]
        out[i] = acc


@jit
def intervals(mu, edges, q_lo, q_hi, lo, hi):
    """``lo[i]``, ``hi[i]`` <- ``np.interp(q, cdf, edges)`` at ``q_lo`` and ``q_hi`` for the CDF of row i of
    ``mu`` (a 0 first, then the cumulative sums, divided by the last)."""
    k = mu.shape[1]
    cdf = np.empty(k + 1)
    for i in range(mu.shape[0]):
        cdf[0] = 0.0
        acc = 0.0
        for j in range(k):
            acc += mu[i, j]
            cdf[j + 1] = acc
        for j in range(k + 1):
            cdf[j] /= acc
        lo[i] = _interp(q_lo, cdf, edges)
        hi[i] = _interp(q_hi, cdf, edges)


@jit
def _interp(q, cdf, edges):
    """``np.interp(q, cdf, edges)`` for a non-decreasing ``cdf`` (the last j with cdf[j] <= q; NaNs count as
    above every q, as numpy's comparisons take them)."""
    last = cdf.shape[0] - 1
    j = -1
    for m in range(last + 1):
        if cdf[m] <= q:
            j += 1
    if j >= last:
        return edges[last]
    if j < 0:
        return edges[0]
    x0 = cdf[j]
    if x0 == q:
        return edges[j]
    return (edges[j + 1] - edges[j]) / (cdf[j + 1] - x0) * (q - x0) + edges[j]

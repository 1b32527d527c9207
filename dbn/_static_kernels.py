"""Compiled kernels of static inference: arrays in, arrays out."""
from ._numba import jit


@jit
def posterior_counts(prior, maps, nodes, offsets, values, qmap, work, out):
    """Posterior mass per ``qmap`` code, normalised in place; returns the evidence mass.

    ``prior`` is the joint over the interior variables (flat, length N);
    ``maps[v, n]`` is the code of node ``v`` at flat index ``n`` (its state,
    or for a leaf its parents' configuration); evidence item ``e`` multiplies
    ``values[offsets[e] + maps[nodes[e], n]]`` into entry ``n``. ``work`` is
    scratch of length N.
    """
    n_states = prior.shape[0]
    work[:] = prior
    for e in range(nodes.shape[0]):
        row = maps[nodes[e]]
        off = offsets[e]
        for n in range(n_states):
            work[n] *= values[off + row[n]]
    out[:] = 0.0
    z = 0.0
    for n in range(n_states):
        out[qmap[n]] += work[n]
        z += work[n]
    if z > 0.0:
        for k in range(out.shape[0]):
            out[k] /= z
    return z

"""Slow, obvious reference implementations for the tests.

Nothing here uses roadbn's inference engine: the joint distribution is
enumerated assignment by assignment with ``itertools.product``, multiplying
one CPT entry per node.
"""
from __future__ import annotations

import itertools
import math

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


def same_dynamic(a, b) -> bool:
    """Two RoadFilter odometer-and-frame states alike, NaN equal to NaN, frames compared by value."""
    def scalar(x, y):
        return x == y or (math.isnan(x) and math.isnan(y))

    if not all(scalar(getattr(a, k), getattr(b, k)) for k in ("last_t", "odo_t", "odo_s", "speed")):
        return False
    fa, fb = a.frames[a.head:a.tail], b.frames[b.head:b.tail]
    return len(fa) == len(fb) and all(
        x[0] == y[0] and x[1] == y[1] and (x[2] is None) == (y[2] is None)
        and (x[2] is None or np.array_equal(x[2], y[2])) for x, y in zip(fa, fb))

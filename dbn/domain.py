"""The paper's model evaluation over the whole domain (section 5, eqs. 7-10).

For every assignment ``d_k`` of all nodes with joint probability > 0 and every
subset of the sensor groups, the posterior of each target given that subset's
values in ``d_k`` is compared with the one-hot truth ``x_k``: the Hellinger
distance for the nominal targets (R, W) and the Wasserstein distance of the
CDFs, in class units, for mu_max. The averages are unweighted over the
``n`` assignments, as in the paper.

The evaluation is vectorised: the posterior of a target depends on an
assignment only through the subset's values, so every assignment sharing
(target state, subset values) has the same distance, and the average is a
count-weighted sum over that small table.
"""
from __future__ import annotations

import itertools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from .inference import expand
from .network import BayesNet

#: Sensor groups of the paper's evaluation, in the order used to name subsets.
SENSOR_GROUPS: dict[str, tuple[str, ...]] = {
    "C": ("S_C",), "T": ("S_T",), "RCS": ("S_RCS1", "S_RCS2"), "FO": ("S_FO",),
}
#: Targets and their metric (eq. 10 for nominal variables, eq. 8 for mu_max).
TARGETS: dict[str, str] = {"R": "hellinger", "W": "hellinger", "mu_max": "wasserstein"}


@dataclass(frozen=True)
class DomainResult:
    target: str
    sensors: tuple[str, ...]
    metric: str
    value: float

    @property
    def sensors_label(self) -> str:
        return "+".join(self.sensors) if self.sensors else "none"


def full_joint(net: BayesNet) -> np.ndarray:
    """The joint distribution over every node, one axis per node in ``net.variables`` order."""
    names = list(net.variables)
    axis = {n: i for i, n in enumerate(names)}
    joint = np.ones(tuple(v.card for v in net.variables.values()))
    for n, cpt in net.cpts.items():
        axes = [axis[p.name] for p in cpt.parents] + [axis[n]]
        joint = joint * expand(cpt.table, axes, len(names))
    return joint


def hellinger_to_truth(posterior: np.ndarray, axis: int = 0) -> np.ndarray:
    """H(onehot(x), Q) for every state x: sqrt(1 - sqrt(Q_x)) (eq. 10 with a one-hot P)."""
    return np.sqrt(np.clip(1.0 - np.sqrt(posterior), 0.0, None))


def wasserstein_to_truth(posterior: np.ndarray, axis: int = 0) -> np.ndarray:
    """W1(onehot(x), Q) in class units for every state x: sum_j Q_j |j - x| (eq. 8)."""
    k = posterior.shape[axis]
    dist = np.abs(np.arange(k)[:, None] - np.arange(k)[None, :])  # [x, j]
    moved = np.moveaxis(posterior, axis, 0)
    return np.moveaxis(np.tensordot(dist, moved, axes=(1, 0)), 0, axis)


METRICS = {"hellinger": hellinger_to_truth, "wasserstein": wasserstein_to_truth}


def evaluate(net: BayesNet, groups: Mapping[str, Sequence[str]] = SENSOR_GROUPS,
             targets: Mapping[str, str] = TARGETS) -> list[DomainResult]:
    """Average distances for every subset of ``groups`` and every target.

    Subsets come in order of size, then in the order of ``groups`` (the empty
    subset, 'none', first).
    """
    names = list(net.variables)
    axis = {n: i for i, n in enumerate(names)}
    for g, members in groups.items():
        for m in members:
            net.variable(m)
    for t, metric in targets.items():
        net.variable(t)
        if metric not in METRICS:
            raise ValueError(f"unknown metric {metric!r} for {t}; choose from {sorted(METRICS)}")
    joint = full_joint(net)
    positive = (joint > 0).astype(np.float64)
    n = positive.sum()
    group_names = list(groups)
    results = []
    for size in range(len(group_names) + 1):
        for subset in itertools.combinations(group_names, size):
            observed = sorted(axis[m] for g in subset for m in groups[g])
            for target, metric in targets.items():
                keep = sorted(observed + [axis[target]])
                drop = tuple(a for a in range(joint.ndim) if a not in keep)
                mass = joint.sum(axis=drop)          # P(target, observed)
                count = positive.sum(axis=drop)      # assignments per (target, observed)
                t_ax = keep.index(axis[target])
                z = mass.sum(axis=t_ax, keepdims=True)
                post = np.divide(mass, z, out=np.zeros_like(mass), where=z > 0)
                # distance of each posterior to every possible truth, arranged
                # so that entry [x, e] is H(onehot(x), P(target | e))
                dist = METRICS[metric](post, axis=t_ax)
                value = float((count * dist).sum() / n)
                results.append(DomainResult(target, subset, metric, value))
    return results

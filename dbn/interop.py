"""Export a network to pyAgrum (an optional dependency), e.g. to check roadbn against it."""
from __future__ import annotations

from typing import TYPE_CHECKING

from .network import BayesNet

if TYPE_CHECKING:
    import pyagrum as gum


def to_pyagrum(net: BayesNet) -> gum.BayesNet:
    """The same network as a ``pyagrum.BayesNet`` (needs ``pip install pyagrum``)."""
    import pyagrum as gum

    bn = gum.BayesNet("roadbn")
    for name, var in net.variables.items():
        bn.add(gum.LabelizedVariable(name, name, list(var.states)))
    for name, cpt in net.cpts.items():
        for p in cpt.parents:
            bn.addArc(p.name, name)
    for name, cpt in net.cpts.items():
        # pyAgrum's first variable (the child) varies fastest in a flat fill,
        # so its tables have the variables in reverse order
        ours = [p.name for p in cpt.parents] + [name]
        theirs = list(reversed(bn.cpt(name).names))
        bn.cpt(name).fillWith(cpt.table.transpose([ours.index(v) for v in theirs]).ravel().tolist())
    return bn

"""roadbn's probability core: discrete Bayesian networks, exact inference, and
the two-slice dynamic network with its compiled forward filter.

``dbn`` knows probability and nothing of files, sensors or time ordering:
those live in ``sensors`` and ``streams``.
"""
from .dynamic import Channel, DynamicNetwork, ForwardFilter
from .network import CPT, BayesNet, Variable
from .paper import CAMERA_CLASSES, load_confusion_matrix, load_network, paper_network
from .road import road_model
from .transitions import CTMC, BirthDeath, Relaxation

__all__ = [
    "BayesNet", "CPT", "Variable", "CAMERA_CLASSES",
    "load_confusion_matrix", "load_network", "paper_network",
    "Channel", "DynamicNetwork", "ForwardFilter", "road_model", "CTMC", "BirthDeath", "Relaxation",
]

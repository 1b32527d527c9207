"""roadbn's probability core: discrete Bayesian networks and exact inference.

``dbn`` knows probability and nothing of files of sensor data, sensors or time
ordering: those live in ``sensors`` and ``streams``.
"""
from .network import CPT, BayesNet, Variable
from .paper import CAMERA_CLASSES, load_confusion_matrix, load_network, paper_network

__all__ = [
    "BayesNet", "CPT", "Variable", "CAMERA_CLASSES",
    "load_confusion_matrix", "load_network", "paper_network",
]

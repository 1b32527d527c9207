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
from .dynamic import Channel, DynamicNetwork, ForwardFilter  # noqa: E402
from .road import road_model  # noqa: E402
from .transitions import CTMC, Relaxation  # noqa: E402

__all__ += ["Channel", "DynamicNetwork", "ForwardFilter", "road_model", "CTMC", "Relaxation"]

"""roadbn's user-facing layer: time, ordering, files and the command line.

It calls ``dbn`` (probability) and ``sensors`` (readings to likelihoods).
"""
from .filter import Posterior, Posteriors, RoadFilter

__all__ = ["Posterior", "Posteriors", "RoadFilter"]

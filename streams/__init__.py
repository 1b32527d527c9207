"""roadbn's user-facing layer: time, ordering, files and the command line.

It calls ``dbn`` (probability) and ``sensors`` (readings to likelihoods).
"""
from importlib import import_module
from importlib.metadata import PackageNotFoundError, version as _version

from .filter import Posterior, Posteriors, RoadFilter

try:
    __version__ = _version("roadbn")
except PackageNotFoundError:  # run from a checkout that is not installed
    __version__ = "0+unknown"


def __getattr__(name):  # replay's entry points (``streams.replay`` is the module of the file replay)
    if name in ("replay_table", "Replayer", "ESTIMATE_SCHEMA", "estimate_schema"):
        return getattr(import_module("streams.replay"), name)
    raise AttributeError(f"module 'streams' has no attribute {name!r}")


__all__ = ["ESTIMATE_SCHEMA", "Posterior", "Posteriors", "RoadFilter", "Replayer", "__version__", "estimate_schema",
           "replay_table"]

"""roadbn's user-facing layer: time, ordering, files and the command line.

It calls ``dbn`` (probability) and ``sensors`` (readings to likelihoods).
"""
from importlib import import_module

from .filter import Posterior, Posteriors, RoadFilter


def __getattr__(name):  # replay's entry points (``streams.replay`` is the module of the file replay)
    if name in ("replay_table", "Replayer", "ESTIMATE_SCHEMA", "estimate_schema"):
        return getattr(import_module("streams.replay"), name)
    if name == "__version__":  # looked up when asked: importlib.metadata takes some 40 ms to import
        from importlib.metadata import PackageNotFoundError, version

        try:
            found = version("roadbn")
        except PackageNotFoundError:  # run from a checkout that is not installed
            found = "0+unknown"
        globals()["__version__"] = found  # once: the next lookups find it here
        return found
    raise AttributeError(f"module 'streams' has no attribute {name!r}")


__all__ = ["ESTIMATE_SCHEMA", "Posterior", "Posteriors", "RoadFilter", "Replayer", "__version__", "estimate_schema",
           "replay_table"]

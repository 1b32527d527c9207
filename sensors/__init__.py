"""roadbn's sensor models: from raw readings to evidence on network nodes, and back.

``sensors`` knows no time ordering and no files; ``streams`` calls it.
"""
from .readings import AcousticSensor, AirTemperature, Camera, Evidence, FrictionClass, Speed

__all__ = ["AcousticSensor", "AirTemperature", "Camera", "Evidence", "FrictionClass", "Speed"]

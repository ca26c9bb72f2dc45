"""The plugin authors' import path for registering an algorithm (documented; the code lives
in :mod:`traffic_algos.algorithms.registry`)."""
from traffic_algos.algorithms.registry import Algorithm, get_algorithm

__all__ = ["Algorithm", "get_algorithm"]

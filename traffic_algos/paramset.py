"""The plugin authors' import path for parameter classes (documented; the code lives in
:mod:`traffic_algos.algorithms.paramset`)."""
from traffic_algos.algorithms.paramset import ParamSet, param

__all__ = ["ParamSet", "param"]

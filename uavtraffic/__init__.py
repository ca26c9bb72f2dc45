"""The umbrella command line, ``uavtraffic``."""
__version__ = "0.1.0"

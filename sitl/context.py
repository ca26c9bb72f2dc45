"""What every part of the SITL server shares (:class:`sitl.server.SitlServer` owns it):
the configuration, the vehicles' autopilot logic, the airframes, the clock and the log."""
from __future__ import annotations

import time

from sitl.autopilot import Vehicle
from sitl.config import ServerConfig
from sitl.physics import Airframes


class Context:
    """State: ``k``, the tick vehicle time holds at (t_k = k·T); the run log writer (None:
    no log; set after construction by the CLI)."""

    __slots__ = ("cfg", "vehicles", "airframes", "T", "T_ms", "k", "log")

    def __init__(self, cfg: ServerConfig, vehicles: list[Vehicle], airframes: Airframes,
                 log_writer=None) -> None:
        self.cfg = cfg
        self.vehicles = vehicles
        self.airframes = airframes
        self.T = cfg.period_s
        self.T_ms = int(round(self.T * 1000))
        self.k = 0
        self.log = log_writer

    @property
    def t_ms(self) -> int:
        return self.k * self.T_ms

    @property
    def t(self) -> float:
        return self.k * self.T

    def tg(self) -> float:
        """Grace clock: wall time in lockstep, vehicle time otherwise."""
        return time.monotonic() if self.cfg.lockstep else self.t

"""The neighbour table a companion builds from relayed UTM_GLOBAL_POSITION frames.

Newest broadcast per neighbour (by the frame's ``time`` field), in the shared NED frame
(SI), with the vehicle time it was received.  A neighbour not heard from for
``timeout_periods`` control periods is left out — the fast path's rule (SPEC §2).
"""
from __future__ import annotations

import numpy as np


class NeighbourTable:
    """Preallocated rows: pos (3), vel (3), next target (3) per neighbour sysid."""

    def __init__(self, capacity: int = 64) -> None:
        self.slot: dict[int, int] = {}
        self.data = np.zeros((capacity, 9))
        self.rx_ms = np.full(capacity, -1e18)
        self.sent_us = [0] * capacity
        self.frames = 0

    def update(self, sysid: int, sent_us: int, rx_ms: float, *row: float) -> None:
        """Store one broadcast unless an older copy of what we already hold."""
        self.frames += 1
        s = self.slot.get(sysid)
        if s is None:
            s = len(self.slot)
            if s == self.data.shape[0]:
                self._grow()
            self.slot[sysid] = s
        elif sent_us and sent_us < self.sent_us[s]:
            return
        self.sent_us[s] = sent_us
        self.data[s] = row
        self.rx_ms[s] = rx_ms

    def _grow(self) -> None:
        cap = 2 * self.data.shape[0]
        data = np.zeros((cap, 9))
        data[: self.data.shape[0]] = self.data
        rx = np.full(cap, -1e18)
        rx[: self.rx_ms.shape[0]] = self.rx_ms
        self.data, self.rx_ms = data, rx
        self.sent_us += [0] * (cap - len(self.sent_us))

    def current(self, now_ms: float, period_ms: float, timeout_periods: int = 3
                ) -> tuple[np.ndarray, np.ndarray, int]:
        """(positions, velocities, count) of neighbours heard within the last
        ``timeout_periods`` periods (received at ≥ now − (timeout−1)·period)."""
        m = len(self.slot)
        idx = np.flatnonzero(self.rx_ms[:m] > now_ms - timeout_periods * period_ms + 0.5)
        rows = self.data[idx]
        return np.ascontiguousarray(rows[:, 0:3]), np.ascontiguousarray(rows[:, 3:6]), idx.shape[0]

    def targets(self) -> dict[int, np.ndarray]:
        """Latest announced next target of each neighbour (by sysid)."""
        return {sid: self.data[s, 6:9].copy() for sid, s in self.slot.items()}

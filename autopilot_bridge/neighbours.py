"""The neighbour table a companion builds from relayed UTM_GLOBAL_POSITION frames.

Newest broadcast per neighbour (by the frame's ``time`` field), in the shared NED frame
(SI), with the vehicle time it was received.  A neighbour not heard from for
``timeout_periods`` control periods is left out — the fast path's rule.
"""
from __future__ import annotations

import numpy as np


class NeighbourTable:
    """Rows (pos 3, vel 3, next target 3) per neighbour sysid, kept as Python tuples: a
    frame costs a dict lookup and two list stores; arrays are built once per tick."""

    def __init__(self) -> None:
        self.slot: dict[int, int] = {}
        self.rows: list[tuple] = []
        self.rx_ms: list[float] = []
        self.sent_us: list[int] = []
        self.frames = 0

    def update(self, sysid: int, sent_us: int, rx_ms: float, *row: float) -> None:
        """Store one broadcast unless an older copy of what we already hold."""
        self.frames += 1
        s = self.slot.get(sysid)
        if s is None:
            self.slot[sysid] = len(self.rows)
            self.rows.append(row)
            self.rx_ms.append(rx_ms)
            self.sent_us.append(sent_us)
            return
        if sent_us and sent_us < self.sent_us[s]:
            return
        self.sent_us[s] = sent_us
        self.rows[s] = row
        self.rx_ms[s] = rx_ms

    def current(self, now_ms: float, period_ms: float, timeout_periods: int = 3
                ) -> tuple[np.ndarray, np.ndarray, int]:
        """(positions, velocities, count) of neighbours heard within the last
        ``timeout_periods`` periods (received at > now − timeout·period)."""
        lim = now_ms - timeout_periods * period_ms + 0.5
        rx = self.rx_ms
        rows = [r for r, t in zip(self.rows, rx) if t > lim]
        if not rows:
            return _EMPTY, _EMPTY, 0
        a = np.array(rows)
        return np.ascontiguousarray(a[:, 0:3]), np.ascontiguousarray(a[:, 3:6]), len(rows)

    def targets(self) -> dict[int, np.ndarray]:
        """Latest announced next target of each neighbour (by sysid)."""
        return {sid: np.array(self.rows[s][6:9]) for sid, s in self.slot.items()}


_EMPTY = np.zeros((0, 3))

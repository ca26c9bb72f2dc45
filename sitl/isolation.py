"""Isolation of the simulated vehicles (a part of :class:`sitl.server.SitlServer`): one
vehicle's input cannot stall the others, because what it may cost is bounded per tick.

- **Input budget**: the frames and rejected pieces (bad bytes, CRC errors, …) of a
  vehicle's two links draw on a token bucket of ``INPUT_BURST`` units refilled at
  ``INPUT_UNITS_PER_S`` per wall second (wall time: it bounds CPU time, whatever the
  clock mode, also while lockstep holds a tick); when it is empty the rest of the
  vehicle's datagrams is dropped unparsed (``input_datagrams``, ``input_bytes``).
- **Radio budget**: a vehicle's UTM_GLOBAL_POSITION relayed to the others is bounded to
  ``RADIO_PER_TICK`` per tick (a companion broadcasts one); more are dropped (``radio``).
- **Bounded reply queues**: at most ``REPLY_QUEUE_MAX`` replies wait on a link between
  two sends; more are dropped (``replies``).  Telemetry is never dropped.
- **Paced parameter lists**: see :mod:`sitl.param_service`.

The counters are in the run summary (``dropped_per_vehicle``, ``dropped_total``) and in
the line ``uavtraffic sitl`` prints when it stops.
"""
from __future__ import annotations

import time
from typing import Callable

from logs.framescan import scan_frames
from logs.mavframe import Signer
from sitl import mavwire as mw
from sitl.context import Context

INPUT_UNITS_PER_S = 3000.0
INPUT_BURST = 600.0
RADIO_PER_TICK = 100
REPLY_QUEUE_MAX = 256
DROP_KINDS = ("input_datagrams", "input_bytes", "radio", "replies")


class Rejections:
    """Rejected input per vehicle and kind (:data:`sitl.mavwire.REJECT_KINDS`), logged at
    the 1st, 2nd, 4th, 8th … of each kind."""

    __slots__ = ("ctx", "rejected")

    def __init__(self, ctx: Context) -> None:
        self.ctx = ctx
        self.rejected = [dict.fromkeys(mw.REJECT_KINDS, 0) for _ in range(ctx.cfg.n)]

    def reject(self, i: int, kind: str) -> None:
        self.rejected[i][kind] += 1
        c = self.rejected[i][kind]
        log = self.ctx.log
        if log is not None and (c & (c - 1)) == 0:   # 1, 2, 4, 8, ... per kind
            log.event(self.ctx.t, i, "rejected", f"{kind} input (total {c})")

    def summary(self) -> dict:
        tot = {k: sum(r[k] for r in self.rejected) for k in mw.REJECT_KINDS}
        return {"rejected_total": tot, "rejected_per_vehicle": self.rejected}


class Budgets:
    """Per vehicle: input tokens left and when they were last refilled (wall), radio
    frames left this tick, and the drop counters."""

    __slots__ = ("input_left", "input_wall", "radio_left", "dropped")

    def __init__(self, n: int) -> None:
        self.input_left = [INPUT_BURST] * n
        self.input_wall = [time.monotonic()] * n
        self.radio_left = [RADIO_PER_TICK] * n
        self.dropped = [dict.fromkeys(DROP_KINDS, 0) for _ in range(n)]

    def new_tick(self) -> None:
        """Refill the radio budgets."""
        self.radio_left = [RADIO_PER_TICK] * len(self.radio_left)

    def split(self, i: int, data: bytes, signer: Signer | None,
              reject: Callable[[str], None]) -> list:
        """The frames of one datagram within vehicle ``i``'s input budget (see module);
        every rejected piece calls ``reject(kind)``."""
        now = time.monotonic()
        left = min(INPUT_BURST, self.input_left[i] + INPUT_UNITS_PER_S * (now - self.input_wall[i]))
        self.input_wall[i] = now
        self.input_left[i] = left
        drop = self.dropped[i]
        if left <= 0:
            drop["input_datagrams"] += 1
            drop["input_bytes"] += len(data)
            return []
        pieces = [0]

        def counted(kind: str) -> None:
            pieces[0] += 1
            reject(kind)
        scan = scan_frames(data, signer, counted, limit=int(left) + 1)
        frames = scan.frames
        self.input_left[i] = left - len(frames) - pieces[0]
        if scan.stop < len(data):
            drop["input_datagrams"] += 1
            drop["input_bytes"] += len(data) - scan.stop
        return frames

    def radio_room(self, i: int) -> bool:
        """May vehicle ``i`` put one more UTM_GLOBAL_POSITION on the radio this tick?"""
        if self.radio_left[i] <= 0:
            self.dropped[i]["radio"] += 1
            return False
        self.radio_left[i] -= 1
        return True

    def reply_room(self, i: int, queued: int) -> bool:
        """Is there room for one more reply on a link with ``queued`` waiting?"""
        if queued >= REPLY_QUEUE_MAX:
            self.dropped[i]["replies"] += 1
            return False
        return True

    def summary(self) -> dict:
        tot = {k: sum(d[k] for d in self.dropped) for k in DROP_KINDS}
        return {"dropped_total": tot, "dropped_per_vehicle": self.dropped}

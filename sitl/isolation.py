"""Isolation of the simulated vehicles (a mixin of :class:`sitl.server.SitlServer`): one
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
- **Paced parameter lists**: PARAM_REQUEST_LIST starts (a repeated one restarts) one
  stream per link that sends ``PARAM_BURST`` PARAM_VALUE per tick, as PX4's
  MavlinkParametersManager sends at most 20 per pass of its loop on UDP links and
  restarts its list when asked again.

The counters are in the run summary (``dropped_per_vehicle``, ``dropped_total``) and in
the line ``uavtraffic sitl`` prints when it stops.
"""
from __future__ import annotations

import time

from sitl.framescan import scan_frames

INPUT_UNITS_PER_S = 3000.0
INPUT_BURST = 600.0
RADIO_PER_TICK = 100
REPLY_QUEUE_MAX = 256
PARAM_BURST = 20
DROP_KINDS = ("input_datagrams", "input_bytes", "radio", "replies")


class Isolation:
    """Budgets, bounded queues and paced parameter streams (state set by ``_iso_init``)."""

    def _iso_init(self, n: int) -> None:
        self._input_left = [INPUT_BURST] * n
        self._input_wall = [time.monotonic()] * n
        self._radio_left = [RADIO_PER_TICK] * n
        self.dropped = [dict.fromkeys(DROP_KINDS, 0) for _ in range(n)]
        self._param_streams: dict = {}          # (vehicle, link name) -> [link, next index]

    def _new_tick(self) -> None:
        """Refill the radio budgets and send the next slice of every parameter stream."""
        self._radio_left = [RADIO_PER_TICK] * len(self._radio_left)
        for key, st in list(self._param_streams.items()):
            i, (link, k) = key[0], st
            store = self.vehicles[i].params
            end = min(k + PARAM_BURST, len(store.names))
            for name in store.names[k:end]:
                self._reply(i, link, 22, store.value_payload(name))
            if end >= len(store.names):
                del self._param_streams[key]
            else:
                st[1] = end

    def _split_budgeted(self, i: int, data: bytes) -> list:
        """The frames of one datagram within vehicle ``i``'s input budget (see module)."""
        now = time.monotonic()
        left = min(INPUT_BURST, self._input_left[i] + INPUT_UNITS_PER_S * (now - self._input_wall[i]))
        self._input_wall[i] = now
        self._input_left[i] = left
        drop = self.dropped[i]
        if left <= 0:
            drop["input_datagrams"] += 1
            drop["input_bytes"] += len(data)
            return []
        pieces = [0]

        def reject(kind: str) -> None:
            pieces[0] += 1
            self._reject(i, kind)
        scan = scan_frames(data, self.signers[i], reject, limit=int(left) + 1)
        frames = scan.frames
        self._input_left[i] = left - len(frames) - pieces[0]
        if scan.stop < len(data):
            drop["input_datagrams"] += 1
            drop["input_bytes"] += len(data) - scan.stop
        return frames

    def _radio_room(self, i: int) -> bool:
        """May vehicle ``i`` put one more UTM_GLOBAL_POSITION on the radio this tick?"""
        if self._radio_left[i] <= 0:
            self.dropped[i]["radio"] += 1
            return False
        self._radio_left[i] -= 1
        return True

    def _reply_room(self, i: int, link) -> bool:
        """Is there room for one more reply on ``link``?"""
        if len(link.out) >= REPLY_QUEUE_MAX:
            self.dropped[i]["replies"] += 1
            return False
        return True

    def _start_param_stream(self, i: int, link) -> None:
        """PARAM_REQUEST_LIST: (re)start this link's paced stream at index 0."""
        self._param_streams[(i, link.name)] = [link, 0]

    def isolation_summary(self) -> dict:
        tot = {k: sum(d[k] for d in self.dropped) for k in DROP_KINDS}
        return {"dropped_total": tot, "dropped_per_vehicle": self.dropped}

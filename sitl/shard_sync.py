"""The SITL server's side of a split world (a part of :class:`sitl.server.SitlServer`):
at each tick it waits for the other shards' positions, trades the radio frames each
shard's receivers will hear, and after the world step publishes this shard's positions
and log samples.  Shard 0 writes the whole fleet's state to the run log, one tick late
(when the other shards' samples of that step have arrived).  The protocol and its
wire format: :mod:`sitl.shards`."""
from __future__ import annotations

from typing import Callable

import numpy as np

from sitl.context import Context
from sitl.shard_wire import (Sample, ShardError, pack_radio, pack_tick, shard_ranges,
                             unpack_radio, unpack_tick)
from sitl.shards import RADIO, TICK, ShardMesh

Sent = list[tuple[int, bytes, np.ndarray]]


class ShardSync:
    """State: the mesh, every shard's vehicles, and this step's log samples (shard 0:
    the whole fleet's, completed from the peers; another shard: its own rows)."""

    __slots__ = ("ctx", "mesh", "serve", "ranges", "own", "samples")

    def __init__(self, ctx: Context, mesh: ShardMesh, serve: Callable[[float], None]) -> None:
        cfg = ctx.cfg
        self.ctx = ctx
        self.mesh = mesh
        self.serve = serve                     # serve(waited_s) while the peers are awaited
        self.ranges = shard_ranges(cfg.n, cfg.shards)
        self.own = self.ranges[cfg.shard]
        self.samples: list[Sample] = []

    @property
    def peers(self) -> list[int]:
        return sorted(self.mesh.peers)

    def gather(self) -> bool:
        """Tick k: every peer's positions at t_k (and, on shard 0, its samples of the
        step that ended there, then written to the log).  False: a peer stopped."""
        ctx = self.ctx
        pos = ctx.airframes.pos
        for j in self.peers:
            body = self.mesh.receive(j, TICK, ctx.k, ctx.t, self.serve)
            if body is None:
                return False
            r = self.ranges[j]
            pos_j, samples = unpack_tick(body, len(r))
            pos[r.start:r.stop] = pos_j
            self._merge(j, samples)
        self._write_samples()
        return True

    def trade_radio(self, sent: Sent) -> Sent | None:
        """This shard's frames of tick k to the shards whose vehicles hear them; the
        frames of theirs this shard's vehicles hear.  None: a peer stopped."""
        ctx = self.ctx
        for j in self.peers:
            r = self.ranges[j]
            mine = [(s, raw, rx[(rx >= r.start) & (rx < r.stop)]) for s, raw, rx in sent]
            self.mesh.send(j, RADIO, ctx.k, pack_radio([e for e in mine if e[2].size]))
        heard = list(sent)
        for j in self.peers:             # no UDP served here: one process reads none either
            body = self.mesh.receive(j, RADIO, ctx.k, ctx.t)
            if body is None:
                return None
            heard += unpack_radio(body, self.own)
        return heard

    def publish(self) -> None:
        """After the step to t_k: this shard's positions (and, to shard 0, its samples)."""
        ctx = self.ctx
        o = self.own
        pos = ctx.airframes.pos[o.start:o.stop]
        for j in self.peers:
            samples = self.samples if j == 0 else []
            self.mesh.send(j, TICK, ctx.k, pack_tick(pos, samples))
        if ctx.cfg.shard != 0:
            self.samples = []

    def sample(self, t_s: float, pos: np.ndarray, vel: np.ndarray, modes: np.ndarray,
               targets_last: np.ndarray, targets_next: np.ndarray) -> None:
        """A log sample of this step: kept whole on shard 0, own rows elsewhere."""
        rows = slice(None) if self.ctx.cfg.shard == 0 else slice(self.own.start, self.own.stop)
        self.samples.append(Sample(t_s, pos[rows].copy(), vel[rows].copy(), modes[rows].copy(),
                                   targets_last[rows].copy(), targets_next[rows].copy()))

    def _merge(self, j: int, samples: list[Sample]) -> None:
        if self.ctx.cfg.shard != 0:
            return
        if len(samples) != len(self.samples):
            raise ShardError(f"shard {j} sent {len(samples)} log samples for a step with "
                             f"{len(self.samples)}")
        r = slice(self.ranges[j].start, self.ranges[j].stop)
        for mine, theirs in zip(self.samples, samples):
            if abs(mine.t_s - theirs.t_s) > 1e-9:
                raise ShardError(f"shard {j} sampled t = {theirs.t_s} s, this shard "
                                 f"t = {mine.t_s} s")
            for a, b in ((mine.pos, theirs.pos), (mine.vel, theirs.vel),
                         (mine.modes, theirs.modes), (mine.targets_last, theirs.targets_last),
                         (mine.targets_next, theirs.targets_next)):
                a[r] = b

    def _write_samples(self) -> None:
        ctx = self.ctx
        if ctx.cfg.shard != 0:
            return
        samples, self.samples = self.samples, []
        if ctx.log is None:
            return
        for s in samples:
            ctx.log.state(s.t_s, s.pos, s.vel, s.modes)
            ctx.log.targets(s.t_s, s.targets_last, s.targets_next)

    def close(self, failure: str | None = None) -> None:
        """The last word to the peers (BYE, or FAIL with ``failure``); on a clean stop
        shard 0 first takes in the last step's samples, and writes them only if every
        peer sent its part."""
        drained: set[int] = set()

        def drain(j: int, body: bytes) -> None:
            try:
                self._merge(j, unpack_tick(body, len(self.ranges[j]))[1])
                drained.add(j)
            except ShardError:
                pass

        pending = failure is None and self.ctx.cfg.shard == 0 and bool(self.samples)
        self.mesh.close(failure, self.ctx.k, drain if pending else None)
        if pending and drained == set(range(1, self.ctx.cfg.shards)):
            self._write_samples()
        self.samples = []

"""Two chunk streams in one MCAP file: the compact channels apart from the bulk.

The run's own readers (metrics, plot, replay's fleet state) want only the compact channels
(fleet state, targets, events, metrics: a few percent of the bytes); the Foxglove scene and
map channels and the raw MAVLink are the rest.  Each group is written into chunks of its
own, so a reader decompresses only the compact chunks.  MCAP allows chunks whose time
ranges overlap; every chunk keeps its message indexes (Foxglove's indexed reader needs them).

The mcap package's Writer has one chunk builder; :class:`GroupedWriter` keeps one per group
and hands the Writer the one in use (its name-mangled attribute, checked by the tests).
"""
from __future__ import annotations

from typing import BinaryIO

from mcap._chunk_builder import ChunkBuilder
from mcap.writer import CompressionType, Writer

COMPACT, BULK = 0, 1
_SLOT = "_Writer__chunk_builder"


class GroupedWriter(Writer):
    """An mcap Writer whose messages go to the chunks of the group chosen by :meth:`use`."""

    def __init__(self, stream: BinaryIO, chunk_size: int, bulk_chunk_size: int) -> None:
        super().__init__(stream, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        if not isinstance(getattr(self, _SLOT, None), ChunkBuilder):
            raise RuntimeError("this mcap version's Writer keeps no chunk builder to swap")
        self._builders = [getattr(self, _SLOT), ChunkBuilder()]
        self._sizes = [chunk_size, bulk_chunk_size]
        self._group = COMPACT

    @property
    def group(self) -> int:
        """The group records go to now."""
        return self._group

    def use(self, group: int) -> None:
        """Send the following records (messages, channels, schemas) to ``group``'s chunks."""
        if group != self._group:
            setattr(self, _SLOT, self._builders[group])
            self._Writer__chunk_size = self._sizes[group]
            self._group = group

    def add_message(self, channel_id: int, log_time: int, data: bytes, publish_time: int,
                    sequence: int = 0) -> None:
        """Add one message to the group in use; when that fills a bulk chunk, the compact
        chunk in progress is written with it, so a file cut off after the bulk chunk (a
        killed SITL) still holds the fleet state up to that time (a fast lockstep run can
        fill a bulk chunk before the time-based flush comes)."""
        bulk = self._builders[BULK]
        before = bulk.num_messages
        super().add_message(channel_id, log_time, data, publish_time, sequence)
        if self._group == BULK and bulk.num_messages <= before:
            self.use(COMPACT)
            super().flush()
            self.use(BULK)

    def flush(self) -> None:
        """Finish both groups' chunks in progress and push them to the stream."""
        group = self._group
        for g in (COMPACT, BULK):
            self.use(g)
            super().flush()
        self.use(group)

    def finish(self) -> None:
        self.use(BULK)
        super().flush()
        self.use(COMPACT)
        super().finish()

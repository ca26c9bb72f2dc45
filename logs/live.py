"""Live view: a run log's channels over the Foxglove WebSocket protocol (foxglove-sdk).

:class:`LiveServer` wraps the official foxglove-sdk server.  The run log writer
(:class:`logs.mcap_log.RunLogWriter`) registers every channel it writes to its MCAP file on
the live server too and hands it every message, so a viewer sees exactly the channels the
log carries.  Publishing never blocks: the SDK queues up to ``backlog`` messages per viewer
and drops the oldest when a viewer falls behind, so a stalled viewer cannot stall a run.
:func:`serve_log` plays a recorded log to the same server at its recorded timing.
"""
from __future__ import annotations

import sys
import time
from dataclasses import dataclass
from typing import Any

from logs.errors import usage_errors

DEFAULT_PORT = 8765          # Foxglove's default WebSocket port
DEFAULT_HOST = "127.0.0.1"
# The live view of a large fleet carries about what a LIVE_FULL_N-vehicle fleet's does, so a
# viewer keeps up (docs/logs.md, "Large fleets"): above it every channel but those below is
# served at every k-th message, k = ceil(N / LIVE_FULL_N), and the raw MAVLink not at all.
LIVE_FULL_N = 200
LIVE_EVERY_MESSAGE = frozenset({"/uavtraffic/events", "/uavtraffic/metrics", "/log",
                                "/scene/vehicles"})


def live_decimation(n_vehicles: int) -> int:
    """k: the live view serves every k-th message of a decimated channel."""
    return max(1, -(-int(n_vehicles) // LIVE_FULL_N))


def live_every(topic: str, message_encoding: str, n_vehicles: int) -> int | None:
    """Serve every how-many-th message of a channel live; None: not at all."""
    k = live_decimation(n_vehicles)
    if k > 1 and message_encoding == "mavlink":
        return None
    return 1 if topic in LIVE_EVERY_MESSAGE else k


@dataclass(frozen=True)
class SchemaSpec:
    """A channel schema as MCAP and the Foxglove protocol both describe it."""

    name: str
    encoding: str
    data: bytes


class LiveServer:
    """A foxglove-sdk WebSocket server in this process, with its own channel context."""

    def __init__(self, port: int = DEFAULT_PORT, host: str = DEFAULT_HOST,
                 name: str = "uavtraffic", backlog: int = 1024,
                 playback_range_ns: tuple[int, int] | None = None) -> None:
        import foxglove

        self._ctx = foxglove.Context()
        try:
            self._server = foxglove.start_server(
                name=name, host=host, port=port, context=self._ctx,
                message_backlog_size=backlog, playback_time_range=playback_range_ns)
        except Exception as exc:                  # the SDK raises RuntimeError on bind errors
            raise ValueError(f"cannot serve Foxglove on {host}:{port}: {exc}") from None
        self.host = host
        self._channels: list[Any] = []

    @property
    def port(self) -> int:
        return int(self._server.port)

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def add_channel(self, topic: str, message_encoding: str, schema: SchemaSpec | None,
                    metadata: dict[str, str] | None = None) -> int:
        """Advertise a channel; returns its handle for :meth:`publish`."""
        import foxglove

        fs = None if schema is None else foxglove.Schema(name=schema.name,
                                                         encoding=schema.encoding,
                                                         data=schema.data)
        ch = self._ctx._create_channel(topic, message_encoding=message_encoding, schema=fs,
                                       metadata=dict(metadata or {}))
        self._channels.append(ch)
        return len(self._channels) - 1

    def publish(self, handle: int, log_time_ns: int, data: bytes) -> None:
        """Hand one message to every subscribed viewer (never blocks)."""
        ch = self._channels[handle]
        if ch.has_sinks():
            ch.log(data, log_time_ns)

    def has_viewer(self) -> bool:
        """Some viewer is subscribed to some channel."""
        return any(ch.has_sinks() for ch in self._channels)

    def close(self, grace_s: float = 1.0) -> None:
        """Stop serving.  The SDK's stop waits (about 50 s) for viewers whose socket is
        full; a viewer that stopped reading must not hold the run, so wait ``grace_s`` at
        most and let the stop finish in the background (or with the process)."""
        import threading

        for ch in self._channels:
            ch.close()
        stopper = threading.Thread(target=self._server.stop, daemon=True)
        stopper.start()
        stopper.join(grace_s)


def serve_log(path: str, server: LiveServer, speed: float = 1.0, wait: bool = True,
              linger_s: float = 2.0) -> int:
    """Publish the messages of a recorded log at its recorded timing / ``speed``, once a
    viewer has subscribed (``wait``), decimated like the live view of the same fleet
    (:func:`live_every`); returns the number published."""
    from mcap.reader import make_reader

    if not speed > 0:
        raise ValueError("speed must be > 0")
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        if summary is None:
            raise ValueError(f"{path}: no summary (a truncated log); cannot serve it")
        run = next((m.metadata for m in reader.iter_metadata() if m.name == "uavtraffic.run"),
                   {})
        n = int(run.get("n_vehicles", 1))
        handles, every, seen = {}, {}, {}
        for cid, ch in summary.channels.items():
            k = live_every(ch.topic, ch.message_encoding, n)
            if k is None:
                continue
            sc = summary.schemas.get(ch.schema_id)
            spec = None if sc is None else SchemaSpec(sc.name, sc.encoding, bytes(sc.data))
            handles[cid] = server.add_channel(ch.topic, ch.message_encoding, spec,
                                              dict(ch.metadata))
            every[cid], seen[cid] = k, 0
        while wait and not server.has_viewer():      # nothing is sent before someone looks
            time.sleep(0.05)
        if wait:
            time.sleep(0.5)        # the viewer's other subscriptions arrive in the same burst
        count, t_first, wall0 = 0, None, 0.0
        for _, channel, message in reader.iter_messages(log_time_order=True):
            cid = channel.id
            if cid not in handles:
                continue
            seen[cid] += 1
            if (seen[cid] - 1) % every[cid]:
                continue
            if t_first is None:
                t_first, wall0 = message.log_time, time.monotonic()
            delay = wall0 + (message.log_time - t_first) / 1e9 / speed - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            server.publish(handles[cid], message.log_time, message.data)
            count += 1
    time.sleep(linger_s)           # let the viewer drain its queue before the server stops
    return count


def open_live(port: int | None, host: str, command: str) -> LiveServer | None:
    """The live server the flags ask for (None without them); says where it listens."""
    if port is None:
        return None
    with usage_errors():                         # the port the user chose is taken
        server = LiveServer(port, host)
    sys.stderr.write(f"uavtraffic {command}: Foxglove live view on {server.url}\n")
    sys.stderr.flush()
    return server

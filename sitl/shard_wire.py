"""The wire format of the shard mesh (sitl.shards) and the rules both ends share: which
vehicles each shard flies, its address and its log, and the binary bodies of the tick
messages (little endian; numpy arrays as raw rows).  A body that does not parse is the
sender's failure (:class:`ShardError`), not a crash of the receiver."""
from __future__ import annotations

import struct
from dataclasses import dataclass

import numpy as np

U32 = struct.Struct("<I")
RADIO_ENTRY = struct.Struct("<III")


class ShardError(RuntimeError):
    """A peer shard failed while the world was running (not a usage error)."""


def shard_ranges(n: int, shards: int) -> list[range]:
    """The vehicles of each shard: consecutive, sizes differing by at most one."""
    if shards < 1:
        raise ValueError(f"--shards {shards}: give at least 1")
    if shards > n:
        raise ValueError(f"--shards {shards} is more than --n {n}: each shard needs a vehicle")
    return [range(k * n // shards, (k + 1) * n // shards) for k in range(shards)]


def parse_address(text: str) -> tuple[str, int]:
    """HOST:PORT of a shard's TCP listener."""
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"shard address {text!r} is not HOST:PORT")
    return host, int(port)


@dataclass(frozen=True)
class Sample:
    """One log sample of a shard's own vehicles (rows ``lo:hi`` of the fleet)."""

    t_s: float
    pos: np.ndarray
    vel: np.ndarray
    modes: np.ndarray
    targets_last: np.ndarray
    targets_next: np.ndarray


def pack_tick(pos_own: np.ndarray, samples: list[Sample]) -> bytes:
    parts = [U32.pack(len(samples)), np.ascontiguousarray(pos_own, "<f8").tobytes()]
    for s in samples:
        parts += [struct.pack("<d", s.t_s)] + [np.ascontiguousarray(a, "<f8").tobytes()
                                               for a in (s.pos, s.vel, s.targets_last,
                                                         s.targets_next)]
        parts.append(np.ascontiguousarray(s.modes, np.uint8).tobytes())
    return b"".join(parts)


def unpack_tick(body: bytes, m: int) -> tuple[np.ndarray, list[Sample]]:
    """The positions and samples of a peer with ``m`` vehicles."""
    try:
        return _unpack_tick(body, m)
    except (ValueError, struct.error) as exc:
        raise ShardError(f"a TICK that does not parse ({exc})") from None


def _unpack_tick(body: bytes, m: int) -> tuple[np.ndarray, list[Sample]]:
    (count,) = U32.unpack_from(body)
    off = U32.size

    def rows(width: int = 3) -> np.ndarray:
        nonlocal off
        a = np.frombuffer(body, "<f8", m * width, off).reshape(m, width)
        off += 8 * m * width
        return a

    pos = rows()
    if count > 64:
        raise ValueError(f"{count} samples in one tick")
    samples = []
    for _ in range(count):
        (t,) = struct.unpack_from("<d", body, off)
        off += 8
        p, v, tl, tn = rows(), rows(), rows(), rows()
        modes = np.frombuffer(body, np.uint8, m, off)
        off += m
        samples.append(Sample(t, p, v, modes, tl, tn))
    return pos, samples


def pack_radio(entries: list[tuple[int, bytes, np.ndarray]]) -> bytes:
    parts = [U32.pack(len(entries))]
    for sender, raw, rx in entries:
        parts += [RADIO_ENTRY.pack(sender, rx.size, len(raw)),
                  np.ascontiguousarray(rx, "<u4").tobytes(), raw]
    return b"".join(parts)


def unpack_radio(body: bytes, own: range) -> list[tuple[int, bytes, np.ndarray]]:
    """The frames a peer sent for this shard's vehicles ``own`` (receivers checked)."""
    try:
        out = _unpack_radio(body)
    except (ValueError, struct.error) as exc:
        raise ShardError(f"a RADIO that does not parse ({exc})") from None
    for _, _, rx in out:
        if rx.size and (rx.min() < own.start or rx.max() >= own.stop):
            raise ShardError(f"a RADIO for vehicles outside {own.start}..{own.stop - 1}")
    return out


def _unpack_radio(body: bytes) -> list[tuple[int, bytes, np.ndarray]]:
    (count,) = U32.unpack_from(body)
    off = U32.size
    out = []
    for _ in range(count):
        sender, nrx, nraw = RADIO_ENTRY.unpack_from(body, off)
        off += 12
        rx = np.frombuffer(body, "<u4", nrx, off).astype(np.int64)
        off += 4 * nrx
        if off + nraw > len(body):
            raise ValueError("a frame runs past the end")
        out.append((sender, bytes(body[off:off + nraw]), rx))
        off += nraw
    return out


def shard_log(path: str | None, k: int) -> str | None:
    """Shard k's own log: shard 0 writes the run log (the whole fleet's state and its own
    vehicles' MAVLink), shard k > 0 its vehicles' MAVLink to ``<log>.shard<k>.mcap``."""
    if not path or k == 0:
        return path
    stem = path[:-5] if path.endswith(".mcap") else path
    return f"{stem}.shard{k}.mcap"


def config_difference(mine: dict, theirs: object) -> str | None:
    """The first setting two shards of one world disagree on, in words (None: none)."""
    if not isinstance(theirs, dict):
        return "its settings are not a JSON object"
    for key in sorted(set(mine) | set(theirs)):
        if mine.get(key) != theirs.get(key):
            return f"{key} is {theirs.get(key)!r} there and {mine.get(key)!r} here"
    return None



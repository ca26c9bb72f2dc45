"""Read a run's MCAP log back into numpy fast, also from files a killed run left behind.

The scan walks the top-level records only (chunks and their message indexes), so the
fleet-state messages are sliced straight out of each decompressed chunk and turned into
arrays with one ``np.frombuffer`` — no per-message decoding.  Works without the summary
section (SIGKILLed writer): everything up to the last complete chunk is recovered.
"""
from __future__ import annotations

import json
import mmap
import os
import struct
import zlib
from dataclasses import dataclass, field
from typing import Any, Iterator

import numpy as np
import zstandard

from logs.mcap_log import (EVENTS_TOPIC, HEADER, RUN_METADATA, STATE_MAGIC, STATE_TOPIC,
                           SUMMARY_METADATA, TARGETS_MAGIC, TARGETS_TOPIC)

MAGIC = b"\x89MCAP0\r\n"
OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 0x02, 0x03, 0x04, 0x05, 0x06
OP_MESSAGE_INDEX, OP_METADATA, OP_DATA_END = 0x07, 0x0C, 0x0F
OP_CHUNK_INDEX, OP_STATISTICS, OP_METADATA_INDEX = 0x08, 0x0B, 0x0D
_REC = struct.Struct("<BQ")
_MSG = struct.Struct("<HIQQ")          # channel, sequence, log_time, publish_time
_CHUNK = struct.Struct("<QQQI")        # start, end, uncompressed size, uncompressed crc
_U16, _U32, _U64 = struct.Struct("<H"), struct.Struct("<I"), struct.Struct("<Q")
_FOOTER = struct.Struct("<BQQQI")      # opcode, length, summary start, offsets start, crc
_CHUNK_INDEX = struct.Struct("<QQQQ")  # start, end, chunk record offset, its length
_STATS = struct.Struct("<QHIIIIQQ")    # messages, schemas, channels, …, start, end
_OFFSETS = np.dtype([("ch", "<u2"), ("off", "<u8")])       # message_index_offsets entries


@dataclass
class Chunk:
    """One chunk record: where its content lives and its message indexes by channel."""

    offset: int                 # content offset in the file
    length: int
    start_ns: int
    end_ns: int
    index: dict[int, tuple[int, int]] = field(default_factory=dict)  # ch → (offset, count)
    index_complete: bool = True


@dataclass
class Scan:
    """The top-level structure of an MCAP file."""

    path: str
    size: int
    metadata: dict[str, dict[str, str]]
    chunks: list[Chunk]
    complete: bool              # data end + footer present
    tail_bytes: int             # bytes of a partial record at the end (truncated files)
    channels: dict[int, dict[str, Any]] = field(default_factory=dict)
    counts: dict[int, int] | None = None    # messages per channel (summary statistics)


@dataclass
class RunLog:
    """A run loaded from its log.  Arrays are shaped (T, N, …) at the fleet-state samples."""

    times_s: np.ndarray          # (T,) s
    pos_ned_m: np.ndarray        # (T, N, 3) m
    vel_ned_m_s: np.ndarray      # (T, N, 3) m/s
    mode: np.ndarray             # (T, N) uint8
    target_times_s: np.ndarray   # (K,) s, times the targets changed
    target_last_ned_m: np.ndarray   # (K, N, 3) m, as logged at target_times_s
    target_next_ned_m: np.ndarray   # (K, N, 3) m
    events: list[dict]           # {t_s, vehicle, kind, text}
    config: dict
    metadata: dict[str, str]     # uavtraffic.run metadata (source, versions, seed, …)
    summary: dict | None         # what the run wrote at close (None if killed)
    truncated: bool
    missing: str | None          # human-readable description of what is missing
    file_size: int = 0
    interrupted_at_s: float | None = None   # a well-closed log that stopped before its end
    _filled: tuple[np.ndarray, np.ndarray] | None = field(default=None, repr=False)

    def targets_at(self, samples: slice = slice(None)) -> tuple[np.ndarray, np.ndarray]:
        """Last and next targets in force at the state samples ``samples`` (NaN before the
        first), shaped (T', N, 3)."""
        return _forward_fill(self.times_s[samples], self.target_times_s,
                             self.target_last_ned_m, self.target_next_ned_m, self.n_vehicles)

    @property
    def tgt_last_ned_m(self) -> np.ndarray:
        """(T, N, 3) m: the last targets forward-filled to times_s (built on first use)."""
        if self._filled is None:
            self._filled = self.targets_at()
        return self._filled[0]

    @property
    def tgt_next_ned_m(self) -> np.ndarray:
        """(T, N, 3) m: the next targets forward-filled to times_s."""
        if self._filled is None:
            self._filled = self.targets_at()
        return self._filled[1]

    @property
    def complete(self) -> bool:
        """The file is whole and the run flew the time its configuration asked for."""
        return not self.truncated and self.interrupted_at_s is None

    @property
    def n_vehicles(self) -> int:
        return int(self.pos_ned_m.shape[1])

    @property
    def duration_s(self) -> float:
        return float(self.times_s[-1] - self.times_s[0]) if len(self.times_s) else 0.0


def _string(buf: Any, off: int) -> tuple[str, int]:
    (n,) = _U32.unpack_from(buf, off)
    return bytes(buf[off + 4:off + 4 + n]).decode(), off + 4 + n


def _map(buf: Any, off: int) -> tuple[dict[str, str], int]:
    (n,) = _U32.unpack_from(buf, off)
    end, off, out = off + 4 + n, off + 4, {}
    while off < end:
        k, off = _string(buf, off)
        v, off = _string(buf, off)
        out[k] = v
    return out, end


def _channel(buf: Any, off: int) -> dict[str, Any]:
    cid, sid = struct.unpack_from("<HH", buf, off)
    topic, off = _string(buf, off + 4)
    enc, off = _string(buf, off)
    meta, _ = _map(buf, off)
    return {"id": cid, "schema_id": sid, "topic": topic, "encoding": enc, "metadata": meta}


def _open(path: str) -> tuple[int, mmap.mmap]:
    """Size and map of an MCAP file.  Raises ValueError for missing/non-MCAP/empty files."""
    if not os.path.isfile(path):
        raise ValueError(f"{path}: no such file")
    size = os.path.getsize(path)
    with open(path, "rb") as f:
        if size < len(MAGIC) or f.read(len(MAGIC)) != MAGIC:
            raise ValueError(f"{path}: not an MCAP file (bad magic)")
        if size < 64:
            raise ValueError(f"{path}: MCAP file truncated beyond repair ({size} bytes)")
        return size, mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ)


def scan_summary(path: str | os.PathLike, topics: set[str] | None = None,
                 channel_ids: set[int] | None = None) -> tuple[Scan, mmap.mmap]:
    """:func:`scan` from the summary section of a finished file (footer → chunk, metadata
    and statistics records), without walking the data section; the chunks' message indexes
    are looked up for the channels of ``topics`` and ``channel_ids`` only (neither: none).
    A file without a usable summary (killed writer, other writers) is walked by :func:`scan`."""
    path = os.fspath(path)
    size, mm = _open(path)
    foot = size - len(MAGIC) - _FOOTER.size
    op, _, start, offsets, crc = _FOOTER.unpack_from(mm, foot)
    if op == OP_FOOTER and mm[size - len(MAGIC):] == MAGIC and len(MAGIC) < start < foot:
        if crc and zlib.crc32(mm[foot:foot + _FOOTER.size - 4],
                               zlib.crc32(mm[start:foot])) != crc:
            mm.close()
            raise ValueError(f"{path}: corrupt MCAP summary (CRC mismatch)")
        try:
            return _from_summary(path, size, mm, start, foot, topics or set(),
                                 channel_ids or set()), mm
        except (ValueError, struct.error, UnicodeDecodeError, KeyError, IndexError):
            pass                                  # a summary this reader does not follow
    mm.close()
    return scan(path)


def _from_summary(path: str, size: int, mm: mmap.mmap, start: int, foot: int,
                  topics: set[str], channel_ids: set[int]) -> Scan:
    channels: dict[int, dict[str, Any]] = {}
    counts: dict[int, int] = {}
    index_at: list[int] = []
    meta_at: list[int] = []
    pos = start
    while pos < foot:
        op, length = _REC.unpack_from(mm, pos)
        body = pos + 9
        if op == OP_CHANNEL:
            ch = _channel(mm, body)
            channels[ch["id"]] = ch
        elif op == OP_CHUNK_INDEX:
            index_at.append(body)
        elif op == OP_METADATA_INDEX:
            meta_at.append(_U64.unpack_from(mm, body)[0])
        elif op == OP_STATISTICS:
            n_map = _U32.unpack_from(mm, body + _STATS.size)[0]
            e = np.frombuffer(mm, _OFFSETS, n_map // 10, body + _STATS.size + 4)
            counts = dict(zip(e["ch"].tolist(), e["off"].tolist()))
        pos = body + length
    if not index_at or not meta_at:
        raise ValueError("summary without chunk or metadata indexes")
    meta: dict[str, dict[str, str]] = {}
    for off in meta_at:
        if _REC.unpack_from(mm, off)[0] != OP_METADATA:
            raise ValueError("bad metadata index")
        name, o = _string(mm, off + 9)
        meta[name], _ = _map(mm, o)
    wanted = np.array([c for c, ch in channels.items()
                       if ch["topic"] in topics or c in channel_ids], dtype="<u2")
    chunks = []
    for body in index_at:
        t0, t1, at, length = _CHUNK_INDEX.unpack_from(mm, body)
        if _REC.unpack_from(mm, at)[0] != OP_CHUNK:
            raise ValueError("bad chunk index")
        c = Chunk(at + 9, length - 9, t0, t1)
        n_map = _U32.unpack_from(mm, body + _CHUNK_INDEX.size)[0]
        e = np.frombuffer(mm, _OFFSETS, n_map // 10, body + _CHUNK_INDEX.size + 4)
        for k in np.flatnonzero(np.isin(e["ch"], wanted)).tolist():
            rec = int(e["off"][k])                   # the channel's MessageIndex record
            nb = _U32.unpack_from(mm, rec + 11)[0]
            c.index[int(e["ch"][k])] = (rec + 15, nb // 16)
        chunks.append(c)
    chunks.sort(key=lambda c: c.offset)
    return Scan(path, size, meta, chunks, True, 0, channels, counts)


def scan(path: str | os.PathLike) -> tuple[Scan, mmap.mmap]:
    """Walk the top-level records.  Raises ValueError for missing/non-MCAP/empty files."""
    path = os.fspath(path)
    size, mm = _open(path)
    meta: dict[str, dict[str, str]] = {}
    chunks: list[Chunk] = []
    pos, complete, tail = len(MAGIC), False, 0
    unpack = _REC.unpack_from
    while pos + 9 <= size:
        op, length = unpack(mm, pos)
        body = pos + 9
        if body + length > size:
            tail = size - pos
            break
        if op == OP_MESSAGE_INDEX and chunks:
            (ch,) = _U16.unpack_from(mm, body)
            (nb,) = _U32.unpack_from(mm, body + 2)
            chunks[-1].index[ch] = (body + 6, nb // 16)
        elif op == OP_CHUNK:
            start, end, _, _ = _CHUNK.unpack_from(mm, body)
            chunks.append(Chunk(body, length, start, end))
        elif op == OP_METADATA:
            name, off = _string(mm, body)
            meta[name], _ = _map(mm, off)
        elif op == OP_DATA_END:
            complete = size >= len(MAGIC) * 2 and mm[size - len(MAGIC):] == MAGIC
            break
        elif op == 0 or 0x0F < op < 0x80:
            raise ValueError(f"{path}: corrupt MCAP record (opcode 0x{op:02x} at byte {pos})")
        pos = body + length
    else:
        tail = size - pos
    if not complete and size >= 16 and mm[size - len(MAGIC):] == MAGIC:
        raise ValueError(f"{path}: corrupt MCAP file (bad record at byte {pos})")
    if not complete and chunks:
        chunks[-1].index_complete = False
    return Scan(path, size, meta, chunks, complete, tail), mm


# (path, inode) → (bytes walked, newest chunk end ns, start epoch ns)
_WALKED: dict[tuple[str, int], tuple[int, int, int | None]] = {}


def logged_until_s(path: str | os.PathLike) -> float | None:
    """Vehicle time the newest flushed chunk of a log (possibly still being written)
    reaches; None while there is none.  Cheap: chunk bodies are skipped, and a log that is
    asked again is walked on from where the last call stopped (it only grows)."""
    path = os.fspath(path)
    try:
        size, mm = _open(path)
        key = (path, os.stat(path).st_ino)
    except (ValueError, OSError):
        return None
    pos, end, start = _WALKED.get(key, (len(MAGIC), -1, None))
    if pos > size:
        pos, end, start = len(MAGIC), -1, None
    try:
        while pos + 9 <= size:
            op, length = _REC.unpack_from(mm, pos)
            if pos + 9 + length > size or op == OP_DATA_END:
                break
            if op == OP_CHUNK:
                end = max(end, _CHUNK.unpack_from(mm, pos + 9)[1])
            elif op == OP_METADATA and start is None:
                name, off = _string(mm, pos + 9)
                if name == RUN_METADATA:
                    start = int(_map(mm, off)[0].get("start_epoch_ns", 0)) or None
            pos += 9 + length
    except (struct.error, UnicodeDecodeError, ValueError):
        return None
    finally:
        mm.close()
    _WALKED[key] = (pos, end, start)
    return None if end < 0 or start is None else (end - start) / 1e9


_dctx = zstandard.ZstdDecompressor()


def chunk_records(mm: Any, c: Chunk, path: str = "", validate_crc: bool = True) -> bytes:
    """The decompressed records of a chunk (CRC checked)."""
    try:
        _, _, usize, crc = _CHUNK.unpack_from(mm, c.offset)
        comp, off = _string(mm, c.offset + _CHUNK.size)
        (n,) = _U64.unpack_from(mm, off)
        raw = mm[off + 8:off + 8 + n]
        if comp == "zstd":
            data = _dctx.decompress(raw, max_output_size=usize)
        elif comp == "":
            data = bytes(raw)
        else:
            raise ValueError(f"unsupported chunk compression {comp!r}")
    except (zstandard.ZstdError, struct.error, UnicodeDecodeError) as exc:
        raise ValueError(f"{path}: corrupt chunk at byte {c.offset} ({exc})") from None
    if len(data) != usize or (validate_crc and crc and zlib.crc32(data) != crc):
        raise ValueError(f"{path}: corrupt chunk at byte {c.offset} (CRC mismatch)")
    return data


def iter_chunk_records(data: bytes) -> Iterator[tuple[int, int, int]]:
    """(opcode, body offset, length) of each record in decompressed chunk data."""
    pos, size = 0, len(data)
    while pos + 9 <= size:
        op, length = _REC.unpack_from(data, pos)
        yield op, pos + 9, length
        pos += 9 + length


def messages_of(mm: Any, c: Chunk, data: bytes, channel_ids: set[int], views: bool = False
                ) -> Iterator[tuple[int, int, bytes]]:
    """(channel, log_time, payload) of the wanted channels in one chunk, in file order
    (``views``: payloads as memoryviews of the chunk, not copies)."""
    if views:
        data = memoryview(data)
    if c.index_complete:
        hits = []
        for ch in channel_ids:
            if ch in c.index:
                off, cnt = c.index[ch]
                idx = np.frombuffer(mm, dtype="<u8", count=2 * cnt, offset=off).reshape(cnt, 2)
                hits.extend((int(o), ch) for o in idx[:, 1])
        hits.sort()
        if not hits or hits[-1][0] + 9 + _MSG.size <= len(data):
            for o, ch in hits:
                (length,) = _U64.unpack_from(data, o + 1)
                _, _, log_time, _ = _MSG.unpack_from(data, o + 9)
                yield ch, log_time, data[o + 9 + _MSG.size:o + 9 + length]
            return
        # an index pointing past the chunk's records (a writer interrupted mid-chunk):
        # trust the records themselves
    for op, body, length in iter_chunk_records(data):
        if op == OP_MESSAGE and length >= _MSG.size:
            ch, _, log_time, _ = _MSG.unpack_from(data, body)
            if ch in channel_ids:
                yield ch, log_time, data[body + _MSG.size:body + length]


def iter_messages(sc: Scan, mm: Any, channel_ids: set[int], validate_crc: bool = True,
                  views: bool = False) -> Iterator[tuple[int, int, bytes]]:
    """(channel, log_time, payload) of the wanted channels over all chunks, in file order;
    chunks whose complete index holds none of them are not decompressed."""
    for c in sc.chunks:
        if c.index_complete and not any(ch in c.index for ch in channel_ids):
            continue
        data = chunk_records(mm, c, sc.path, validate_crc)
        yield from messages_of(mm, c, data, channel_ids, views)


def _arrays(payloads: list[Any], magic: bytes, parts: tuple[str, ...], path: str
            ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Decode same-layout raw array messages straight into contiguous (T, N, …) arrays
    (float64; ``mode`` uint8): one copy out of the decompressed chunks."""
    if not payloads:
        return np.zeros(0), {}
    m, _, item, n, _, _ = HEADER.unpack_from(payloads[0])
    if m != magic:
        raise ValueError(f"{path}: bad {magic.decode()} message header")
    width = {p: n if p == "mode" else 3 * n * item for p in parts}
    size = HEADER.size + sum(width.values())
    t_n = len(payloads)
    times = np.empty(t_n)
    out = {p: np.empty((t_n, n), np.uint8) if p == "mode" else np.empty((t_n, n, 3))
           for p in parts}
    flt = np.dtype(f"<f{item}")
    for i, pl in enumerate(payloads):
        if len(pl) != size:
            raise ValueError(f"{path}: {magic.decode()} messages of inconsistent size")
        times[i] = HEADER.unpack_from(pl)[5]
        off = HEADER.size
        for p in parts:
            if p == "mode":
                out[p][i] = np.frombuffer(pl, np.uint8, n, off)
            else:
                out[p][i] = np.frombuffer(pl, flt, 3 * n, off).reshape(n, 3)
            off += width[p]
    return times, out


def _forward_fill(times: np.ndarray, t_tg: np.ndarray, t_last: np.ndarray,
                  t_next: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """The targets in force at each state sample (NaN before the first)."""
    k = np.searchsorted(t_tg, times, side="right") - 1 if t_tg.size else np.full(times.size, -1)
    if k.size and k[0] >= 0:                     # in force from the first sample: one gather
        return t_last[k], t_next[k]
    last = np.full((times.size, n, 3), np.nan)
    nxt = np.full((times.size, n, 3), np.nan)
    ok = k >= 0
    if ok.any():
        last[ok], nxt[ok] = t_last[k[ok]], t_next[k[ok]]
    return last, nxt


def expected_duration_s(config: dict) -> float | None:
    """The run length the configuration asked for (10·L at v0), if derivable."""
    for key in ("duration_s", "t_end_s"):
        if config.get(key):
            return float(config[key])
    try:
        n, dim = float(config["n"]), float(config.get("dim", 2))
        return 10.0 * float(config["mfp_m"]) * n ** (1.0 / dim) / float(config["v0_m_s"])
    except (KeyError, TypeError, ValueError, ZeroDivisionError):
        return None


END_TOLERANCE_S = 1.0     # a run that ends within this of its configured end flew it all


def configured_end_s(config: dict) -> float | None:
    """The vehicle time the configuration said the run ends at (explicit keys only)."""
    for key in ("t_end_s", "duration_s"):
        try:
            if config.get(key):
                return float(config[key])
        except (TypeError, ValueError):
            return None
    return None


def interrupted_at(t_last: float, config: dict, summary: dict | None) -> float | None:
    """``t_last`` if a closed log stopped before its configured end (Ctrl-C, SIGTERM) or its
    summary says it was interrupted; None for a run that flew its whole length."""
    end = configured_end_s(config)
    if (summary or {}).get("interrupted") or (end is not None and t_last < end - END_TOLERANCE_S):
        return float(t_last)
    return None


def interrupted_text(t_s: float, config: dict) -> str:
    """``interrupted at t = 84.0 s of 506.0 s``."""
    end = configured_end_s(config)
    return f"interrupted at t = {t_s:.1f} s" + (f" of {end:.1f} s" if end else "")


def describe_missing(sc: Scan, t_last: float, config: dict) -> str | None:
    """One sentence on what a truncated file lacks (None for a whole file)."""
    if sc.complete:
        return None
    msg = (f"file truncated (no summary; run killed?): recovered {len(sc.chunks)} chunks up "
           f"to t={t_last:.1f} s, {sc.tail_bytes} trailing bytes unreadable")
    exp = expected_duration_s(config)
    if exp and exp > t_last:
        msg += f"; about {exp - t_last:.1f} s of the configured {exp:.1f} s missing"
    return msg


def run_metadata(sc: Scan) -> dict[str, str]:
    run = sc.metadata.get(RUN_METADATA)
    if run is None:
        raise ValueError(f"{sc.path}: not a uavtraffic run log (no {RUN_METADATA} metadata)")
    return run


def read_run(path: str | os.PathLike, *, validate_crc: bool = True) -> RunLog:
    """Load a run log: fleet state, targets (aligned to state times), events, config."""
    sc, mm = scan_summary(path, {STATE_TOPIC, TARGETS_TOPIC, EVENTS_TOPIC})
    try:
        run = run_metadata(sc)
        ids = {int(v): k for k, v in json.loads(run["channels"]).items()}
        by_topic: dict[str, list[bytes]] = {STATE_TOPIC: [], TARGETS_TOPIC: [], EVENTS_TOPIC: []}
        for ch, _, payload in iter_messages(sc, mm, set(ids), validate_crc, views=True):
            by_topic[ids[ch]].append(payload)
    finally:
        mm.close()
    config = json.loads(run.get("config", "{}"))
    n = int(run["n_vehicles"])
    times, st = _arrays(by_topic[STATE_TOPIC], STATE_MAGIC, ("pos", "vel", "mode"), sc.path)
    if times.size == 0:
        why = "truncated beyond repair" if not sc.complete else "empty"
        raise ValueError(f"{sc.path}: no fleet-state samples ({why})")
    t_tg, tg = _arrays(by_topic[TARGETS_TOPIC], TARGETS_MAGIC, ("last", "next"), sc.path)
    empty = np.zeros((0, n, 3))
    events = [json.loads(bytes(p)) for p in by_topic[EVENTS_TOPIC]]
    summ = sc.metadata.get(SUMMARY_METADATA)
    summary = json.loads(summ.get("summary", "{}")) if summ else None
    stop = interrupted_at(float(times[-1]), config, summary) if sc.complete else None
    return RunLog(times, st["pos"], st["vel"], st["mode"], t_tg, tg.get("last", empty),
                  tg.get("next", empty), events, config,
                  dict(run), summary, not sc.complete,
                  describe_missing(sc, float(times[-1]), config), sc.size, stop)

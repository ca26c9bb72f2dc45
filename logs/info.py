"""Summaries of a run log (``uavtraffic log info``) and metrics from a log alone."""
from __future__ import annotations

import json
import os
from collections import Counter
from typing import Any

from logs.mcap_log import MAVLINK_ENCODING, SUMMARY_METADATA
from logs.reader import (OP_CHANNEL, RunLog, Scan, chunk_records, describe_missing,
                         interrupted_at, interrupted_text, iter_chunk_records, _channel,
                         read_run, run_metadata, scan_summary)


def channels_and_counts(sc: Scan, mm: Any) -> tuple[dict[int, dict], Counter]:
    """All channels and per-channel message counts: from the summary of a finished file,
    else from the message indexes, decompressing a chunk only where an unknown channel
    appears (or the index is incomplete)."""
    if sc.counts is not None:
        return dict(sc.channels), Counter(sc.counts)
    channels: dict[int, dict] = {}
    counts: Counter = Counter()
    for c in sc.chunks:
        if not c.index_complete or any(ch not in channels for ch in c.index):
            data = chunk_records(mm, c, sc.path)
            for op, body, length in iter_chunk_records(data):
                if op == OP_CHANNEL:
                    ch = _channel(data, body)
                    channels[ch["id"]] = ch
                elif op == 0x05 and not c.index_complete:
                    counts[int.from_bytes(data[body:body + 2], "little")] += 1
        if c.index_complete:
            for ch, (_, cnt) in c.index.items():
                counts[ch] += cnt
    return channels, counts


def mavlink_channels(path: str) -> dict[int, dict]:
    """MAVLink channels of a log: id → channel dict (topic, metadata vehicle/link/direction)."""
    sc, mm = scan_summary(path)
    try:
        run_metadata(sc)
        channels, _ = channels_and_counts(sc, mm)
    finally:
        mm.close()
    return {k: v for k, v in channels.items() if v["encoding"] == MAVLINK_ENCODING}


def log_info(path: str) -> dict:
    """Vehicles, duration, channels and counts, configuration, completeness."""
    sc, mm = scan_summary(path)
    try:
        run = run_metadata(sc)
        channels, counts = channels_and_counts(sc, mm)
    finally:
        mm.close()
    config = json.loads(run.get("config", "{}"))
    t0 = min((c.start_ns for c in sc.chunks), default=0)
    t1 = max((c.end_ns for c in sc.chunks), default=0)
    start = int(run.get("start_epoch_ns", t0))
    topics = sorted(((channels.get(k, {}).get("topic", f"#{k}"),
                      channels.get(k, {}).get("encoding", "?"), v) for k, v in counts.items()))
    mav = [t for t in topics if t[1] == MAVLINK_ENCODING]
    other = [t for t in topics if t[1] != MAVLINK_ENCODING]
    summ = sc.metadata.get(SUMMARY_METADATA)
    end_s = (t1 - start) / 1e9 if sc.chunks else 0.0
    summary = json.loads(summ["summary"]) if summ and "summary" in summ else None
    stop = interrupted_at(end_s, config, summary) if sc.complete else None
    return {
        "file": path, "size_bytes": sc.size, "complete": sc.complete and stop is None,
        "interrupted_at_s": stop,
        "missing": describe_missing(sc, end_s, config) if stop is None
        else interrupted_text(stop, config) + "; the file is whole up to there",
        "source": run.get("source"), "n_vehicles": int(run["n_vehicles"]),
        "start_s": (t0 - start) / 1e9 if sc.chunks else 0.0, "end_s": end_s,
        "chunks": len(sc.chunks), "messages": int(sum(counts.values())),
        "channels": [{"topic": t, "encoding": e, "messages": n} for t, e, n in other],
        "mavlink": {"channels": len(mav), "messages": int(sum(n for *_, n in mav)),
                    "by_link": _by_link(mav)},
        "seed": run.get("seed"), "versions": json.loads(run.get("versions", "{}")),
        "config": config,
        "summary": summary,
        "metadata": sorted(sc.metadata),
    }


def _by_link(mav: list[tuple[str, str, int]]) -> dict[str, int]:
    out: Counter = Counter()
    for topic, _, n in mav:
        parts = topic.strip("/").split("/")
        out["/".join(parts[2:])] += n
    return dict(sorted(out.items()))


def format_info(info: dict) -> str:
    """Human-readable form of :func:`log_info`."""
    cfg = info["config"]
    lines = [f"{info['file']}: {info['size_bytes'] / 1e6:.2f} MB, source {info['source']}, "
             f"{info['n_vehicles']} vehicles, t = {info['start_s']:.1f} … {info['end_s']:.1f} s, "
             f"{info['chunks']} chunks, {info['messages']} messages",
             "status: complete" if info["complete"] else f"status: {info['missing']}"]
    keys = ("algo", "scenario", "dim", "n", "mfp_m", "v0_m_s", "duration_s", "seed")
    shown = {k: cfg[k] for k in keys if k in cfg}
    if shown:
        lines.append("config: " + ", ".join(f"{k}={v}" for k, v in shown.items()))
    lines.append("channels:")
    maps = [ch for ch in info["channels"] if ch["topic"].startswith("/map/v")]
    for ch in info["channels"]:
        if ch not in maps:
            lines.append(f"  {ch['topic']:<28} {ch['encoding']:<16} {ch['messages']:>9}")
    if maps:
        lines.append(f"  {f'/map/v* ({len(maps)} channels)':<28} {'protobuf':<16} "
                     f"{sum(ch['messages'] for ch in maps):>9}")
    m = info["mavlink"]
    if m["channels"]:
        lines.append(f"  /mavlink/v*/… ({m['channels']} channels)  mavlink "
                     f"{m['messages']:>9}")
        for k, v in m["by_link"].items():
            lines.append(f"    {k:<26} {v:>25}")
    v = info["versions"]
    lines.append("versions: " + ", ".join(f"{k} {v[k]}" for k in sorted(v)))
    return "\n".join(lines)


METRICS_BLOCK = 1024      # samples per MetricsAccumulator.add (the result does not depend on it)


def metrics_from_log(log: RunLog, overrides: dict | None = None) -> Any:
    """The paper's metrics of a loaded run, with the parameters its configuration recorded
    (``overrides``: v0_m_s / mfp_m / t0_s given on the command line, None = from the log)."""
    from logs.metrics import MetricsAccumulator

    cfg = dict(log.config)
    cfg.update({k: v for k, v in (overrides or {}).items() if v is not None})
    missing = [k for k in ("v0_m_s", "mfp_m") if k not in cfg]
    if missing:
        flags = " ".join({"v0_m_s": "--v0 M/S", "mfp_m": "--mfp M"}[k] for k in missing)
        raise ValueError(f"the log ({log.metadata.get('source')}) does not record "
                         f"{' and '.join(missing)}; give {flags} (and --t0 S, the scenario "
                         "start), or record with `uavtraffic sitl --run-config FILE`")
    try:
        v0, mfp = float(cfg["v0_m_s"]), float(cfg["mfp_m"])
    except (TypeError, ValueError):
        raise ValueError("log configuration has a malformed v0_m_s / mfp_m") from None
    if log.n_vehicles < 2:
        raise ValueError("metrics need at least two vehicles")
    try:
        acc = MetricsAccumulator(log.n_vehicles, v0_m_s=v0, mfp_m=mfp,
                                 r_coll_m=float(cfg.get("r_coll_m", 3.0)),
                                 transient_s=float(cfg.get("transient_s", 30.0)),
                                 t0_s=float(cfg.get("t0_s", 0.0)))
        for a in range(0, log.times_s.size, METRICS_BLOCK):   # targets filled block by block
            b = slice(a, a + METRICS_BLOCK)
            acc.add(log.times_s[b], log.pos_ned_m[b], log.vel_ned_m_s[b], *log.targets_at(b))
        return acc.result()
    except ValueError as exc:
        if log.interrupted_at_s is None:
            raise
        raise ValueError(f"the run was {interrupted_text(log.interrupted_at_s, log.config)}: "
                         f"{exc}") from None


def metrics_report(path: str | os.PathLike, overrides: dict | None = None) -> tuple[RunLog, Any]:
    log = read_run(path)
    return log, metrics_from_log(log, overrides)

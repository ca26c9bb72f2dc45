"""Logs of both layouts read alike: ``tests/data/log_v1_one_chunk_stream.mcap`` was written
before the compact channels got chunks of their own (``tests/data/make_log_v1.py``); a log
of today's writer keeps them apart, and `metrics` decompresses only those chunks."""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
from mcap.reader import make_reader
from pymavlink.dialects.v20 import common as mav

import logs.reader as reader
from logs.framescan import scan_frames
from logs.info import log_info, metrics_report
from logs.mcap_log import STATE_TOPIC
from logs.metrics import compute_metrics
from logs.synth import synth_fleet, write_synth_log
from logs.tlog import export_tlog

DATA = Path(__file__).parent / "data"
sys.path.insert(0, str(DATA))
from make_log_v1 import CONFIG, RATES  # noqa: E402

OLD = str(DATA / "log_v1_one_chunk_stream.mcap")
READ = {STATE_TOPIC, "/uavtraffic/targets", "/uavtraffic/events"}     # what metrics needs
COMPACT = READ | {"/uavtraffic/metrics"}


def _chunk_topics(path: str) -> list[set[str]]:
    with open(path, "rb") as f:
        summ = make_reader(f).get_summary()
    return [{summ.channels[c].topic for c in ci.message_index_offsets}
            for ci in summ.chunk_indexes]


def test_old_log_reads_the_arrays_it_was_written_from():
    assert all(STATE_TOPIC in t and "/tf" in t for t in _chunk_topics(OLD))   # one stream
    run = synth_fleet(CONFIG)
    log, m = metrics_report(OLD)
    assert log.complete and log.n_vehicles == 3
    np.testing.assert_array_equal(log.times_s, run.times_s)
    np.testing.assert_array_equal(log.pos_ned_m, run.pos_ned_m)
    np.testing.assert_array_equal(log.vel_ned_m_s, run.vel_ned_m_s)
    np.testing.assert_array_equal(log.tgt_next_ned_m, run.tgt_next_ned_m)
    mem = compute_metrics(run.times_s, run.pos_ned_m, run.vel_ned_m_s, run.tgt_last_ned_m,
                          run.tgt_next_ned_m, v0_m_s=CONFIG["v0_m_s"], mfp_m=CONFIG["mfp_m"])
    assert m == mem
    assert [e["kind"] for e in log.events] == ["mode_change"] * 3


def test_old_log_info_and_mavlink_from_summary_equal_the_walk(tmp_path):
    info = log_info(OLD)
    counts = {c["topic"]: c["messages"] for c in info["channels"]}
    assert counts[STATE_TOPIC] == 321 and info["mavlink"]["channels"] == 6
    sc, mm = reader.scan(OLD)
    mm.close()
    fast, mm = reader.scan_summary(OLD, {STATE_TOPIC})
    mm.close()
    assert fast.metadata == sc.metadata and fast.complete and sc.complete
    assert [(c.offset, c.length, c.start_ns, c.end_ns) for c in fast.chunks] == \
        [(c.offset, c.length, c.start_ns, c.end_ns) for c in sc.chunks]
    state = next(k for k, ch in fast.channels.items() if ch["topic"] == STATE_TOPIC)
    assert [c.index for c in fast.chunks] == [{state: c.index[state]} for c in sc.chunks]
    n, link = export_tlog(OLD, 2, tmp_path / "v2.tlog", "radio")
    assert link == "radio" and n == sum(int(hz * 32) + 1 for hz in RATES["radio", "in"].values())
    data = (tmp_path / "v2.tlog").read_bytes()
    frame = scan_frames(data[8:]).frames[0].raw
    assert mav.MAVLink(None).decode(bytearray(frame)).get_type() == "UTM_GLOBAL_POSITION"


def test_new_log_keeps_the_compact_chunks_apart_and_metrics_opens_only_those(
        tmp_path, monkeypatch):
    path = str(tmp_path / "new.mcap")
    run = write_synth_log(path, synth_fleet(CONFIG), mavlink_rates=RATES,
                          flush_interval_s=0.0)     # a chunk pair per sample
    topics = _chunk_topics(path)
    compact = [t for t in topics if t <= COMPACT]
    assert len(compact) > 10 and len(topics) > len(compact)
    assert not any(t & COMPACT for t in topics if t not in compact)
    opened = []
    real = reader.chunk_records
    monkeypatch.setattr(reader, "chunk_records",
                        lambda mm, c, *a, **k: opened.append(c.offset) or real(mm, c, *a, **k))
    log, m = metrics_report(path)
    assert len(opened) == sum(1 for t in compact if t & READ)
    np.testing.assert_array_equal(log.pos_ned_m, run.pos_ned_m)
    assert m == metrics_report(OLD)[1]                # the same run, either layout

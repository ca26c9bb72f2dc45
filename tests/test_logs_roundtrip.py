"""RunLogWriter → MCAP → read back: exact arrays, CRC-validated MCAP, foxglove.* decoding."""
from __future__ import annotations

import json

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from logs.framescan import scan_frames
from logs.mcap_log import RunLogWriter
from logs.reader import read_run
from logs.synth import synth_config, synth_fleet, write_synth_log

RATES = {("offboard", "out"): {"HEARTBEAT": 1, "LOCAL_POSITION_NED": 10},
         ("offboard", "in"): {"SET_POSITION_TARGET_LOCAL_NED": 5},
         ("gcs", "out"): {"HEARTBEAT": 1, "GLOBAL_POSITION_INT": 5},
         ("radio", "in"): {"UTM_GLOBAL_POSITION": 5}}


@pytest.fixture(scope="module")
def synth_log(tmp_path_factory):
    path = str(tmp_path_factory.mktemp("logs") / "run.mcap")
    run = write_synth_log(path, synth_fleet(synth_config(6, 60.0, seed=3)), mavlink_rates=RATES)
    return path, run


def test_arrays_round_trip_exactly(synth_log):
    path, run = synth_log
    log = read_run(path)
    assert not log.truncated and log.missing is None
    np.testing.assert_array_equal(log.times_s, run.times_s)
    np.testing.assert_array_equal(log.pos_ned_m, run.pos_ned_m)
    np.testing.assert_array_equal(log.vel_ned_m_s, run.vel_ned_m_s)
    np.testing.assert_array_equal(log.tgt_last_ned_m, run.tgt_last_ned_m)
    np.testing.assert_array_equal(log.tgt_next_ned_m, run.tgt_next_ned_m)
    assert log.mode.shape == (len(run.times_s), 6) and (log.mode == 3).all()
    assert len(log.target_times_s) < len(log.times_s)      # targets only on change
    assert log.config["seed"] == 3 and log.config["n"] == 6
    assert log.metadata["source"] == "sitl" and log.metadata["seed"] == "3"
    versions = json.loads(log.metadata["versions"])
    assert {"uavtraffic", "numpy", "pymavlink", "mcap"} <= set(versions)
    assert log.summary["frames"] == run.frames
    assert [e["kind"] for e in log.events] == ["mode_change"] * len(log.events)
    assert len(log.events) == 6


def test_crc_validated_read_and_foxglove_decoding(synth_log):
    path, run = synth_log
    n = 6
    seen: dict[str, int] = {}
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert summary is not None and summary.statistics.chunk_count >= 1
        assert all(c.compression == "zstd" for c in summary.chunk_indexes)
        last: dict[int, int] = {}
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            # log_time never decreases along a channel in the file (the compact and the bulk
            # channels are in chunks of their own, whose time ranges overlap)
            assert message.log_time >= last.get(channel.id, 0)
            last[channel.id] = message.log_time
            seen[channel.topic] = seen.get(channel.topic, 0) + 1
        f.seek(0)
        reader = make_reader(f, validate_crcs=True)
        times = [m.log_time for _, _, m in reader.iter_messages(log_time_order=True)]
        assert times == sorted(times) and len(times) == sum(seen.values())
        f.seek(0)
        reader = make_reader(f, validate_crcs=True, decoder_factories=[DecoderFactory()])
        topics = ["/tf", "/scene/vehicles", "/scene/targets", "/map/v1", "/log"]
        kinds = {}
        for schema, channel, message, decoded in reader.iter_decoded_messages(topics=topics):
            kinds[channel.topic] = schema.name
            if channel.topic == "/tf":
                assert len(decoded.transforms) == n
                assert decoded.transforms[0].parent_frame_id == "world"
            elif channel.topic == "/scene/vehicles":
                assert [e.frame_id for e in decoded.entities] == [f"v{i + 1}" for i in range(n)]
                assert decoded.entities[0].arrows and decoded.entities[0].spheres
            elif channel.topic == "/scene/targets":
                assert len(decoded.entities[0].cubes) == n
            elif channel.topic == "/map/v1":
                assert abs(decoded.latitude - run.config["home"][0]) < 0.01
            elif channel.topic == "/log":
                assert decoded.name.startswith("v") and "mode_change" in decoded.message
    assert kinds == {"/tf": "foxglove.FrameTransforms", "/scene/vehicles": "foxglove.SceneUpdate",
                     "/scene/targets": "foxglove.SceneUpdate", "/map/v1": "foxglove.LocationFix",
                     "/log": "foxglove.Log"}
    assert seen["/uavtraffic/fleet_state"] == len(run.times_s)
    assert seen["/tf"] == pytest.approx(60 * 5, abs=2)                # 5 Hz scene
    assert seen["/map/v1"] == pytest.approx(60, abs=2)                # 1 Hz map
    assert any(t.startswith("/mavlink/v6/radio/in") for t in seen)


def test_mavlink_frames_concatenate_per_timestamp_and_split(tmp_path):
    from pymavlink.dialects.v20 import common as mav
    m = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    frames = [mav.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3).pack(m),
              mav.MAVLink_attitude_message(5, 0.1, 0.2, 0.3, 0, 0, 0).pack(m)]
    path = str(tmp_path / "m.mcap")
    with RunLogWriter(path, {"n": 1}, 1, "sitl", foxglove=False) as w:
        for f in frames:
            w.mavlink(1.0, 0, "gcs", "out", f)
        w.mavlink(1.5, 0, "gcs", "out", frames[0])
        w.state(2.0, np.zeros((1, 3)), np.zeros((1, 3)), [0])
    with open(path, "rb") as f:
        msgs = [(c.topic, c.message_encoding, c.metadata, m.data, m.log_time) for _, c, m in
                make_reader(f, validate_crcs=True).iter_messages(topics=["/mavlink/v1/gcs/out"])]
    assert len(msgs) == 2
    topic, enc, meta, data, _ = msgs[0]
    assert (topic, enc) == ("/mavlink/v1/gcs/out", "mavlink")
    assert meta == {"vehicle": "0", "sysid": "1", "link": "gcs", "direction": "out"}
    assert [f.raw for f in scan_frames(data).frames] == frames
    parser = mav.MAVLink(None)
    assert [p.get_type() for p in parser.parse_buffer(data)] == ["HEARTBEAT", "ATTITUDE"]
    assert msgs[1][4] - msgs[0][4] == 500_000_000


def test_log_time_clamped_but_sample_times_kept(tmp_path):
    path = str(tmp_path / "c.mcap")
    with RunLogWriter(path, {}, 2, "sim", start_epoch_ns=10**18, foxglove=False) as w:
        for t in (0.0, 1.0, 0.5, 2.0):
            w.state(t, np.ones((2, 3)) * t, np.zeros((2, 3)), [1, 2])
    with open(path, "rb") as f:
        stamps = [m.log_time for _, _, m in make_reader(f, validate_crcs=True).iter_messages(
            topics=["/uavtraffic/fleet_state"], log_time_order=False)]
    assert stamps == [10**18, 10**18 + 10**9, 10**18 + 10**9, 10**18 + 2 * 10**9]
    log = read_run(path)
    np.testing.assert_array_equal(log.times_s, [0.0, 1.0, 0.5, 2.0])
    assert log.pos_ned_m.shape == (4, 2, 3) and log.mode.tolist()[0] == [1, 2]
    assert np.isnan(log.tgt_next_ned_m).all()      # no targets logged


def test_float32_layout_and_bad_input(tmp_path):
    path = str(tmp_path / "f.mcap")
    with RunLogWriter(path, {}, 3, "run", float_bytes=4) as w:
        w.state(0.0, np.full((3, 3), 1.1), np.zeros((3, 3)), np.zeros(3))
        with pytest.raises(ValueError):
            w.state(0.1, np.zeros((2, 3)), np.zeros((3, 3)), np.zeros(3))
        with pytest.raises(ValueError):
            w.mavlink(0.1, 3, "gcs", "out", b"\xfd")
        with pytest.raises(ValueError):
            w.mavlink(0.1, 0, "wifi", "out", b"\xfd")
    log = read_run(path)
    assert log.pos_ned_m.dtype == np.float64
    assert log.pos_ned_m[0, 0, 0] == pytest.approx(1.1, abs=1e-6)
    with pytest.raises(ValueError):
        RunLogWriter(str(tmp_path / "x.mcap"), {}, 3, "flight")


def test_hand_encoded_foxglove_messages_equal_protobuf_built():
    from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
    from foxglove_schemas_protobuf.LocationFix_pb2 import LocationFix

    from logs.foxwire import FoxWire
    rng = np.random.default_rng(0)
    n, ns = 130, 1_765_000_123_456_789_012
    pos, quat = rng.normal(0, 300, (n, 3)), rng.normal(0, 1, (n, 4))
    pos[0] = 0.0
    wire = FoxWire(n)
    want = FrameTransforms()
    for i in range(n):
        tf = want.transforms.add()
        tf.timestamp.seconds, tf.timestamp.nanos = divmod(ns, 10**9)
        tf.parent_frame_id, tf.child_frame_id = "world", f"v{i + 1}"
        tf.translation.x, tf.translation.y, tf.translation.z = pos[i]
        tf.rotation.x, tf.rotation.y, tf.rotation.z, tf.rotation.w = quat[i]
    assert FrameTransforms.FromString(wire.frame_transforms(ns, pos, quat)) == want
    lla, heading = rng.normal(45, 1, (n, 3)), rng.uniform(0, 360, n)
    for i, data in enumerate(wire.location_fixes(0, lla, heading)):
        fix = LocationFix.FromString(data)
        assert fix == LocationFix(frame_id=f"v{i + 1}", latitude=lla[i, 0], longitude=lla[i, 1],
                                  altitude=lla[i, 2], heading=heading[i], timestamp={})


def test_a_full_bulk_chunk_takes_the_fleet_state_with_it(tmp_path):
    """A killed writer (no close, no time-based flush yet) whose bulk chunk filled by size:
    the file still holds the fleet state up to that chunk's end (a fast lockstep SITL
    fills bulk chunks faster than the wall-clock flush)."""
    path = tmp_path / "k.mcap"
    w = RunLogWriter(str(path), {"n": 2}, 2, "sitl", flush_interval_s=1e9, chunk_size=1 << 20,
                     bulk_chunk_size=1 << 14)
    frame = bytes(range(60))
    t = 0.0
    while path.stat().st_size < 40_000:
        t += 0.1
        w.state(t, np.full((2, 3), t), np.zeros((2, 3)), [0, 0])
        for i in range(2):
            w.mavlink(t, i, "offboard", "out", frame)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes())         # what a SIGKILL would leave on disk now
    run = read_run(cut)
    assert run.truncated and run.times_s[-1] > 0.5 * t
    w.close()

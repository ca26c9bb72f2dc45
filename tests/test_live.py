"""Live view over the Foxglove WebSocket protocol (foxglove-sdk server), read with a real
`websockets` client: channel advertisement with schemas, decodable foxglove.SceneUpdate and
LocationFix while a run flies, identical results with a viewer attached, detached or
stalled, and `replay --foxglove`."""
from __future__ import annotations

import asyncio
import base64
import json
import socket
import subprocess
import time

import pytest
import websockets
from foxglove_schemas_protobuf.LocationFix_pb2 import LocationFix
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from google.protobuf.descriptor_pb2 import FileDescriptorSet
from mcap.reader import make_reader

from conftest import UAV as PY, free_tcp_port
from logs.geo import DEFAULT_HOME
from test_sitl_util import free_base

SUBPROTOCOL = "foxglove.sdk.v1"


async def connect(port: int, deadline_s: float = 60.0, **kw):
    """Connect once the server listens (the command is still starting up)."""
    end = time.monotonic() + deadline_s
    while True:
        try:
            return await websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=[SUBPROTOCOL],
                                            open_timeout=5, **kw)
        except OSError:
            if time.monotonic() > end:
                raise
            await asyncio.sleep(0.1)


async def advertised(ws, expect: set[str] | None = None) -> dict[str, dict]:
    """topic → channel as advertised (serverInfo, then advertise), until every topic of
    ``expect`` is known: a viewer that connects while channels are still being added sees
    them in several advertise messages."""
    channels: dict[str, dict] = {}
    while not channels or (expect is not None and not expect <= set(channels)):
        msg = json.loads(await asyncio.wait_for(ws.recv(), 30))
        if msg["op"] == "advertise":
            channels.update({c["topic"]: c for c in msg["channels"]})
    return channels


async def subscribe(ws, channels: dict[str, dict]) -> dict[int, str]:
    """Subscribe to every channel; returns subscription id → topic."""
    subs = {i + 1: c for i, c in enumerate(channels.values())}
    await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
        {"id": i, "channelId": c["id"]} for i, c in subs.items()]}))
    return {i: c["topic"] for i, c in subs.items()}


async def collect(ws, subs: dict[int, str], want: set[str], timeout_s: float,
                  channels: dict[str, dict] | None = None) -> dict[str, list]:
    """Binary messageData frames (opcode 1, u32 subscription, u64 time, payload) by topic,
    until every topic in ``want`` was seen; channels advertised later (the MAVLink ones
    appear with their first frame) are added to ``channels`` and subscribed too."""
    got: dict[str, list] = {}
    end = time.monotonic() + timeout_s
    while not want <= set(got):
        assert time.monotonic() < end, f"missing {want - set(got)}"
        try:
            frame = await asyncio.wait_for(ws.recv(), 5)
        except asyncio.TimeoutError:
            continue
        except websockets.ConnectionClosed:
            raise AssertionError(f"server closed; got {sorted(got)}, missing {want - set(got)}")
        if isinstance(frame, str) and channels is not None:
            msg = json.loads(frame)
            unknown = msg.get("message", "").startswith("Unknown channel ID: ")
            if unknown:        # advertised while we connected: subscribe again, once it is known
                await asyncio.sleep(0.2)
                cid = int(msg["message"].rsplit(" ", 1)[1])
                msg = {"op": "advertise", "channels": [c for c in channels.values()
                                                       if c["id"] == cid]}
            if msg["op"] == "advertise":
                new = {c["topic"]: c for c in msg["channels"]}
                channels.update(new)
                more = {max(subs) + 1 + i: c for i, c in enumerate(new.values())}
                await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                    {"id": i, "channelId": c["id"]} for i, c in more.items()]}))
                subs.update({i: c["topic"] for i, c in more.items()})
        elif isinstance(frame, bytes) and frame[0] == 1:
            sub = int.from_bytes(frame[1:5], "little")
            got.setdefault(subs[sub], []).append(frame[13:])
    return got


def file_channels(path) -> dict[str, tuple]:
    with open(path, "rb") as fh:
        summ = make_reader(fh).get_summary()
    out = {}
    for ch in summ.channels.values():
        sc = summ.schemas.get(ch.schema_id)
        out[ch.topic] = (ch.message_encoding, sc.name if sc else "", sc.encoding if sc else "",
                         bytes(sc.data) if sc else b"")
    return out


def check_messages(got: dict[str, list], n: int) -> None:
    upd = SceneUpdate()
    upd.ParseFromString(got["/scene/vehicles"][-1])
    assert {e.frame_id for e in upd.entities} == {f"v{i + 1}" for i in range(n)}
    assert all(e.spheres and e.arrows for e in upd.entities)
    fix = LocationFix()
    fix.ParseFromString(got["/map/v1"][-1])
    assert fix.frame_id == "v1"
    assert abs(fix.latitude - DEFAULT_HOME[0]) < 0.01 and abs(fix.longitude - DEFAULT_HOME[1]) < 0.01
    rec = json.loads(got["/uavtraffic/metrics"][-1])
    assert {"t_s", "psi", "min_separation_m"} <= set(rec)


def watch(proc: subprocess.Popen, port: int, want: set[str], timeout_s: float,
          connect_s: float = 60.0, expect: set[str] | None = None,
          while_running: bool = False) -> tuple[dict, dict, str, str]:
    """A viewer on ``port`` subscribed to everything until every topic of ``want`` arrived
    (``while_running``: before ``proc`` ended); then ``proc``'s output.  Returns
    (channels, messages by topic, stdout, stderr)."""
    async def view():
        ws = await connect(port, connect_s)
        async with ws:
            channels = await advertised(ws, expect)
            subs = await subscribe(ws, channels)
            got = await collect(ws, subs, want, timeout_s, channels)
            if while_running:
                assert proc.poll() is None            # received while the run still flies
            return channels, got

    try:
        channels, got = asyncio.run(view())
        out, err = proc.communicate(timeout=300)
    finally:
        proc.kill()
    return channels, got, out, err


def sim_cmd(*extra: str) -> list[str]:
    return PY + ["sim", "--n", "6", "--duration", "60", "--seed", "3", "--json", *extra]


def metrics_of(stdout: str) -> dict:
    out = json.loads(stdout.strip().splitlines()[-1])
    for key in ("wall_s", "compile_s", "log"):
        out.pop(key, None)
    return out


def test_sim_live_advertises_the_log_channels_and_streams_decodable_messages(tmp_path):
    port = free_tcp_port()
    log = tmp_path / "live.mcap"
    proc = subprocess.Popen(sim_cmd("--live", str(port), "--speed", "6", "--log", str(log)),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    channels, got, out, err = watch(proc, port, {"/scene/vehicles", "/map/v1", "/tf",
                                                 "/uavtraffic/metrics"}, 60)
    assert proc.returncode == 0, err
    assert "Foxglove live view on ws://127.0.0.1:" in err
    check_messages(got, 6)
    # exactly the channels of the MCAP file, with the same schemas
    in_file = file_channels(log)
    assert set(channels) == set(in_file)
    for topic, c in channels.items():
        enc, name, s_enc, data = in_file[topic]
        assert c["encoding"] == enc and c["schemaName"] == name, topic
        if data:              # binary schemas travel base64-encoded, text schemas as text
            sent = (base64.b64decode(c["schema"]) if s_enc == "protobuf"
                    else c["schema"].encode())
            assert sent == data and c["schemaEncoding"] == s_enc, topic
    fds = FileDescriptorSet()
    fds.ParseFromString(base64.b64decode(channels["/scene/vehicles"]["schema"]))
    assert any(m.name == "SceneUpdate" for f in fds.file for m in f.message_type)
    # the run's results do not depend on the viewer
    plain = subprocess.run(sim_cmd(), capture_output=True, text=True, timeout=300)
    assert metrics_of(out) == metrics_of(plain.stdout)


def test_a_stalled_viewer_does_not_stall_the_sim():
    """A viewer that subscribes to everything and never reads: the SDK drops its oldest
    messages; the paced sim finishes on time with the same metrics."""
    port = free_tcp_port()
    cmd = PY + ["sim", "--n", "200", "--duration", "100", "--seed", "1", "--json"]
    proc = subprocess.Popen(cmd + ["--live", str(port), "--speed", "25"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)

    connected: list[float] = []

    async def stall():
        ws = await connect(port, max_queue=1)
        connected.append(time.monotonic())
        channels = await advertised(ws)
        await subscribe(ws, channels)
        t0 = time.monotonic()
        while proc.poll() is None:          # never read again
            assert time.monotonic() - t0 < 120, "the sim stalled behind the viewer"
            await asyncio.sleep(0.1)
        await ws.close()

    try:
        asyncio.run(stall())
        out, err = proc.communicate(timeout=300)
    finally:
        proc.kill()
    elapsed = time.monotonic() - connected[0]
    assert proc.returncode == 0, err
    live = json.loads(out.strip().splitlines()[-1])
    assert live["wall_s"] < 100 / 25 + 20         # paced 4 s
    # from connecting to exit: compile, the paced run, close; the SDK alone would hold ~50 s
    assert elapsed < live["compile_s"] + live["wall_s"] + 20, elapsed
    plain = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert metrics_of(out) == metrics_of(plain.stdout)


def test_run_live_streams_while_it_flies_and_results_do_not_change(tmp_path):
    port, base = free_tcp_port(), free_base(3)
    cmd = PY + ["run", "--n", "3", "--mfp", "30", "--duration", "40", "--json",
                "--base-port", str(base)]
    proc = subprocess.Popen(cmd + ["--live", str(port), "--log", str(tmp_path / "a.mcap")],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    channels, got, out, err = watch(proc, port, {"/scene/vehicles", "/map/v1", "/uavtraffic/metrics",
                                                 "/mavlink/v1/offboard/out"}, 90, connect_s=90,
                                    while_running=True)
    assert proc.returncode == 0, err
    assert any(t.startswith("/mavlink/v1/") for t in channels)
    assert set(channels) <= set(file_channels(tmp_path / "a.mcap"))
    check_messages(got, 3)
    plain = subprocess.run(cmd + ["--log", str(tmp_path / "b.mcap")], capture_output=True,
                           text=True, timeout=300)
    assert plain.returncode == 0, plain.stderr
    a, b = json.loads(out.strip().splitlines()[-1]), json.loads(plain.stdout.strip().splitlines()[-1])
    for key in ("v_eff", "collision_risk", "collisions", "flux", "min_separation", "samples"):
        assert a[key] == b[key], key


def test_replay_foxglove_serves_a_recorded_log(tmp_path):
    log = tmp_path / "r.mcap"
    r = subprocess.run(sim_cmd("--log", str(log)), capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    port = free_tcp_port()
    proc = subprocess.Popen(PY + ["replay", str(log), "--foxglove", str(port), "--speed", "10"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    channels, got, out, err = watch(proc, port, {"/scene/vehicles", "/map/v1"}, 60,
                                    expect=set(file_channels(log)))
    assert proc.returncode == 0, err
    assert set(channels) == set(file_channels(log))
    check_messages({**got, "/uavtraffic/metrics": [b'{"t_s":0,"psi":0,"min_separation_m":null}']}, 6)
    assert "served" in out


def test_live_port_in_use_is_one_line_exit_2():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        r = subprocess.run(sim_cmd("--live", str(port)), capture_output=True, text=True,
                           timeout=300)
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode == 2 and len(lines) == 1 and "cannot serve Foxglove" in lines[0], r.stderr


@pytest.mark.parametrize("argv", [["sim", "--speed", "3"], ["sim", "--live", "0"],
                                  ["replay", "x.mcap", "--foxglove", "abc"]])
def test_live_flags_malformed(argv):
    r = subprocess.run(PY + argv, capture_output=True, text=True, timeout=300)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr

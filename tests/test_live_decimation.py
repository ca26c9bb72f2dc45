"""The live view of a 1000-vehicle fleet is decimated (docs/logs.md, "Large fleets"): a real
`websockets` viewer on 127.0.0.1, subscribed to every channel, receives less than
LIVE_BUDGET_B_S per second of flight although the log's channels carry several times that;
the raw MAVLink is not served at all and the decimated channels arrive as every k-th
message — none lost on the way; `replay --foxglove` of the log serves the same."""
from __future__ import annotations

import asyncio
import json
import math
import time

import websockets

from conftest import free_tcp_port
from logs.info import log_info
from logs.live import LIVE_EVERY_MESSAGE, LiveServer, live_decimation, serve_log
from logs.mcap_log import RunLogWriter
from logs.synth import MavlinkSynth, synth_config, synth_fleet
from test_live import SUBPROTOCOL, advertised, subscribe

N, SIM_S, SPEED = 1000, 20.0, 4.0
LIVE_BUDGET_B_S = 400_000        # WebSocket bytes per second of flight at 1000 vehicles
EXPECT = {"/tf", "/scene/vehicles", "/scene/targets", "/log", "/uavtraffic/metrics",
          "/uavtraffic/fleet_state", "/uavtraffic/targets", "/uavtraffic/events",
          *(f"/map/v{i + 1}" for i in range(N))}


def _fly(writer: RunLogWriter, server: LiveServer, run, frame: bytes) -> None:
    """The fleet's log at SPEED × real time, once the viewer has subscribed."""
    end = time.monotonic() + 30
    while not server.has_viewer():
        assert time.monotonic() < end, "the viewer never subscribed"
        time.sleep(0.05)
    time.sleep(0.5)                 # the rest of the viewer's subscriptions
    wall0 = time.monotonic()
    mode = [3] * N
    for k, t in enumerate(run.times_s.tolist()):
        writer.state(t, run.pos_ned_m[k], run.vel_ned_m_s[k], mode)
        writer.targets(t, run.tgt_last_ned_m[k], run.tgt_next_ned_m[k])
        if k % 2 == 0:
            for i in range(N):
                writer.mavlink(t, i, "offboard", "out", frame)
        if k % 50 == 25:
            writer.event(t, k % N, "mode_change", "OFFBOARD")
        delay = wall0 + t / SPEED - time.monotonic()
        if delay > 0:
            time.sleep(delay)
    writer.close()


async def _view(port: int, fly) -> tuple[dict, dict[str, int], dict[str, int], list[str]]:
    ws = await websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=[SUBPROTOCOL],
                                  open_timeout=10, max_size=None)
    counts: dict[str, int] = {}
    nbytes: dict[str, int] = {}
    later: list[str] = []
    async with ws:
        flying = asyncio.create_task(asyncio.to_thread(fly))   # waits for the subscription
        channels = await advertised(ws, EXPECT)     # advertised in several messages
        subs = await subscribe(ws, channels)
        quiet_since = None
        while True:
            try:
                frame = await asyncio.wait_for(ws.recv(), 0.5)
            except asyncio.TimeoutError:
                if flying.done():
                    quiet_since = quiet_since or time.monotonic()
                    if time.monotonic() - quiet_since > 1.5:
                        break
                continue
            except websockets.ConnectionClosed:
                break
            quiet_since = None
            if isinstance(frame, str):
                msg = json.loads(frame)
                if msg.get("op") == "advertise":
                    later += [c["topic"] for c in msg["channels"]]
            elif frame[0] == 1:
                topic = subs[int.from_bytes(frame[1:5], "little")]
                counts[topic] = counts.get(topic, 0) + 1
                nbytes[topic] = nbytes.get(topic, 0) + len(frame)
        await flying                                  # its errors, if any
    return channels, counts, nbytes, later


def _check(counts: dict[str, int], nbytes: dict[str, int], in_file: dict[str, int]) -> float:
    """Every k-th message of each decimated channel, all of the others; the byte rate."""
    k = live_decimation(N)
    for topic, n_file in in_file.items():
        want = n_file if topic in LIVE_EVERY_MESSAGE else math.ceil(n_file / k)
        assert counts.get(topic, 0) == want, (topic, n_file, counts.get(topic))
    rate = sum(nbytes.values()) / SIM_S
    assert rate < LIVE_BUDGET_B_S, rate
    assert rate * k > LIVE_BUDGET_B_S, rate           # undecimated, they would not fit
    return rate


def test_live_view_of_1000_vehicles_stays_under_its_byte_rate(tmp_path):
    run = synth_fleet(synth_config(N, SIM_S, seed=4))
    frame = MavlinkSynth(1).frame("HEARTBEAT", "offboard", "out", 0, 0.0, *run.pos_ned_m[0, :3])
    path = str(tmp_path / "live.mcap")
    port = free_tcp_port()
    server = LiveServer(port, backlog=1 << 14)
    try:
        writer = RunLogWriter(path, run.config, N, "sitl", 10.0, live=server)
        channels, counts, nbytes, later = asyncio.run(
            _view(port, lambda: _fly(writer, server, run, frame)))
    finally:
        server.close()
    assert live_decimation(N) == 5
    info = log_info(path)
    in_file = {c["topic"]: c["messages"] for c in info["channels"]}
    assert info["mavlink"]["messages"] == N * math.ceil(len(run.times_s) / 2)
    assert in_file["/tf"] >= 5 * SIM_S                # the log keeps its full rates
    assert not any(t.startswith("/mavlink/") for t in list(channels) + later)
    _check(counts, nbytes, in_file)
    port = free_tcp_port()                            # `replay --foxglove` of that log
    server = LiveServer(port, backlog=1 << 14)
    try:
        channels, counts, nbytes, later = asyncio.run(
            _view(port, lambda: serve_log(path, server, speed=SPEED, linger_s=1.0)))
    finally:
        server.close()
    assert not any(t.startswith("/mavlink/") for t in list(channels) + later)
    _check(counts, nbytes, in_file)

"""Past 250 vehicles, on real sockets: a 260-vehicle SITL puts vehicles 1-250 on the first
ground-station port and 251-260 (system ids 1-10 again) on the next, and two companions
whose autopilots share system id 1 (vehicles 1 and 251) hear each other on the radio,
told apart by their UTM uas_id."""
from __future__ import annotations

import json
import sys
import time
from typing import Iterator

from pymavlink.dialects.v20 import common as mav2

from autopilot_bridge.link import Link
from conftest import UAV
from logs.framescan import Frame, scan_frames
from logs.identity import uas_id_of
from logs.info import mavlink_channels
from logs.tlog import iter_frames
from test_sitl_util import (GCS_REMOTE_OFFSET, gcs_listeners, heartbeat_sysids,
                            popen_on_free_ports, run_on_free_ports)

N = 260
UAS_ID_AT = mav2.MAVLink_utm_global_position_message.unpacker.size - 18 - 2   # uas_id, state, flags


def _frames(path: str, channels: set[int]) -> Iterator[tuple[int, int, Frame]]:
    for t, ch, raw in iter_frames(path, channels):
        for f in scan_frames(raw).frames:
            yield t, ch, f


def test_port_groups_and_radio_identity_past_250(tmp_path) -> None:
    ready = tmp_path / "ready"                # binds P..P+2N-1 (remotes P+N+i), GCS P+3990+i
    sitl, base = popen_on_free_ports(lambda p: [
        sys.executable, "-m", "uavtraffic", "sitl", "--n", str(N), "--base-port", str(p),
        "--remote-base", str(p + N), "--r-c", "1000", "--quiet", "--ready-file", str(ready)],
        2 * N, ready)
    remote = base + N
    gcs = gcs_listeners(base + GCS_REMOTE_OFFSET, 2)
    links = [Link(f"udpin:127.0.0.1:{remote + i}", target_sysid=1, uas_id=uas_id_of(i))
             for i in (0, 250)]
    try:
        for ln in links:
            ln.run(ln.connect(20.0))
            assert ln.target == 1                        # both autopilots are system id 1
        end = time.monotonic() + 4.0                   # HEARTBEAT at 1 Hz
        heard = heartbeat_sysids(gcs, lambda: time.monotonic() > end)
        assert heard[0] == set(range(1, 251)) and heard[1] == set(range(1, 11))
        end = time.monotonic() + 8.0
        while time.monotonic() < end and not all(
                len(ln.neighbours.slot) for ln in links):
            for k, ln in enumerate(links):
                ln.neighbours.broadcast([5.0 * k, 0.0, -2.0], [0.0, 0.0, 0.0], [0.0, 0.0, -2.0])
                ln.spin(0.2)
        assert set(links[0].neighbours.slot) == {uas_id_of(250)}
        assert set(links[1].neighbours.slot) == {uas_id_of(0)}
    finally:
        for ln in links:
            ln.close()
        for s in gcs:
            s.close()
        sitl.terminate()
        sitl.wait(20)


def test_run_flies_260_vehicles_in_lockstep(tmp_path) -> None:
    """`run` past 250: every companion flies (none lost), vehicle 251's channels carry
    system id 1, and group-0 vehicles hear group-1 vehicles on the radio (by uas_id)."""
    log = tmp_path / "big.mcap"
    p = run_on_free_ports(lambda port: UAV + [
        "run", "--n", str(N), "--mfp", "30", "--duration", "31", "--start-s", "8", "--json",
        "--base-port", str(port), "--log", str(log)], n=2 * N, timeout=600)
    assert p.returncode == 0, p.stderr
    out = json.loads(p.stdout.strip().splitlines()[-1])
    assert out["losses"]["companions"] == [] and out["sitl"]["lockstep_timeouts"] == 0
    chans = mavlink_channels(str(log))
    meta = {(int(c["metadata"]["vehicle"]), c["metadata"]["link"], c["metadata"]["direction"]):
            (k, c["metadata"]) for k, c in chans.items()}
    assert meta[(250, "offboard", "out")][1]["sysid"] == "1"
    radio_in = {k for (v, link, d), (k, _) in meta.items() if link == "radio" and v < 250}
    senders = {f.payload[UAS_ID_AT:UAS_ID_AT + 18] for _, _, f in _frames(str(log), radio_in)}
    assert any(uas_id_of(i) in senders for i in range(250, N))
    assert any(uas_id_of(i) in senders for i in range(250))

"""Batched radio: relayed UTM_GLOBAL_POSITION frames share datagrams with the tick's
telemetry (default) or go one per datagram (--no-radio-batch); a real pymavlink
``udpin`` listener parses every frame of a batched datagram, and the flight does not
depend on how the frames were packed."""
from __future__ import annotations

import math
import socket
import time

from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mav2

from test_sitl_util import VEL_MASK, connect, sitl

M = mavutil.mavlink
N = 4
T_END_MS = 6000


def _record_datagrams(m) -> list[bytes]:
    """Wrap the connection's recv so every datagram it reads is kept as it came."""
    seen: list[bytes] = []
    orig = m.recv

    def recv(n=None):
        s = orig(n) if n is not None else orig()
        if s:
            seen.append(bytes(s))
        return s
    m.recv = recv
    return seen


def _fly(s) -> dict:
    """Lockstep companions: each LOCAL_POSITION_NED(t) is answered with a UTM frame and a
    setpoint stamped t.  Returns tracks, UTM frames heard (via pymavlink) and datagrams."""
    ms = [connect(s.remote(i)) for i in range(N)]
    grams = [_record_datagrams(m) for m in ms]
    for i, m in enumerate(ms):
        for _ in range(3):
            m.mav.set_position_target_local_ned_send(0, i + 1, 1, M.MAV_FRAME_LOCAL_NED,
                                                     VEL_MASK, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)
        m.mav.command_long_send(i + 1, 1, M.MAV_CMD_DO_SET_MODE, 0, 1, 6, 0, 0, 0, 0, 0)
        m.mav.command_long_send(i + 1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    track = {i: [] for i in range(N)}
    heard = {i: [] for i in range(N)}
    sent = {i: {} for i in range(N)}          # raw UTM frame -> time sent (ms)
    done = [False] * N
    t0 = time.monotonic()
    while not all(done) and time.monotonic() - t0 < 90:
        for i, m in enumerate(ms):
            msg = m.recv_match(blocking=False)
            if msg is None:
                continue
            if msg.get_type() == "UTM_GLOBAL_POSITION":
                heard[i].append(bytes(msg.get_msgbuf()))
            if msg.get_type() != "LOCAL_POSITION_NED" or msg.get_srcSystem() != i + 1:
                continue
            t = msg.time_boot_ms
            if not track[i] or track[i][-1][0] != t:
                track[i].append((t, msg.x, msg.y, msg.z))
            if t >= T_END_MS:
                done[i] = True
            vn, ve = 20.0 * math.cos(i) - msg.x, 20.0 * math.sin(i) - msg.y
            d = math.hypot(vn, ve) or 1.0
            utm = m.mav.utm_global_position_encode(
                time=t * 1000, uas_id=bytes([i + 1]) + bytes(17), lat=473977420 + int(msg.x * 90), lon=85455940,
                alt=491000, relative_alt=3000, vx=0, vy=0, vz=0, h_acc=0, v_acc=0, vel_acc=0,
                next_lat=473977420, next_lon=85455940, next_alt=491000, update_rate=5,
                flight_state=3, flags=0)
            raw = bytes(utm.pack(m.mav))       # unique per sender: uas_id carries i + 1
            sent[i][raw] = t
            m.write(raw)                            # UTM first, then the tick's setpoint
            m.mav.set_position_target_local_ned_send(t, i + 1, 1, M.MAV_FRAME_LOCAL_NED,
                                                     VEL_MASK, 0, 0, 0, 2 * vn / d, 2 * ve / d,
                                                     -1.0 if msg.z > -3.0 else 0.0, 0, 0, 0, 0, 0)
    for i, m in enumerate(ms):      # what is still queued, so the counts stay comparable
        while (msg := m.recv_match(blocking=False)) is not None:
            if msg.get_type() == "UTM_GLOBAL_POSITION":
                heard[i].append(bytes(msg.get_msgbuf()))
        m.close()
    assert all(done), "lockstep flight did not reach its end"
    return {"track": track, "heard": heard, "sent": sent, "grams": grams}


def _frames_per_datagram(grams: list[bytes]) -> list[list[str]]:
    """Parse each datagram alone with a fresh pymavlink parser: its message types."""
    out = []
    for g in grams:
        p = mav2.MAVLink(None)
        msgs = p.parse_buffer(g) or []
        assert p.buf_len() == 0 and all(x.get_type() != "BAD_DATA" for x in msgs)
        out.append([x.get_type() for x in msgs])
    return out


def _run(*flags: str) -> tuple[dict, dict]:
    with sitl(N, "--lockstep", "--lockstep-wait-all", "--lockstep-timeout", "10",
              "--seed", "3", "--spawn-grid", "10", *flags) as s:
        out = _fly(s)
        return out, s.stop()


def test_batched_radio_parsed_by_pymavlink_and_flight_unchanged() -> None:
    a, sa = _run()                      # default: batched
    b, sb = _run("--no-radio-batch")
    for out, summ in ((a, sa), (b, sb)):
        assert summ["lockstep_timeouts"] == 0
        others = [{r: t for j in range(N) if j != i for r, t in out["sent"][j].items()}
                  for i in range(N)]
        for i in range(N):
            per = _frames_per_datagram(out["grams"][i])
            utm_in_grams = sum(t.count("UTM_GLOBAL_POSITION") for t in per)
            # the streaming listener parsed exactly the frames its datagrams held
            assert len(out["heard"][i]) == utm_in_grams
            assert sum(map(len, per)) >= utm_in_grams + len(out["track"][i])
            assert all(h in others[i] for h in out["heard"][i])       # relays, no echo
            # no loss in range: everything sent 1 s (t_del) before the end was heard, once
            due = [r for r, t in others[i].items() if t + 1000 <= T_END_MS]
            assert len(due) >= (N - 1) * 20 and set(due) <= set(out["heard"][i])
            later = [h for h in out["heard"][i] if others[i][h] > 0]   # tick 0 is asked again
            assert len(set(later)) == len(later)
        assert sum(len(h) for h in out["heard"].values()) <= summ["radio_relayed"]
    per_a = [t for i in range(N) for t in _frames_per_datagram(a["grams"][i])]
    per_b = [t for i in range(N) for t in _frames_per_datagram(b["grams"][i])]
    # batched: a tick's 3 relays ride in one datagram with its telemetry
    assert max(t.count("UTM_GLOBAL_POSITION") for t in per_a) >= N - 1
    assert sa["radio_datagrams"] < sa["radio_relayed"] / 2
    # unbatched: a datagram with a radio frame holds nothing else
    assert all(t == ["UTM_GLOBAL_POSITION"] for t in per_b if "UTM_GLOBAL_POSITION" in t)
    assert sb["radio_datagrams"] == sb["radio_relayed"]
    assert sa["radio_batch"] is True and sb["radio_batch"] is False
    # packing does not change the flight: identical tracks, bit for bit
    assert a["track"] == b["track"]
    assert all(len(a["track"][i]) == T_END_MS // 200 + 1 for i in range(N))


def test_mavsdk_keeps_its_telemetry_while_batched_relays_arrive() -> None:
    """MAVSDK-Python on vehicle 1's offboard port (where the relay goes) while vehicle 2's
    companion broadcasts UTM every 50 ms: batched relays share MAVSDK's datagrams with the
    telemetry, and MAVSDK still parses the autopilot's stream (its UDP connection parses
    every frame of a datagram)."""
    import asyncio
    import threading

    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    with sitl(2, "--speed", "2", "--spawn-grid", "10") as s:
        comp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        enc = mav2.MAVLink(None, srcSystem=2, srcComponent=191)
        stop = threading.Event()

        def broadcast() -> None:
            k = 0
            while not stop.is_set():
                msg = enc.utm_global_position_encode(
                    k * 50_000, bytes(18), 473977420, 85455940, 491000, 3000, 0, 0, 0, 0, 0,
                    0, 473977420, 85455940, 491000, 20, 3, 0)
                comp.sendto(msg.pack(enc), ("127.0.0.1", s.base + 1))   # vehicle 2 offboard
                k += 1
                stop.wait(0.05)
        th = threading.Thread(target=broadcast, daemon=True)
        th.start()
        counts = {}

        async def main() -> None:
            cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
            async with Mavsdk(cfg) as m:
                await m.add_any_connection(f"udpin://127.0.0.1:{s.remote(0)}")
                system = await m.first_autopilot(timeout_s=10.0)
                assert system is not None
                tel = TelemetryAsync(system)
                seen, last = set(), None
                t0 = time.monotonic()
                while time.monotonic() - t0 < 4.0:     # the latest state, polled at 10 Hz
                    last = await tel.position()
                    pv = await tel.position_velocity_ned()
                    seen.add((pv.position.north_m, pv.position.east_m, pv.velocity.north_m_s))
                    await asyncio.sleep(0.1)
                counts["positions"], counts["lat"] = len(seen), last.latitude_deg
        try:
            asyncio.run(asyncio.wait_for(main(), 40))
        finally:
            stop.set()
            th.join(2)
            comp.close()
        summ = s.stop()
    # 4 s wall at speed 2 = 8 vehicle s of 5 Hz LOCAL_POSITION_NED (noisy: each one new),
    # polled 40 times: about 40 distinct states
    assert counts["positions"] >= 20, counts
    assert abs(counts["lat"] - 47.397742) < 1e-3
    assert summ["radio_relayed"] >= 40 and summ["radio_batch"] is True
    assert summ["radio_datagrams"] < summ["radio_relayed"]    # several relays per datagram

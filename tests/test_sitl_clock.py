"""Clocks: lockstep protocol and determinism, radio relay timing and content, --speed."""
from __future__ import annotations

import math
import time

from pymavlink import mavutil

from test_sitl_util import VEL_MASK, connect, latest, sitl

M = mavutil.mavlink
HOME = (47.397742, 8.545594, 488.0)


def _lockstep_companions(s, n: int, t_end_ms: int) -> dict:
    """Deterministic companions: each answers LOCAL_POSITION_NED(t) with a UTM frame and a
    setpoint stamped t; climb, then fly toward a point.  Returns what they saw."""
    ms = [connect(s.remote(i)) for i in range(n)]
    for i, m in enumerate(ms):
        for _ in range(3):
            m.mav.set_position_target_local_ned_send(0, i + 1, 1, M.MAV_FRAME_LOCAL_NED,
                                                     VEL_MASK, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)
        m.mav.command_long_send(i + 1, 1, M.MAV_CMD_DO_SET_MODE, 0, 1, 6, 0, 0, 0, 0, 0)
        m.mav.command_long_send(i + 1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    track = {i: [] for i in range(n)}
    sent_utm = {i: {} for i in range(n)}
    heard = {i: [] for i in range(n)}
    answers = {i: {} for i in range(n)}          # tick (ms) -> how often it was answered
    done = [False] * n
    t0 = time.monotonic()
    while not all(done) and time.monotonic() - t0 < 60:
        for i, m in enumerate(ms):
            msg = m.recv_match(blocking=False)
            if msg is None:
                continue
            kind = msg.get_type()
            if kind == "UTM_GLOBAL_POSITION":
                heard[i].append((msg.get_srcSystem(), msg.time, bytes(msg.get_msgbuf())))
                if track[i]:   # delivered at the tick it is due: t_send + t_del
                    due, now = msg.time // 1000 + 1000, track[i][-1][0] + 200
                    # a tick answered twice (asked again under load): the late copy reached
                    # the SITL a tick later, and the radio delays it from then on
                    again = any(answers[j].get(msg.time // 1000, 0) > 1 for j in answers if j != i)
                    assert due == now or (again and due < now), (due, now)
            if kind != "LOCAL_POSITION_NED" or msg.get_srcSystem() != i + 1:
                continue
            t = msg.time_boot_ms
            if not track[i] or track[i][-1][0] != t:
                track[i].append((t, msg.x, msg.y, msg.z))
            # answer every LOCAL_POSITION_NED, also a repeated one (tick 0 is asked again)
            if t >= t_end_ms:
                done[i] = True
            goal = (30.0 * (i + 1), -10.0 * i)
            vn, ve = goal[0] - msg.x, goal[1] - msg.y
            d = math.hypot(vn, ve) or 1.0
            vz = -1.0 if msg.z > -3.0 else 0.0
            lat = int((HOME[0] + math.degrees(msg.x / 6371000.0)) * 1e7)
            utm = m.mav.utm_global_position_encode(
                time=t * 1000, uas_id=bytes(18), lat=lat, lon=85455940, alt=491000,
                relative_alt=3000, vx=0, vy=0, vz=0, h_acc=0, v_acc=0, vel_acc=0,
                next_lat=lat + 1000 * i, next_lon=85455940, next_alt=491000, update_rate=20,
                flight_state=3, flags=0)
            raw = bytes(utm.pack(m.mav))
            sent_utm[i][raw] = t * 1000
            answers[i][t] = answers[i].get(t, 0) + 1
            m.write(raw)                            # UTM first, then the tick's setpoint
            m.mav.set_position_target_local_ned_send(t, i + 1, 1, M.MAV_FRAME_LOCAL_NED,
                                                     VEL_MASK, 0, 0, 0, 3 * vn / d, 3 * ve / d,
                                                     vz, 0, 0, 0, 0, 0)
    return {"track": track, "sent": sent_utm, "heard": heard}


def _run(seed: int) -> tuple[dict, dict]:
    # a generous tick timeout: a stall under CI load must not advance time unanswered
    with sitl(2, "--lockstep", "--lockstep-wait-all", "--lockstep-timeout", "10",
              "--seed", str(seed), "--spawn-grid", "20") as s:
        out = _lockstep_companions(s, 2, 8000)
        summary = s.stop()
    return out, summary


def test_lockstep_deterministic_radio_relayed_unchanged_after_t_del() -> None:
    a, sa = _run(7)
    b, _ = _run(7)
    c, _ = _run(8)
    for i in range(2):
        ta = [p for p in a["track"][i] if p[0] <= 8000]
        tb = [p for p in b["track"][i] if p[0] <= 8000]
        assert len(ta) == 41 and [p[0] for p in ta] == list(range(0, 8001, 200))
        assert ta == tb                                   # identical, bit for bit
        assert ta[-1][3] < -2.0 and ta[-1][1] > 10.0       # climbed and flew
    assert a["track"][0] != c["track"][0]                 # another seed, another trajectory
    assert sa["lockstep_timeouts"] == 0
    # radio: vehicle 1 hears vehicle 2's frames byte-for-byte, delivered t_del = 1 s later
    sent2 = a["sent"][1]                                   # raw bytes -> time (µs)
    sent1 = set(a["sent"][0])
    heard = a["heard"][0]
    assert len(heard) >= 30
    assert all(raw in sent2 and sent2[raw] == t_us for _, t_us, raw in heard)
    assert not [h for h in heard if h[2] in sent1]          # no echo to the sender
    # the frame sent at t arrives just before the LOCAL_POSITION_NED of t + 1000 ms
    track_t = [p[0] for p in a["track"][0]]
    assert {h[1] // 1000 + 1000 for h in heard} <= set(track_t)


def test_speed_factor_runs_vehicle_time_faster() -> None:
    with sitl(1, "--speed", "5") as s:
        m = connect(s.remote(0))
        a = latest(m, "SYSTEM_TIME")
        w0 = time.monotonic()
        time.sleep(2.0)
        b = latest(m, "SYSTEM_TIME")
        w1 = time.monotonic()
    ratio = (b.time_boot_ms - a.time_boot_ms) / 1000.0 / (w1 - w0)
    assert 4.0 < ratio < 5.6, ratio

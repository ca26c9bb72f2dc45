"""Synthetic runs for tests and the log bench: a fleet flying between random targets and,
optionally, the MAVLink traffic a SITL run would record (real pymavlink-encoded frames)."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable

import numpy as np

from logs.geo import DEFAULT_HOME, ned_to_geodetic
from logs.mcap_log import RunLogWriter

# frames/s per vehicle and link, like a PX4 SITL + companion run (~55 frames/s per vehicle)
DEFAULT_MAVLINK_RATES: dict[tuple[str, str], dict[str, float]] = {
    ("offboard", "out"): {"HEARTBEAT": 1, "GLOBAL_POSITION_INT": 5, "LOCAL_POSITION_NED": 10,
                          "ATTITUDE": 10},
    ("offboard", "in"): {"HEARTBEAT": 1, "SET_POSITION_TARGET_LOCAL_NED": 5,
                         "UTM_GLOBAL_POSITION": 5},
    ("gcs", "out"): {"HEARTBEAT": 1, "SYS_STATUS": 1, "GLOBAL_POSITION_INT": 5, "ATTITUDE": 5},
    ("radio", "in"): {"UTM_GLOBAL_POSITION": 10},
}


@dataclass
class SynthRun:
    """The arrays a synthetic run logged (float64, as written)."""

    times_s: np.ndarray
    pos_ned_m: np.ndarray
    vel_ned_m_s: np.ndarray
    tgt_last_ned_m: np.ndarray
    tgt_next_ned_m: np.ndarray
    config: dict
    frames: int = 0


def synth_config(n: int, duration_s: float, *, seed: int = 0, dim: int = 2,
                 mfp_m: float = 25.0, v0_m_s: float = 4.0) -> dict:
    return {"algo": "cv", "scenario": "random", "dim": dim, "n": n, "mfp_m": mfp_m,
            "v0_m_s": v0_m_s, "r_coll_m": 3.0, "transient_s": 30.0, "t0_s": 0.0,
            "seed": seed, "duration_s": duration_s, "home": list(DEFAULT_HOME),
            "synthetic": True}


def synth_fleet(config: dict, rate_hz: float = 10.0) -> SynthRun:
    """Agents fly at v0 (with noise) towards uniform random targets in the arena."""
    n, dim = int(config["n"]), int(config["dim"])
    rng = np.random.default_rng(int(config["seed"]))
    side = float(config["mfp_m"]) * n ** (1.0 / dim)
    v0, dt = float(config["v0_m_s"]), 1.0 / rate_hz
    t_n = int(round(float(config["duration_s"]) * rate_hz)) + 1

    def rand_points(k: int) -> np.ndarray:
        p = rng.uniform(-side / 2, side / 2, (k, 3))
        if dim == 2:
            p[:, 2] = -10.0
        return p

    pos, nxt, last = rand_points(n), rand_points(n), np.zeros((n, 3))
    last[:] = pos
    out = {k: np.empty((t_n, n, 3)) for k in ("pos", "vel", "last", "next")}
    vel = np.zeros((n, 3))
    noise_axes = np.array([1.0, 1.0, 1.0 if dim == 3 else 0.0])
    for k in range(t_n):
        d = nxt - pos
        dist = np.linalg.norm(d, axis=1, keepdims=True)
        want = v0 * d / np.maximum(dist, 1e-9)
        vel += (want - vel) * min(1.0, dt / 1.0) + rng.normal(0, 0.1, (n, 3)) * noise_axes
        out["pos"][k], out["vel"][k], out["last"][k], out["next"][k] = pos, vel, last, nxt
        pos = pos + vel * dt
        hit = dist[:, 0] < 5.0
        if hit.any():
            last[hit] = nxt[hit]
            nxt[hit] = rand_points(int(hit.sum()))
    times = np.arange(t_n) * dt
    return SynthRun(times, out["pos"], out["vel"], out["last"], out["next"], config)


class MavlinkSynth:
    """Real MAVLink 2 frames for each vehicle (sysid i+1, past 250 taken modulo 250: MAVLink's
    system id is one byte) and its companion (compid 191)."""

    def __init__(self, n: int, home: Iterable[float] = DEFAULT_HOME) -> None:
        from pymavlink.dialects.v20 import common as mav

        self.m = mav
        self.home = tuple(home)
        self.ap = [mav.MAVLink(None, srcSystem=i % 250 + 1, srcComponent=1) for i in range(n)]
        self.cc = [mav.MAVLink(None, srcSystem=i % 250 + 1, srcComponent=191)
                   for i in range(n)]

    def frame(self, name: str, link: str, direction: str, i: int, t: float,
              pos: np.ndarray, vel: np.ndarray, tgt: np.ndarray,
              lla: tuple | None = None) -> bytes:
        """One packed frame; ``lla`` = (position, target) geodetic if already known."""
        m = self.m
        ours = self.ap[i] if direction == "out" else self.cc[i]
        ms = int(t * 1000)
        if lla is None and name in ("GLOBAL_POSITION_INT", "UTM_GLOBAL_POSITION"):
            lla = (ned_to_geodetic(pos, self.home), ned_to_geodetic(tgt, self.home))
        (lat, lon, alt), (tl, tn, ta) = lla if lla is not None else ((0, 0, 0), (0, 0, 0))
        if name == "HEARTBEAT":
            msg = m.MAVLink_heartbeat_message(2, 12, 157, 6 << 16, 4, 3)
        elif name == "SYS_STATUS":
            msg = m.MAVLink_sys_status_message(0x3F, 0x3F, 0x3F, 200, 12150, -1, 80, 0, 0,
                                               0, 0, 0, 0)
        elif name == "GLOBAL_POSITION_INT":
            msg = m.MAVLink_global_position_int_message(
                ms, int(lat * 1e7), int(lon * 1e7), int(alt * 1000), int(-pos[2] * 1000),
                int(vel[0] * 100), int(vel[1] * 100), int(vel[2] * 100), 0)
        elif name == "LOCAL_POSITION_NED":
            msg = m.MAVLink_local_position_ned_message(ms, *map(float, pos), *map(float, vel))
        elif name == "ATTITUDE":
            msg = m.MAVLink_attitude_message(ms, 0.01, -0.02, float(np.arctan2(vel[1], vel[0])),
                                             0.0, 0.0, 0.0)
        elif name == "SYSTEM_TIME":
            msg = m.MAVLink_system_time_message(1_700_000_000_000_000 + int(t * 1e6), ms)
        elif name == "EXTENDED_SYS_STATE":
            msg = m.MAVLink_extended_sys_state_message(0, 2)
        elif name == "MISSION_CURRENT":
            msg = m.MAVLink_mission_current_message(0)
        elif name == "SET_POSITION_TARGET_LOCAL_NED":
            msg = m.MAVLink_set_position_target_local_ned_message(
                ms, i % 250 + 1, 1, 1, 0b0000110111000111, 0, 0, 0, *map(float, vel), 0, 0, 0, 0, 0)
        else:  # UTM_GLOBAL_POSITION
            msg = m.MAVLink_utm_global_position_message(
                int(t * 1e6), bytes(18), int(lat * 1e7), int(lon * 1e7), int(alt * 1000),
                int(-pos[2] * 1000), int(vel[0] * 100), int(vel[1] * 100), int(vel[2] * 100),
                70, 30, 50, int(tl * 1e7), int(tn * 1e7), int(ta * 1000), 20, 2, 0x3F)
        return msg.pack(ours)


# A `uavtraffic run` (PX4 flavour) as its log records it per vehicle, from a 100-vehicle run
# log: 5 Hz ticks; offboard/out LOCAL_POSITION_NED each tick and five 1 Hz messages;
# offboard/in a setpoint each tick and the companion's UTM_GLOBAL_POSITION on ~73 % of the
# ticks, which the radio relays one tick later to the vehicles within r_c (~29 each).
LOOP_TICK_HZ = 5.0
LOOP_OUT_1HZ = ("HEARTBEAT", "SYS_STATUS", "SYSTEM_TIME", "EXTENDED_SYS_STATE", "MISSION_CURRENT")


def write_loop_log(path: str, run: SynthRun, *, r_c_m: float = 80.0, utm_share: float = 0.73,
                   rx_share: float = 0.9, **writer_kw) -> SynthRun:
    """Write a synthetic run with the MAVLink traffic of the SITL loop (``LOOP_*`` above),
    radio relays included; the random choices come from the run's seed."""
    from scipy.spatial import cKDTree

    n = run.pos_ned_m.shape[1]
    rate = 1.0 / float(run.times_s[1] - run.times_s[0])
    every = max(1, int(round(rate / LOOP_TICK_HZ)))
    synth = MavlinkSynth(n, run.config.get("home", DEFAULT_HOME))
    rng = np.random.default_rng(int(run.config.get("seed", 0)) + 1)
    mode = np.full(n, 3, dtype=np.uint8)
    frames, relay = 0, []
    with RunLogWriter(path, run.config, n, "run", rate, **writer_kw) as w:
        for k, t in enumerate(run.times_s):
            t = float(t)
            w.state(t, run.pos_ned_m[k], run.vel_ned_m_s[k], mode)
            w.targets(t, run.tgt_last_ned_m[k], run.tgt_next_ned_m[k])
            if k % every:
                continue
            pos, vel, tgt = run.pos_ned_m[k], run.vel_ned_m_s[k], run.tgt_next_ned_m[k]
            p_lla = ned_to_geodetic(pos, synth.home).tolist()
            t_lla = ned_to_geodetic(tgt, synth.home).tolist()
            for j, raw, rx in relay:                   # last tick's UTM frames arrive
                for r in rx:
                    w.mavlink(t, r, "radio", "in", raw)
                frames += len(rx)
            relay = []
            second = (k // every) % int(LOOP_TICK_HZ) == 0
            utm = rng.random(n) < utm_share
            nbrs = cKDTree(pos[:, :2]).query_ball_point(pos[:, :2], r_c_m)
            for i in range(n):
                out = [synth.frame("LOCAL_POSITION_NED", "offboard", "out", i, t, pos[i],
                                   vel[i], tgt[i])]
                if second:
                    out += [synth.frame(m, "offboard", "out", i, t, pos[i], vel[i], tgt[i])
                            for m in LOOP_OUT_1HZ]
                inn = [synth.frame("SET_POSITION_TARGET_LOCAL_NED", "offboard", "in", i, t,
                                   pos[i], vel[i], tgt[i])]
                if utm[i]:
                    inn.append(synth.frame("UTM_GLOBAL_POSITION", "offboard", "in", i, t,
                                           pos[i], vel[i], tgt[i], (p_lla[i], t_lla[i])))
                    rx = [r for r in nbrs[i] if r != i]
                    keep = rng.random(len(rx)) < rx_share
                    relay.append((i, inn[-1], [r for r, ok in zip(rx, keep) if ok]))
                for f in out:
                    w.mavlink(t, i, "offboard", "out", f)
                for f in inn:
                    w.mavlink(t, i, "offboard", "in", f)
                frames += len(out) + len(inn)
        w.close({"synthetic": True, "frames": frames})
    run.frames = frames
    return run


def write_synth_log(path: str, run: SynthRun, *, mavlink_rates: dict | None = None,
                    events: bool = True, source: str = "sitl", **writer_kw) -> SynthRun:
    """Write a synthetic run (state and targets every sample, MAVLink at the given rates)."""
    n = run.pos_ned_m.shape[1]
    rate = 1.0 / float(run.times_s[1] - run.times_s[0])
    synth = MavlinkSynth(n, run.config.get("home", DEFAULT_HOME)) if mavlink_rates else None
    mode = np.full(n, 3, dtype=np.uint8)
    frames = 0
    with RunLogWriter(path, run.config, n, source, rate, **writer_kw) as w:
        for k, t in enumerate(run.times_s):
            t = float(t)
            w.state(t, run.pos_ned_m[k], run.vel_ned_m_s[k], mode)
            w.targets(t, run.tgt_last_ned_m[k], run.tgt_next_ned_m[k])
            if events and k % 100 == 50:
                w.event(t, k % n, "mode_change", f"v{k % n + 1} OFFBOARD")
            if synth is None:
                continue
            for (link, direction), mix in mavlink_rates.items():
                for name, hz in mix.items():
                    every = max(1, int(round(rate / hz)))
                    reps = max(1, int(round(hz / rate)))
                    if k % every:
                        continue
                    for i in range(n):
                        f = synth.frame(name, link, direction, i, t, run.pos_ned_m[k, i],
                                        run.vel_ned_m_s[k, i], run.tgt_next_ned_m[k, i])
                        for _ in range(reps):
                            w.mavlink(t, i, link, direction, f)
                        frames += reps
        w_summary = {"synthetic": True, "frames": frames}
        w.close(w_summary)
    run.frames = frames
    return run

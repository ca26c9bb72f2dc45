"""No datagram can take the SITL down: a seeded fuzzer sends every message of pymavlink's
``common`` dialect (random and extreme field values: NaN, ±Inf, limits, random bytes,
truncated payloads) and every MAV_CMD in COMMAND_LONG and COMMAND_INT to both ports of
one vehicle, in both flavours, while a client flies another vehicle.  That vehicle's
heartbeat and position rates must not drop, no handler may fail, and the server's memory
stays bounded.  The bursts of tests/sitl_bursts.py (floods of empty PARAM_REQUEST_LIST and
COMMAND_LONG frames, 0xFD bytes, relayed UTM_GLOBAL_POSITION) at one vehicle leave another
vehicle's LOCAL_POSITION_NED gaps <= 0.5 s and HEARTBEAT gaps <= 1.5 s on a real listener."""
from __future__ import annotations

import math
import random
import re
import socket
import struct
import threading
import time

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mav

from sitl import flavours as fl
from logs.mavframe import FrameTx
from sitl.server import SitlServer
from sitl_bursts import GapWatch, bursts, measure
from test_sitl_util import GCS_BIND_OFFSET, command, connect, latest, send_velocity, sitl

M = mavutil.mavlink
F32_MAX = 3.4028234e38
FLOATS = (math.nan, math.inf, -math.inf, 0.0, -0.0, F32_MAX, -F32_MAX, 1e-45, 1.0, -1.0,
          2.0 ** 31, 3e9, -3e9, 1e7, 90.0, 180.0)
INT_LIMITS = {"int8_t": (-128, 127), "uint8_t": (0, 255), "int16_t": (-2**15, 2**15 - 1),
              "uint16_t": (0, 2**16 - 1), "int32_t": (-2**31, 2**31 - 1),
              "uint32_t": (0, 2**32 - 1), "int64_t": (-2**63, 2**63 - 1),
              "uint64_t": (0, 2**64 - 1), "uint8_t_mavlink_version": (0, 255)}
FRAMES = (0, 1, 2, 3, 5, 6, 8, 10, 11, 12, 255)
HANDLED = (*SitlServer.HANDLERS, mav.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED,
           mav.MAVLINK_MSG_ID_UTM_GLOBAL_POSITION)
PARAM_NAMES = [n.encode() for n in (*fl.PX4_PARAMS, *fl.AP_PARAMS, *fl.SIM_PARAMS)]


SMALL = (0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 9.0, 16.0, 21196.0, -1.0, -2.0)


def _float(rng: random.Random) -> float:
    r = rng.random()
    if r < 0.25:
        return rng.choice(SMALL)                 # meaningful values: modes, flags, magic
    if r < 0.6:
        return rng.choice(FLOATS)
    if r < 0.8:
        return rng.uniform(-1e4, 1e4)
    return struct.unpack("<f", rng.randbytes(4))[0]          # any bit pattern, NaNs too


def _int(rng: random.Random, ftype: str) -> int:
    lo, hi = INT_LIMITS[ftype]
    return rng.choice((lo, hi, 0, 1, rng.randint(lo, hi)))


def _value(rng: random.Random, ftype: str, n: int, sysid: int, name: str):
    if name == "target_system":
        return sysid if rng.random() < 0.85 else rng.randint(0, 255)
    if name == "target_component":
        return rng.choice((0, 1, 1, 1, rng.randint(0, 255)))
    if name == "param_id" and rng.random() < 0.8:
        return rng.choice(PARAM_NAMES)               # real names reach the setters
    if name == "param_type" and rng.random() < 0.5:
        return rng.choice((fl.F32, fl.I32, fl.I16, fl.I8))
    if ftype == "char":
        return rng.randbytes(n) if n else bytes([rng.randint(0, 255)])
    one = (lambda: _float(rng)) if ftype in ("float", "double") else (lambda: _int(rng, ftype))
    return [one() for _ in range(n)] if n else one()


def _field_offsets(cls) -> dict[str, int]:
    tokens = re.findall(r"\d*[a-zA-Z]", cls.unpacker.format[1:])
    out, pos = {}, 0
    for name, tok in zip(cls.ordered_fieldnames, tokens):
        out[name] = pos
        pos += struct.calcsize("<" + tok)
    return out


def _message_frames(rng: random.Random, sysid: int) -> list[bytes]:
    """Per message: two pymavlink-packed frames of random/extreme values (30 for the
    messages the SITL handles), one frame of random payload bytes (targets kept) and one
    truncated random payload."""
    enc = mav.MAVLink(None, srcSystem=255, srcComponent=190)
    tx = FrameTx(255, 190)
    out = []
    for msgid, cls in sorted(mav.mavlink_map.items()):
        for _ in range(30 if msgid in HANDLED else 2):
            vals = [_value(rng, cls.fieldtypes[k], cls.array_lengths[k], sysid, name)
                    for k, name in enumerate(cls.ordered_fieldnames)]
            kw = dict(zip(cls.ordered_fieldnames, vals))
            try:
                out.append(bytes(cls(*(kw[f] for f in cls.fieldnames)).pack(enc)))
            except Exception:
                pass                        # pymavlink cannot pack it: the raw variants cover it
        size = cls.unpacker.size
        offs = _field_offsets(cls)
        for cut in (size, rng.randint(1, size)):
            body = bytearray(rng.randbytes(size))
            for name, sid in (("target_system", sysid), ("target_component", 1)):
                if name in offs:
                    body[offs[name]] = sid
            out.append(tx.frame(msgid, bytes(body[:cut])))
    return out


def _param_frames(rng: random.Random, sysid: int) -> list[bytes]:
    """PARAM_SET of every parameter with every type and extreme values (also raw bits)."""
    enc = mav.MAVLink(None, srcSystem=255, srcComponent=190)
    out = []
    for name in PARAM_NAMES + [b"NO_SUCH_PARAM", b""]:
        for ptype in (fl.F32, fl.I32, fl.I16, fl.I8, rng.randint(0, 255)):
            for value in FLOATS + (_float(rng),):
                out.append(bytes(mav.MAVLink_param_set_message(
                    sysid, 1, name, value, ptype).pack(enc)))
        out.append(bytes(mav.MAVLink_param_request_read_message(sysid, 1, name, -1).pack(enc)))
    return out


def _command_frames(rng: random.Random, sysid: int) -> list[bytes]:
    """Every MAV_CMD as COMMAND_LONG (two variants) and COMMAND_INT (two variants)."""
    enc = mav.MAVLink(None, srcSystem=255, srcComponent=190)
    out = []
    for cmd in sorted(mav.enums["MAV_CMD"]):
        if cmd == mav.MAV_CMD_ENUM_END:
            continue
        for _ in range(2):
            p = [_float(rng) for _ in range(7)]
            out.append(bytes(mav.MAVLink_command_long_message(
                sysid, rng.choice((0, 1)), cmd, rng.randint(0, 255), *p).pack(enc)))
            x, y = (_int(rng, "int32_t") for _ in range(2))
            out.append(bytes(mav.MAVLink_command_int_message(
                sysid, rng.choice((0, 1)), rng.choice(FRAMES), cmd, 0, rng.randint(0, 1),
                *p[:4], x, y, p[6]).pack(enc)))
    return out


class Watch(threading.Thread):
    """Flies vehicle 2 (keeps its setpoint stream) and records its telemetry arrivals."""

    def __init__(self, m, vel) -> None:
        super().__init__(daemon=True)
        self.m, self.vel = m, vel
        self.pos: list[tuple[float, int]] = []       # (wall, time_boot_ms)
        self.hb: list[float] = []
        self.stop = False

    def run(self) -> None:
        next_sp = 0.0
        while not self.stop:
            now = time.monotonic()
            if now >= next_sp:
                send_velocity(self.m, *self.vel)
                next_sp = now + 0.05
            msg = self.m.recv_match(blocking=True, timeout=0.02)
            if msg is None or msg.get_srcSystem() != 2:
                continue
            if msg.get_type() == "LOCAL_POSITION_NED":
                self.pos.append((time.monotonic(), msg.time_boot_ms))
            elif msg.get_type() == "HEARTBEAT":
                self.hb.append(time.monotonic())


def _fly(m, flavour: str, vel) -> None:
    if flavour == "px4":
        assert command(m, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
        assert command(m, M.MAV_CMD_NAV_TAKEOFF, *([math.nan] * 7)) == M.MAV_RESULT_ACCEPTED
        t0 = time.monotonic()
        while latest(m, "LOCAL_POSITION_NED").z > -2.0:
            assert time.monotonic() - t0 < 20
        for _ in range(6):
            send_velocity(m, *vel)
            time.sleep(0.03)
        assert command(m, M.MAV_CMD_DO_SET_MODE, 1, 6, 0) == M.MAV_RESULT_ACCEPTED
    else:
        assert command(m, M.MAV_CMD_DO_SET_MODE, 1, 4) == M.MAV_RESULT_ACCEPTED
        assert command(m, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
        assert command(m, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 3.0) == M.MAV_RESULT_ACCEPTED
        t0 = time.monotonic()
        while latest(m, "LOCAL_POSITION_NED").z > -2.5:
            assert time.monotonic() - t0 < 20
    send_velocity(m, *vel)


def _rss_kb(proc) -> int:
    assert proc.poll() is None, f"the SITL died: status {proc.returncode}"
    with open(f"/proc/{proc.pid}/status") as fh:
        return int(next(ln for ln in fh if ln.startswith("VmRSS")).split()[1])


def _blast(sock, frames: list[bytes], dsts: list[tuple], rng: random.Random) -> None:
    order = list(range(len(frames)))
    rng.shuffle(order)
    for k, j in enumerate(order):
        f = frames[j]
        if k % 5 == 0 and j + 1 < len(frames):
            f = f + frames[j + 1]                      # several frames in one datagram
        for d in dsts:
            sock.sendto(f, d)
        if k % 50 == 0:
            time.sleep(0.03)                           # ~1500 datagrams/s per port


@pytest.mark.parametrize("flavour,seed", [("px4", 101), ("ardupilot", 202)])
def test_fuzz_every_message_and_command_both_ports(flavour: str, seed: int) -> None:
    rng = random.Random(seed)
    vel = (1.5, 0.0, 0.0)
    with sitl(2, "--speed", "1", "--flavour", flavour) as s:
        m = connect(s.remote(1))
        _fly(m, flavour, vel)
        watch = Watch(m, vel)
        watch.start()
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        dsts = [("127.0.0.1", s.base), ("127.0.0.1", s.base + GCS_BIND_OFFSET)]
        frames = _message_frames(rng, 1) + _command_frames(rng, 1) + _param_frames(rng, 1)
        _blast(sock, frames, dsts, rng)               # warm-up round (imports, caches)
        time.sleep(0.5)
        rss0 = _rss_kb(s.proc)
        t0 = time.monotonic()
        n_sent = 0
        for _ in range(3):
            frames = _message_frames(rng, 1) + _command_frames(rng, 1) + _param_frames(rng, 1)
            _blast(sock, frames, dsts, rng)
            n_sent += len(frames) * 2
        t1 = time.monotonic()
        time.sleep(0.5)
        rss1 = _rss_kb(s.proc)
        watch.stop = True
        watch.join(2)
        assert s.proc.poll() is None, "the SITL died"
        # the flown vehicle still answers and still flies where it was told
        assert command(m, M.MAV_CMD_REQUEST_MESSAGE, 148) == M.MAV_RESULT_ACCEPTED
        p = latest(m, "LOCAL_POSITION_NED")
        assert p.vx > 0.4, p
        summary = s.stop()
    assert n_sent > 6000
    assert summary.get("handler_errors") == 0, summary.get("handler_error_kinds")
    assert summary["overruns"] == 0
    pos = [(w, tb) for w, tb in watch.pos if t0 <= w <= t1]
    span_s = (pos[-1][1] - pos[0][1]) / 1000.0
    assert span_s >= 0.8 * (t1 - t0), (span_s, t1 - t0)       # vehicle time kept pace
    assert len(pos) >= 0.95 * span_s / 0.2, (len(pos), span_s)  # 5 Hz position, none lost
    gaps = [b[0] - a[0] for a, b in zip(pos, pos[1:])]
    assert max(gaps) < 0.6, max(gaps)                           # never stalled
    hb = [w for w in watch.hb if t0 <= w <= t1]
    assert len(hb) >= span_s - 1.5, (len(hb), span_s)           # 1 Hz heartbeat
    assert rss1 - rss0 < 3000, (rss0, rss1)                     # kB: bounded memory


@pytest.mark.slow
def test_bursts_at_one_vehicle_do_not_stall_another() -> None:
    """Each burst of item 3 of "SITL round three", aimed at vehicle 0's offboard port (the
    UTM frames reach vehicle 1 through the radio): vehicle 1's listener keeps its 5 Hz
    position and 1 Hz heartbeat, and the drops are counted in the summary."""
    rng = random.Random(303)
    with sitl(2, "--speed", "1") as s:
        m = connect(s.remote(1))
        watch = GapWatch(m, 2)
        watch.start()
        time.sleep(1.0)
        gaps = {name: measure(watch, ("127.0.0.1", s.base), dgrams)
                for name, dgrams in bursts(rng).items()}
        watch.stop = True
        watch.join(2)
        # the hit vehicle still answers in full (its link now replies to whoever sends)
        p = mavutil.mavlink_connection(f"udpin:127.0.0.1:{s.remote(0)}", source_system=255,
                                       source_component=190, dialect="common")
        enc = mav.MAVLink(None, srcSystem=255, srcComponent=190)
        p.port.sendto(bytes(mav.MAVLink_param_request_list_message(1, 1).pack(enc)),
                      ("127.0.0.1", s.base))
        names = set()
        t0 = time.monotonic()
        while time.monotonic() - t0 < 5 and len(names) < len(fl.PX4_PARAMS):
            v = p.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.5)
            if v is not None:
                names.add(v.param_id)
        summary = s.stop()
    for name, (lpn, hb) in gaps.items():
        assert lpn <= 0.5 and hb <= 1.5, (name, lpn, hb)
    assert len(names) >= len(fl.PX4_PARAMS), names
    d = summary["dropped_per_vehicle"]
    assert d[0]["input_datagrams"] > 0 and d[0]["radio"] > 0, d
    assert sum(d[1].values()) == 0, d
    assert summary["handler_errors"] == 0, summary["handler_error_kinds"]

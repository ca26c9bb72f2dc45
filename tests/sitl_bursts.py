"""Input bursts aimed at one vehicle, and the telemetry gaps they cause on another
vehicle's listener (shared by tests/test_sitl_fuzz.py and bench/sitl_isolation.py).

The bursts are those of "SITL round three": five datagrams of 5,416 empty
PARAM_REQUEST_LIST frames, ten 65 KB datagrams of empty COMMAND_LONG frames, of 0xFD
bytes, and of UTM_GLOBAL_POSITION frames (which the radio relays to the other vehicle)."""
from __future__ import annotations

import random
import socket
import threading
import time

from pymavlink.dialects.v20 import common as mav

from logs.mavframe import CRC, CRC_EXTRA, HDR, crc16

DATAGRAM = 65_000


def empty_frame(msgid: int, seq: int = 0, sysid: int = 255) -> bytes:
    """A MAVLink 2 frame with a zero-length payload (all fields zero: target 0 = all)."""
    hdr = HDR.pack(0xFD, 0, 0, 0, seq & 0xFF, sysid, 190, msgid & 0xFFFF, msgid >> 16)
    return hdr + CRC.pack(crc16(hdr[1:], CRC_EXTRA[msgid]))


def _utm_frame(rng: random.Random, seq: int) -> bytes:
    enc = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    enc.seq = seq & 0xFF
    lat = 473977420 + rng.randint(-99, 99)
    m = mav.MAVLink_utm_global_position_message(
        time=int(time.time() * 1e6), uas_id=list(b"burst".ljust(18, b"\0")), lat=lat,
        lon=85455940, alt=490000, relative_alt=2000, vx=0, vy=0, vz=0, h_acc=100, v_acc=100,
        vel_acc=100, next_lat=lat, next_lon=85455940, next_alt=490000, update_rate=20,
        flight_state=3, flags=31)
    return bytes(m.pack(enc))


def bursts(rng: random.Random) -> dict[str, list[bytes]]:
    """Name → the datagrams of one burst."""
    prl = b"".join(empty_frame(mav.MAVLINK_MSG_ID_PARAM_REQUEST_LIST, k) for k in range(5416))
    n_cmd = DATAGRAM // 12
    cmd = b"".join(empty_frame(mav.MAVLINK_MSG_ID_COMMAND_LONG, k) for k in range(n_cmd))
    utm_one = _utm_frame(rng, 0)
    utm = b"".join(_utm_frame(rng, k) for k in range(DATAGRAM // len(utm_one)))
    return {"param_request_list": [prl] * 5, "command_long": [cmd] * 10,
            "0xFD": [b"\xfd" * DATAGRAM] * 10, "utm_relay": [utm] * 10}


class GapWatch(threading.Thread):
    """Listens on one vehicle's link and records when LOCAL_POSITION_NED and HEARTBEAT
    of system ``sysid`` arrive (wall clock); keeps the vehicle's setpoint stream if
    ``keep`` is given (a callable sending one setpoint)."""

    def __init__(self, m, sysid: int, keep=None) -> None:
        super().__init__(daemon=True)
        self.m, self.sysid, self.keep = m, sysid, keep
        self.pos: list[float] = []
        self.hb: list[float] = []
        self.stop = False

    def run(self) -> None:
        next_sp = 0.0
        while not self.stop:
            now = time.monotonic()
            if self.keep is not None and now >= next_sp:
                self.keep()
                next_sp = now + 0.05
            msg = self.m.recv_match(blocking=True, timeout=0.02)
            if msg is None or msg.get_srcSystem() != self.sysid:
                continue
            t = msg.get_type()
            if t == "LOCAL_POSITION_NED":
                self.pos.append(time.monotonic())
            elif t == "HEARTBEAT":
                self.hb.append(time.monotonic())

    def gaps(self, t0: float, t1: float) -> tuple[float, float]:
        """Largest LOCAL_POSITION_NED and HEARTBEAT gaps (s) over [t0, t1], counting the
        time from t0 to the first arrival and from the last one to t1."""
        def worst(ts: list[float]) -> float:
            pts = [t0] + [t for t in ts if t0 <= t <= t1] + [t1]
            return max(b - a for a, b in zip(pts, pts[1:]))
        return worst(self.pos), worst(self.hb)


def send_burst(dst: tuple, datagrams: list[bytes]) -> None:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 21)
    try:
        for d in datagrams:
            sock.sendto(d, dst)
    finally:
        sock.close()


def measure(watch: GapWatch, dst: tuple, datagrams: list[bytes], after_s: float = 3.0
            ) -> tuple[float, float]:
    """Send one burst to ``dst`` and return the gaps (LPN, HEARTBEAT) on ``watch`` over
    the burst and ``after_s`` after it (the radio delivers relayed frames 1 s later)."""
    t0 = time.monotonic()
    send_burst(dst, datagrams)
    time.sleep(after_s)
    return watch.gaps(t0, time.monotonic())

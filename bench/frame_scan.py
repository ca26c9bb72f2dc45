"""CPU time per frame of the one MAVLink frame scanner (logs.framescan), as the SITL calls
it (every id, within an input budget) and as a companion's Link does (wanted ids only,
decoded into the link's parts): a datagram of 40 relayed UTM_GLOBAL_POSITION frames plus
autopilot telemetry, as a companion hears it in a dense fleet.

    python bench/frame_scan.py [--reps 2000]
"""
from __future__ import annotations

import argparse
import socket
import time

from pymavlink.dialects.v20 import common as mav

from autopilot_bridge.link import WANTED, Link
from logs.framescan import scan_frames


def datagram() -> list[bytes]:
    out = []
    for i in range(40):
        e = mav.MAVLink(None, srcSystem=i + 2, srcComponent=191)
        out.append(e.utm_global_position_encode(
            time=0, uas_id=bytes(18), lat=473977420 + 100 * i, lon=85455940, alt=491000,
            relative_alt=3000, vx=100, vy=-50, vz=0, h_acc=0, v_acc=0, vel_acc=0,
            next_lat=473977420, next_lon=85455940, next_alt=491000, update_rate=20,
            flight_state=3, flags=0xFF).pack(e))
    ap = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    out += [ap.local_position_ned_encode(400, 1.0, 2.0, -20.0, 0.5, 0.0, 0.0).pack(ap),
            ap.heartbeat_encode(2, 12, 0, 6 << 16, 4).pack(ap),
            ap.attitude_encode(400, 0, 0, 0, 0, 0, 0).pack(ap)]
    return out


def best_us_per_frame(fn, reps: int, frames: int) -> float:
    best = float("inf")
    for _ in range(7):
        t = time.process_time()
        for _ in range(reps):
            fn()
        best = min(best, time.process_time() - t)
    return best / reps / frames * 1e6


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--reps", type=int, default=2000)
    reps = ap.parse_args().reps
    frames = datagram()
    data = b"".join(frames)
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    link = Link(f"udpin:127.0.0.1:{port}", target_sysid=1)
    try:
        rows = [("SITL scan (every id, budget)", lambda: scan_frames(data, None, None, limit=600)),
                ("companion scan (wanted ids)",
                 lambda: scan_frames(data, None, None, wanted=WANTED, mavlink1=True,
                                     keep_raw=False)),
                ("companion Link.handle (scan + decode + parts)", lambda: link.handle(data))]
        for name, fn in rows:
            print(f"{name:<46} {best_us_per_frame(fn, reps, len(frames)):6.2f} us CPU/frame")
    finally:
        link.close()


if __name__ == "__main__":
    main()

"""CPU cost of the SITL server per vehicle per simulated second.

For each N: start ``uavtraffic sitl --n N`` (real time, default telemetry rates, GCS links
open) and one lightweight load-generator process that puts every vehicle in OFFBOARD and
streams a velocity setpoint plus a UTM_GLOBAL_POSITION radio frame per vehicle at 5 Hz
(pre-packed frames, one socket per vehicle).  Reports the server's CPU time (user+sys from
/proc) over a measurement window, per vehicle per simulated second, and the real-time lag.

    python bench/sitl_server.py [--n 10 100 200] [--seconds 20]
"""
from __future__ import annotations

import argparse
import os
import random
import signal
import socket
import subprocess
import sys
import tempfile
import time

PY = sys.executable
LOAD = r"""
import socket, sys, time, selectors, math
from pymavlink.dialects.v20 import common as mav
base, n, secs = int(sys.argv[1]), int(sys.argv[2]), float(sys.argv[3])
enc = mav.MAVLink(None, srcSystem=255, srcComponent=190)
socks = []
for i in range(n):
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", base + 5000 + i)); s.setblocking(False); socks.append(s)
dst = [("127.0.0.1", base + i) for i in range(n)]
nan = float("nan")
def sp(i, t_ms):
    return mav.MAVLink_set_position_target_local_ned_message(
        t_ms, i + 1, 1, 1, 0b0000111111000111, 0, 0, 0, 1.0, 0.5, -0.2, 0, 0, 0, 0, 0).pack(enc)
utm = [mav.MAVLink_utm_global_position_message(0, bytes(18), 473977420, 85455940, 490000, 2000,
       0, 0, 0, 0, 0, 0, 473977420, 85455940, 490000, 20, 3, 0).pack(enc) for i in range(n)]
for r in range(10):                      # setpoint stream, then OFFBOARD + arm
    for i in range(n):
        socks[i].sendto(sp(i, 0), dst[i])
    time.sleep(0.05)
for i in range(n):
    socks[i].sendto(mav.MAVLink_command_long_message(i + 1, 1, 176, 0, 1, 6, 0, 0, 0, 0, 0).pack(enc), dst[i])
    socks[i].sendto(mav.MAVLink_command_long_message(i + 1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(enc), dst[i])
t0 = time.monotonic(); k = 0; rx = 0
while time.monotonic() - t0 < secs:
    k += 1
    frames = [sp(i, 0) for i in range(n)]
    for i in range(n):
        socks[i].sendto(utm[i], dst[i]); socks[i].sendto(frames[i], dst[i])
        while True:
            try:
                socks[i].recv(65535); rx += 1
            except BlockingIOError:
                break
    time.sleep(max(0.0, t0 + k * 0.2 - time.monotonic()))
print(rx)
"""


def _cpu_s(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as fh:
        f = fh.read().rsplit(")", 1)[1].split()
    return (int(f[11]) + int(f[12])) / os.sysconf("SC_CLK_TCK")


def _free_base(n: int) -> int:
    for _ in range(200):
        p = random.randrange(20000, 60000 - 5000 - n)
        ok = True
        for q in [*range(p, p + n), *range(p + 3990, p + 3990 + n), *range(p + 5000, p + 5000 + n),
                  p + 4900]:
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            try:
                s.bind(("127.0.0.1", q))
            except OSError:
                ok = False
            finally:
                s.close()
            if not ok:
                break
        if ok:
            return p
    raise RuntimeError("no free ports")


def bench(n: int, seconds: float, warmup: float = 4.0) -> dict:
    base = _free_base(n)
    tmp = tempfile.mkdtemp()
    ready = os.path.join(tmp, "ready")
    srv = subprocess.Popen([PY, "-m", "uavtraffic", "sitl", "--n", str(n), "--base-port", str(base),
                            "--quiet", "--ready-file", ready, "--spawn-grid", "20",
                            "--remote-base", str(base + 5000), "--gcs-remote", str(base + 4900),
                            "--summary", os.path.join(tmp, "summary.json")],
                           stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    while not os.path.exists(ready):
        if srv.poll() is not None:
            raise RuntimeError(srv.stderr.read())
        time.sleep(0.05)
    load = subprocess.Popen([PY, "-c", LOAD, str(base), str(n), str(seconds + warmup + 2)],
                            stdout=subprocess.PIPE, text=True)
    time.sleep(warmup)
    c0, w0, l0 = _cpu_s(srv.pid), time.monotonic(), _cpu_s(load.pid)
    time.sleep(seconds)
    c1, w1, l1 = _cpu_s(srv.pid), time.monotonic(), _cpu_s(load.pid)
    load.communicate(timeout=60)
    srv.send_signal(signal.SIGINT)
    srv.communicate(timeout=30)
    import json
    with open(os.path.join(tmp, "summary.json")) as fh:
        summary = json.load(fh)
    sim_s = w1 - w0                       # real time: simulated seconds = wall seconds
    cpu = c1 - c0
    return {"n": n, "cpu_s_per_sim_s": cpu / sim_s,
            "us_per_vehicle_per_sim_s": 1e6 * cpu / sim_s / n,
            "load_cpu_per_s": (l1 - l0) / sim_s, "overruns": summary["overruns"],
            "frames_out_per_s": summary["frames_out"] / summary["t_end_s"],
            "frames_in_per_s": summary["frames_in"] / summary["t_end_s"],
            "radio_relayed_per_s": summary["radio_relayed"] / summary["t_end_s"]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, nargs="+", default=[10, 100, 200])
    ap.add_argument("--seconds", type=float, default=20.0)
    a = ap.parse_args()
    print(f"{'N':>5} {'server CPU s/sim s':>19} {'µs/vehicle/sim s':>17} {'frames out/s':>13} "
          f"{'in/s':>7} {'radio/s':>8} {'overruns':>8} {'loadgen CPU':>11}")
    for n in a.n:
        for attempt in range(3):
            r = bench(n, a.seconds)
            if r["frames_in_per_s"] > 4 * n:
                break
        print(f"{r['n']:>5} {r['cpu_s_per_sim_s']:>19.3f} {r['us_per_vehicle_per_sim_s']:>17.0f} "
              f"{r['frames_out_per_s']:>13.0f} {r['frames_in_per_s']:>7.0f} "
              f"{r['radio_relayed_per_s']:>8.0f} {r['overruns']:>8} {r['load_cpu_per_s']:>11.3f}",
              flush=True)


if __name__ == "__main__":
    main()

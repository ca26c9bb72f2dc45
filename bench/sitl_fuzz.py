"""The SITL under fuzz: datagrams per second it absorbs and its memory over many rounds.

Starts ``uavtraffic sitl --n 2`` and sends rounds of the suite's fuzz frames (every
``common`` message with random/extreme values, every MAV_CMD as COMMAND_LONG and
COMMAND_INT, every parameter with every type and extreme values; see
tests/test_sitl_fuzz.py) to both ports of vehicle 1 as fast as the socket takes them.
Prints per round the datagrams sent, the server's CPU time for them and its RSS.

    python bench/sitl_fuzz.py [--flavour px4] [--rounds 10] [--seed 1]
"""
from __future__ import annotations

import argparse
import os
import random
import socket
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "tests"))

from test_sitl_fuzz import _command_frames, _message_frames, _param_frames  # noqa: E402
from test_sitl_util import GCS_BIND_OFFSET, Sitl  # noqa: E402


def _cpu_s(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as fh:
        f = fh.read().rsplit(")", 1)[1].split()
    return (int(f[11]) + int(f[12])) / os.sysconf("SC_CLK_TCK")


def _rss_mb(pid: int) -> float:
    with open(f"/proc/{pid}/status") as fh:
        return int(next(ln for ln in fh if ln.startswith("VmRSS")).split()[1]) / 1024


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--flavour", default="px4")
    ap.add_argument("--rounds", type=int, default=10)
    ap.add_argument("--seed", type=int, default=1)
    a = ap.parse_args()
    rng = random.Random(a.seed)
    s = Sitl(2, "--flavour", a.flavour, "--speed", "1")
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    dsts = [("127.0.0.1", s.base), ("127.0.0.1", s.base + GCS_BIND_OFFSET)]
    print(f"{'round':>5} {'datagrams':>9} {'wall s':>7} {'server CPU s':>12} "
          f"{'us/datagram':>11} {'RSS MB':>7}")
    try:
        for r in range(a.rounds):
            frames = _message_frames(rng, 1) + _command_frames(rng, 1) + _param_frames(rng, 1)
            c0, t0 = _cpu_s(s.proc.pid), time.monotonic()
            for k, f in enumerate(frames):
                for d in dsts:
                    sock.sendto(f, d)
                if k % 200 == 0:
                    time.sleep(0.01)          # let the server's receive buffer drain
            time.sleep(0.3)
            cpu = _cpu_s(s.proc.pid) - c0
            n = 2 * len(frames)
            print(f"{r:>5} {n:>9} {time.monotonic() - t0:>7.2f} {cpu:>12.2f} "
                  f"{1e6 * cpu / n:>11.1f} {_rss_mb(s.proc.pid):>7.1f}", flush=True)
        summary = s.stop()
        print(f"handler errors {summary['handler_errors']}; frames in {summary['frames_in']}; "
              f"rejected {sum(summary['rejected_total'].values())}; overruns "
              f"{summary['overruns']}")
    finally:
        if s.proc.poll() is None:
            s.proc.kill()


if __name__ == "__main__":
    main()

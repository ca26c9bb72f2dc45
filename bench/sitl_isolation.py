"""Isolation of the SITL's vehicles: the telemetry gaps one vehicle's listener sees while
another vehicle's port is hit by the bursts of tests/sitl_bursts.py (empty
PARAM_REQUEST_LIST, empty COMMAND_LONG, 0xFD bytes, relayed UTM_GLOBAL_POSITION).

Starts ``uavtraffic sitl --n 2``; vehicle 1 (sysid 2) is watched on its offboard link;
bursts go to vehicle 0's offboard port.  Prints per burst and repeat the largest gap of
LOCAL_POSITION_NED (5 Hz; target <= 0.5 s) and HEARTBEAT (1 Hz; target <= 1.5 s), and
the SITL's drop counters at the end.

    python bench/sitl_isolation.py [--repeats 3] [--flavour px4] [--seed 1]
"""
from __future__ import annotations

import argparse
import json
import os
import random
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "tests"))

from sitl_bursts import GapWatch, bursts, measure  # noqa: E402
from test_sitl_util import Sitl, connect  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--flavour", default="px4")
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()
    rng = random.Random(args.seed)
    s = Sitl(2, "--flavour", args.flavour, "--speed", "1")
    try:
        m = connect(s.remote(1))
        watch = GapWatch(m, 2)
        watch.start()
        time.sleep(1.5)
        base = watch.gaps(time.monotonic() - 1.4, time.monotonic())
        print(f"quiet: LOCAL_POSITION_NED gap {base[0]:.2f} s, HEARTBEAT gap {base[1]:.2f} s")
        for name, dgrams in bursts(rng).items():
            for r in range(args.repeats):
                lpn, hb = measure(watch, ("127.0.0.1", s.base), dgrams)
                print(f"{name:>20} #{r}: {len(dgrams)} x {len(dgrams[0])} B -> vehicle 0; "
                      f"vehicle 1 LOCAL_POSITION_NED gap {lpn:.2f} s, HEARTBEAT gap {hb:.2f} s",
                      flush=True)
        watch.stop = True
        summary = s.stop()
        print("drops:", json.dumps(summary.get("dropped_total", {})))
    finally:
        if s.proc.poll() is None:
            s.proc.kill()


if __name__ == "__main__":
    main()

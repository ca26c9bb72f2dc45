"""Log bench: size of a 100-vehicle full-length MAVLink run's MCAP log and the time
`uavtraffic metrics` needs to read it back (target ≤ 3 s, < ~150 MB).

    python bench/log_metrics.py [--n 100] [--duration 625] [--sim | --run] [--keep FILE]

Default: a synthetic SITL-like run (fleet state + targets at 10 Hz, Foxglove channels,
~60 real MAVLink frames/s per vehicle on offboard/gcs/radio links).  --sim logs a fast-path
RANDOM run (`uavtraffic sim --log`, no MAVLink); --run a real MAVLink run (`uavtraffic run`,
SITL + companions over loopback UDP, lockstep).
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=100)
    ap.add_argument("--duration", type=float, default=None,
                    help="seconds (default: the RANDOM scenario's full length, 10·L/v0)")
    ap.add_argument("--mfp", type=float, default=25.0)
    kind = ap.add_mutually_exclusive_group()
    kind.add_argument("--sim", action="store_true", help="log a fast-path run instead")
    kind.add_argument("--run", action="store_true", help="log a real MAVLink run instead")
    ap.add_argument("--base-port", type=int, default=42000, help="for --run")
    ap.add_argument("--keep", default=None, help="keep the log at this path")
    args = ap.parse_args()
    from logs.info import metrics_report
    from logs.metrics import format_table
    from logs.synth import DEFAULT_MAVLINK_RATES, synth_config, synth_fleet, write_synth_log

    from traffic_algos.algorithms.params import default_params
    from traffic_algos.sim.scenarios import Scenario

    duration = args.duration or Scenario(n=args.n, mfp_m=args.mfp).duration_s(
        default_params("cv").v0_m_s)
    path = args.keep or os.path.join(tempfile.mkdtemp(), "bench.mcap")
    t0 = time.perf_counter()
    if args.sim or args.run:
        cmd = [sys.executable, "-m", "uavtraffic", "sim" if args.sim else "run", "--n",
               str(args.n), "--mfp", str(args.mfp), "--duration", str(duration), "--json",
               "--log", path] + ([] if args.sim else ["--base-port", str(args.base_port)])
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
        frames = 0
        if args.run:
            from logs.info import log_info
            frames = log_info(path)["mavlink"]["messages"]
    else:
        cfg = synth_config(args.n, duration, mfp_m=args.mfp)
        run = write_synth_log(path, synth_fleet(cfg), mavlink_rates=DEFAULT_MAVLINK_RATES)
        frames = run.frames
    t_write = time.perf_counter() - t0
    size = os.path.getsize(path)
    t0 = time.perf_counter()
    log, m = metrics_report(path)
    t_read = time.perf_counter() - t0
    veh_s = args.n * float(log.times_s[-1])
    what = "fast path" if args.sim else "MAVLink run" if args.run else "synthetic MAVLink run"
    unit = "MAVLink messages (frames coalesced per tick)" if args.run else "MAVLink frames"
    print(f"log: {path} ({what}), N={args.n}, {log.times_s[-1]:.1f} s, {frames} {unit} "
          f"({frames / max(veh_s, 1e-9):.1f} /vehicle-s)")
    print(f"write {t_write:.1f} s | size {size / 1e6:.1f} MB | "
          f"{size / veh_s:.0f} bytes per vehicle-second")
    print(f"uavtraffic metrics (read + metrics): {t_read:.2f} s  (target <= 3 s)")
    print(format_table(m))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Log bench at 1000 vehicles: bytes per vehicle-second of a MAVLink-loop log, and the time
`uavtraffic metrics` needs for a full-length 1000-vehicle log (targets ≤ 2 KB/vehicle-s,
≤ 15 s).

    python bench/logs_1000.py [--n 1000] [--size-duration 60] [--duration S] [--keep DIR]

1. size: a synthetic log with the traffic a `uavtraffic run` records per vehicle (fleet
   state and targets at 10 Hz, the Foxglove channels, offboard in/out and the radio relays
   — ~29 per UTM frame — as real pymavlink frames; ``logs.synth.write_loop_log``) for
   --size-duration s; bytes per vehicle-second, split into the compact chunks (what
   `metrics` reads) and the rest.
2. metrics: a log of the full default run length (10·L/v0, 1976 s at N=1000, MFP 25 m)
   with the fleet channels and the Foxglove ones (--mavlink-full: with the MAVLink too,
   ~40 min of CPU to write); `uavtraffic metrics FILE --json` in a subprocess: its wall and
   CPU seconds (user+sys; the number that counts on a busy machine), and the reader's
   throughput.  The MAVLink adds chunks `metrics` never opens: part 1 times `metrics` on
   the size log as well, per second of flight.
"""
from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time


def chunk_split(path: str) -> tuple[int, int, int]:
    """(bytes of chunks holding the fleet state, of the other chunks, chunk count)."""
    from logs.reader import scan_summary

    sc, mm = scan_summary(path, {"/uavtraffic/fleet_state"})
    mm.close()
    compact = sum(c.length for c in sc.chunks if c.index)
    return compact, sum(c.length for c in sc.chunks) - compact, len(sc.chunks)


def timed_metrics(path: str) -> tuple[float, float, str]:
    """(wall s, CPU s, stdout) of `uavtraffic metrics PATH --json` in a fresh process."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    p = subprocess.run([sys.executable, "-m", "uavtraffic", "metrics", path, "--json"],
                       check=True, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu, p.stdout.strip()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=1000)
    ap.add_argument("--size-duration", type=float, default=60.0)
    ap.add_argument("--duration", type=float, default=None,
                    help="metrics log length, s (default: the RANDOM scenario's, 10·L/v0)")
    ap.add_argument("--mfp", type=float, default=25.0)
    ap.add_argument("--mavlink-full", action="store_true",
                    help="write the full-length log with the loop's MAVLink too (slow)")
    ap.add_argument("--flush", type=float, default=1e9,
                    help="the size log's flush interval, s of wall time (default: never)")
    ap.add_argument("--keep", default=None, help="keep the logs in this directory")
    args = ap.parse_args()
    from logs.reader import read_run
    from logs.synth import synth_config, synth_fleet, write_loop_log, write_synth_log
    from traffic_algos.algorithms.params import default_params
    from traffic_algos.sim.scenarios import Scenario

    out = args.keep or tempfile.mkdtemp()
    os.makedirs(out, exist_ok=True)
    n = args.n
    size_log = os.path.join(out, f"loop-{n}.mcap")
    t0 = time.process_time()
    # chunks cut by size, as in a real-time run (this synthetic writer is slower than that,
    # and the writer's 0.9 s wall-clock flush would cut them smaller here)
    run = write_loop_log(size_log, synth_fleet(synth_config(n, args.size_duration, mfp_m=args.mfp)),
                         flush_interval_s=args.flush)
    t_write = time.process_time() - t0
    size = os.path.getsize(size_log)
    veh_s = n * args.size_duration
    compact, bulk, chunks = chunk_split(size_log)
    print(f"size: {size_log}: N={n}, {args.size_duration:g} s, {run.frames / veh_s:.0f} MAVLink "
          f"frames/vehicle-s, {size / 1e6:.1f} MB in {chunks} chunks, written in {t_write:.0f} s CPU")
    print(f"  {size / veh_s:.0f} bytes per vehicle-second (target <= 2048): compact chunks "
          f"{compact / veh_s:.0f}, Foxglove + MAVLink chunks {bulk / veh_s:.0f}, "
          f"indexes and summary {(size - compact - bulk) / veh_s:.0f}")
    wall, cpu, _ = timed_metrics(size_log)
    print(f"  uavtraffic metrics on it: {wall:.2f} s wall, {cpu:.2f} s CPU")

    duration = args.duration or Scenario(n=n, mfp_m=args.mfp).duration_s(
        default_params("cv").v0_m_s)
    full_log = os.path.join(out, f"full-{n}.mcap")
    fleet = synth_fleet(synth_config(n, duration, mfp_m=args.mfp))
    t0 = time.process_time()
    if args.mavlink_full:
        write_loop_log(full_log, fleet)
    else:
        write_synth_log(full_log, fleet, source="run")
    t_write = time.process_time() - t0
    del fleet
    size = os.path.getsize(full_log)
    compact, bulk, chunks = chunk_split(full_log)
    print(f"metrics: {full_log}: N={n}, {duration:.0f} s (the default run length), "
          f"{'with' if args.mavlink_full else 'without'} MAVLink, {size / 1e6:.0f} MB in "
          f"{chunks} chunks ({compact / 1e6:.0f} MB compact), written in {t_write:.0f} s CPU")
    wall, cpu, res = timed_metrics(full_log)
    print(f"  uavtraffic metrics: {wall:.2f} s wall, {cpu:.2f} s CPU (target <= 15 s)")
    t0 = time.perf_counter()
    log = read_run(full_log)
    t_read = time.perf_counter() - t0
    raw = log.pos_ned_m.nbytes + log.vel_ned_m_s.nbytes + log.mode.nbytes
    print(f"  read_run: {t_read:.2f} s wall, {log.times_s.size} samples, "
          f"{raw / 1e6 / t_read:.0f} MB/s of fleet state, {compact / 1e6 / t_read:.0f} MB/s "
          f"of compressed chunks")
    print(f"  {res}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

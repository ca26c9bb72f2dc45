"""The whole MAVLink loop (SITL + companions over loopback UDP) at 100 and 200 vehicles
(or any N up to 1000).

    python bench/mavlink_loop.py [--n 100 200] [--rt-duration 35] [--ls-duration 60] [--profile]
                                 [--shards K]

Real time (`uavtraffic run --speed 1`): the fraction of companion control ticks answered
later than one control period after their vehicle time (target < 1 % at 200 vehicles).
Lockstep (`uavtraffic run`): the real-time factor, vehicle seconds (takeoff included) per
wall second of the whole job including process start-up (target >= 2x at 100).  Also the
frames per vehicle per tick each side handles.  --profile writes cProfile output of the
companions process (UAVTRAFFIC_PROFILE) and prints its top entries.

    python bench/mavlink_loop.py --radio-batch-compare [--n 100] [--ls-duration 31]

Lockstep runs with the radio relays batched (the default) and with --no-radio-batch: the
SITL's datagrams per tick (all, and those carrying radio frames), radio frames per tick,
the real-time factor and the CPU seconds of each process.  --shards K splits the SITL
over K processes (`run --shards K`, one companions process per shard).
"""
from __future__ import annotations

import argparse
import json
import os
import pstats
import subprocess
import sys
import tempfile

PY = [sys.executable, "-m", "uavtraffic"]


def job(n: int, extra: list[str], port: int, tmp: str, env: dict | None = None) -> dict:
    cmd = PY + ["run", "--n", str(n), "--json", "--base-port", str(port),
                "--log", os.path.join(tmp, f"n{n}.mcap"), *extra]
    p = subprocess.run(cmd, capture_output=True, text=True, env=env)
    if p.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed: {p.stderr.strip()}")
    return json.loads(p.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, nargs="+", default=[100, 200])
    ap.add_argument("--rt-duration", type=float, default=35.0, help="scenario seconds, real time (>= 30 s transient)")
    ap.add_argument("--ls-duration", type=float, default=60.0, help="scenario seconds, lockstep")
    ap.add_argument("--base-port", type=int, default=52000)
    ap.add_argument("--profile", action="store_true")
    ap.add_argument("--shards", type=int, default=1, help="SITL processes (run --shards)")
    ap.add_argument("--radio-batch-compare", action="store_true",
                    help="lockstep runs with and without --radio-batch (see above)")
    args = ap.parse_args()
    if args.radio_batch_compare:
        return batch_compare(args)
    with tempfile.TemporaryDirectory() as tmp:
        for n in args.n:
            env = None
            prof = os.path.join(tmp, f"companions{n}.prof")
            if args.profile:
                env = {**os.environ, "UAVTRAFFIC_PROFILE": prof}
            shards = ["--shards", str(args.shards)]
            rt = job(n, ["--speed", "1", "--duration", f"{args.rt_duration:g}", *shards],
                     args.base_port, tmp)
            ls = job(n, ["--duration", f"{args.ls_duration:g}", *shards], args.base_port, tmp, env)
            vt = ls["t0_s"] + args.ls_duration
            ticks = max(1, ls["ticks"])
            print(f"N={n:4d} shards={args.shards}  real time: {rt['ticks']} ticks, late {100 * rt['late_fraction']:.3f} % "
                  f"(max lateness {rt['max_late_s'] * 1000:.0f} ms)  |  lockstep: {vt:.0f} vehicle-s "
                  f"in {ls['wall_s']:.1f} s wall = {vt / ls['wall_s']:.2f}x real time  |  companion "
                  f"frames/tick in {ls['frames_in'] / ticks:.1f} (UTM {ls['utm_in'] / ticks:.1f}) "
                  f"out {ls['frames_out'] / ticks:.2f}; SITL frames/vehicle/tick in "
                  f"{ls['sitl']['frames_in'] / max(1, ls['sitl']['ticks']) / n:.1f} out "
                  f"{ls['sitl']['frames_out'] / max(1, ls['sitl']['ticks']) / n:.1f}; real-time "
                  f"SITL overruns {rt['sitl']['overruns']}; late SITL ticks "
                  f"{100 * (rt['late_tick_share'] or 0):.1f} %; CPU per vehicle-second "
                  f"{1000 * rt['cpu_s']['per_vehicle_s']:.2f} ms real time, "
                  f"{1000 * ls['cpu_s']['per_vehicle_s']:.2f} ms lockstep", flush=True)
            if args.profile and os.path.exists(prof):
                pstats.Stats(prof).sort_stats("tottime").print_stats(12)


def batch_compare(args) -> None:
    """Datagrams and CPU with the radio batched vs. one radio frame per datagram."""
    with tempfile.TemporaryDirectory() as tmp:
        for n in args.n:
            for flag in ("--radio-batch", "--no-radio-batch"):
                r = job(n, ["--duration", f"{args.ls_duration:g}", flag], args.base_port, tmp)
                s, cpu = r["sitl"], r["cpu_s"]
                k = max(1, s["ticks"])
                vt = r["t0_s"] + args.ls_duration
                print(f"N={n:4d} {flag:<17} SITL datagrams/tick {s['datagrams_out'] / k:7.1f} "
                      f"(with radio {s['radio_datagrams'] / k:7.1f}), radio frames/tick "
                      f"{s['radio_relayed'] / k:7.1f}; lockstep {vt / r['wall_s']:.2f}x real "
                      f"time; CPU s SITL {cpu['sitl']:.1f}, companions "
                      f"{'+'.join(f'{c:.1f}' for c in cpu['companions'])}, "
                      f"{1000 * cpu['per_vehicle_s']:.2f} ms per vehicle-second", flush=True)


if __name__ == "__main__":
    main()

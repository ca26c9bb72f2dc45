"""Wall time of `uavtraffic validate` per case (fast path and in the loop) and in total.

    python bench/validate.py [PARAMS] [--profile default] [--workers W] [--seeds K]

Runs the command as a user would (a subprocess, report in a temporary directory) and
prints each case's time from its summary.json, the in-the-loop flights separately.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

CV = str(Path(__file__).resolve().parent.parent / "traffic_algos" / "paramsets" / "cv_default.json")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("params", nargs="?", default=CV)
    p.add_argument("--profile", default="default")
    p.add_argument("--workers", default=None)
    p.add_argument("--seeds", default=None)
    args = p.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [sys.executable, "-m", "uavtraffic", "validate", args.params, "--profile", args.profile,
               "--report", f"{tmp}/report", "--json"]
        cmd += ["--workers", args.workers] if args.workers else []
        cmd += ["--seeds", args.seeds] if args.seeds else []
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, capture_output=True, text=True)
        total = time.perf_counter() - t0
        if proc.returncode not in (0, 1):
            sys.exit(f"validate failed ({proc.returncode}): {proc.stderr.strip()}")
        s = json.loads(Path(tmp, "report", "summary.json").read_text())
    print(f"uavtraffic validate {Path(args.params).name} --profile {args.profile}: {s['verdict']} "
          f"({len(s['seeds'])} seeds per case, {len(s['loop_seeds'])} in the loop, {s['evaluator']})")
    walls = s["case_wall_s"]
    for c in s["cases"]:
        key = c["key"]
        loop = walls.get(f"{key} (loop)")
        fast = walls[key] - (loop or 0.0)
        extra = f"   + in the loop {loop:6.1f} s ({len(c['loop']['flights'])} flights)" if loop is not None else ""
        print(f"  {key:<28} {c['verdict']:<12} fast path {fast:6.2f} s{extra}")
    print(f"  in the loop total {s['loop_wall_s']:.1f} s; validate's own wall {s['wall_s']:.1f} s; "
          f"command total (start-up, plots, report) {total:.1f} s")


if __name__ == "__main__":
    main()

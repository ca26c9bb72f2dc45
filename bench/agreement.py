"""Fast path vs lockstep MAVLink (`uavtraffic sim` vs `uavtraffic run`) over seeds.

    python bench/agreement.py [--n 20] [--seeds 0-7] [--algo cv] [--duration S] [--mfp 25] [--t-del 1]

Prints per-seed v_eff and collisions of both paths, the mean v_eff difference with its
standard error, and a Poisson comparison of the collision totals (see docs/PATHS.md).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile

from uavtraffic.commands.run import parse_agents

PY = [sys.executable, "-m", "uavtraffic"]


def seeds(text: str) -> list[int]:
    """'0-7' (or '0-3,9') → the seed list."""
    return parse_agents(text, 0)


def run_pair(args: argparse.Namespace, seed: int, base_port: int, tmp: str) -> tuple[dict, dict]:
    common = ["--n", str(args.n), "--algo", args.algo, "--scenario", args.scenario,
              "--mfp", f"{args.mfp:g}", "--seed", str(seed), "--dim", str(args.dim), "--json"]
    if args.duration:
        common += ["--duration", f"{args.duration:g}"]
    common += ["--t-del", f"{args.t_del:g}"]
    sim = json.loads(subprocess.run(PY + ["sim", *common], check=True, capture_output=True,
                                    text=True).stdout.strip().splitlines()[-1])
    out = subprocess.run(PY + ["run", *common, "--base-port", str(base_port),
                               "--log", os.path.join(tmp, f"s{seed}.mcap")],
                         check=True, capture_output=True, text=True).stdout
    return sim, json.loads(out.strip().splitlines()[-1])


def poisson_z(a: int, b: int) -> float:
    """z of the difference of two Poisson counts (0 if both are 0)."""
    return 0.0 if a + b == 0 else (a - b) / math.sqrt(a + b)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--n", type=int, default=20)
    p.add_argument("--seeds", type=seeds, default=seeds("0-7"))
    p.add_argument("--algo", default="cv")
    p.add_argument("--scenario", default="random")
    p.add_argument("--dim", type=int, default=2)
    p.add_argument("--mfp", type=float, default=25.0)
    p.add_argument("--duration", type=float, default=None)
    p.add_argument("--t-del", type=float, default=1.0)
    p.add_argument("--base-port", type=int, default=26580)
    args = p.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for s in args.seeds:
            sim, run = run_pair(args, s, args.base_port, tmp)
            rows.append((s, sim, run))
            print(f"seed {s:3d}: v_eff sim {sim['v_eff']:.3f} run {run['v_eff']:.3f} "
                  f"(diff {run['v_eff'] - sim['v_eff']:+.3f}); collisions sim {sim['collisions']} "
                  f"run {run['collisions']}; wall run {run['wall_s']:.1f} s", flush=True)
    d = [r["v_eff"] - s["v_eff"] for _, s, r in rows]
    m = sum(d) / len(d)
    sd = math.sqrt(sum((x - m) ** 2 for x in d) / max(1, len(d) - 1))
    ms = sum(s["v_eff"] for _, s, _ in rows) / len(rows)
    mr = sum(r["v_eff"] for _, _, r in rows) / len(rows)
    cs = sum(s["collisions"] for _, s, _ in rows)
    cr = sum(r["collisions"] for _, _, r in rows)
    print(f"mean v_eff: sim {ms:.3f}  run {mr:.3f}  diff {m:+.3f} ± {sd / math.sqrt(len(d)):.3f} "
          f"(s.e.; per-seed sd {sd:.3f}); relative {100 * (mr - ms) / ms:+.1f} %")
    print(f"collisions: sim {cs}  run {cr}  Poisson z = {poisson_z(cr, cs):+.2f}")


if __name__ == "__main__":
    main()

"""``uavtraffic front``: the v_eff–collisions trade-off of one algorithm in one scenario."""
from __future__ import annotations

import argparse
import csv
import json
import subprocess
import sys
import time
from pathlib import Path

from traffic_algos.sim.scenarios import SCENARIOS, Scenario
from uavtraffic.commands.algorithms import add_algo_arg
from uavtraffic.commands.argtypes import UsageError, int_at_least, positive_float, usage_errors
from uavtraffic.commands.evolve import add_parallel_args
from uavtraffic.commands.sim import add_r_target_arg, positive_int

# the 10 m lineages first; the 5 m ones are read when --r-target 5 asks for them
DEFAULT_DIRS = ("evolutions-paper", "evolutions-tableii", "evolutions", "evolutions-spe3")


def _cap_dir(out: Path, cap: float) -> Path:
    return out / f"cap-{cap:g}"


def _evolve_cap(args: argparse.Namespace, out: Path, cap: float, mfp: float, start: str | None) -> int:
    """One constrained evolution (resumed if its folder holds a checkpoint)."""
    d = _cap_dir(out, cap)
    cmd = [sys.executable, "-m", "uavtraffic", "evolve", "--generations", str(args.generations)]
    if (d / "checkpoint.pkl").exists():
        cmd += ["--resume", str(d)]
    else:
        cmd += ["--algo", args.algo, "--scenario", args.scenario, "--dim", str(args.dim),
                "--mfp", f"{mfp!r}", "--n", str(args.n), "--popsize", str(args.popsize),
                "--seeds-per-eval", str(args.seeds_per_eval), "--final-seeds", str(args.final_seeds),
                "--objective", "v_eff", "--max-collisions", f"{cap!r}",
                "--r-target", f"{args.r_target!r}", "--seed", "1", "--out", str(d)]
        if start:
            cmd += ["--start", start]
        if args.duration:
            cmd += ["--duration", f"{args.duration!r}"]
    cmd += (["--cluster", args.cluster] if args.cluster else
            ["--workers", str(args.workers)] if args.workers else [])
    if args.json:
        cmd.append("--json")
    return subprocess.run(cmd, stdout=subprocess.DEVNULL if args.json else None).returncode


def cmd_front(args: argparse.Namespace) -> int:
    from traffic_algos.experiments import front as fr
    from traffic_algos.algorithms.params import PARAMSETS_DIR, param_class, set_name
    from traffic_algos.experiments.study import STUDY_SCENARIOS

    if args.algo is None:
        raise UsageError("--algo is required")
    with usage_errors():                          # the settings the user typed
        caps = fr.parse_caps(args.caps) if args.caps is not None else None
        algo = param_class(args.algo).algo
        mfp = args.mfp or (STUDY_SCENARIOS[args.scenario] if args.dim == 2 else 25.0)
        Scenario(args.scenario, dim=args.dim, n=args.n, mfp_m=mfp, r_target_m=args.r_target)
    name = set_name(algo, args.scenario, args.dim)
    shipped = PARAMSETS_DIR / name
    marks = fr.marks_for(algo, args.scenario, args.dim, args.r_target)
    from logs.paths import output_dir

    out = Path(output_dir(Path(args.out) if args.out else
                          Path("runs") / f"front-{name}-{time.strftime('%Y%m%d-%H%M%S')}", "--out"))
    if caps is not None:
        start = args.start or (name if (shipped / "params.json").is_file() else None)
        for cap in caps:
            rc = _evolve_cap(args, out, cap, mfp, start)
            if rc != 0:
                sys.stderr.write(f"uavtraffic front: the evolution for cap {cap:g} stopped (exit "
                                 f"{rc}); what finished is in {out}, run the same command to "
                                 "continue\n")
                return rc
        points = [p for cap in caps if (p := fr.chosen_point(_cap_dir(out, cap), f"cap {cap:g}"))]
        used = [str(_cap_dir(out, c)) for c in caps]
        front = points                       # one point per cap, in cap order
    else:
        roots = [Path(d) for d in (args.dir or DEFAULT_DIRS)]
        points, used = fr.evolution_points(roots, algo, args.scenario, args.dim, args.r_target)
        if not points:
            other = fr.r_targets_available(roots, algo, args.scenario, args.dim)
            hint = (f" (there are some at r_target {', '.join(f'{r:g}' for r in other)} m: give "
                    "--r-target)" if other else "")
            raise UsageError(f"no evolution of {algo} {args.scenario.upper()} {args.dim}D at "
                             f"r_target {args.r_target:g} m with a candidates.csv or "
                             f"generations.csv under {', '.join(map(str, roots))}{hint}; give "
                             "--dir or --caps C1,C2,...")
        front = fr.pareto(points)
    title = (f"{algo.upper()} {args.scenario.upper()} {args.dim}D, r_target {args.r_target:g} m: "
             + ("one constrained evolution per cap" if caps is not None else
                f"{len(points)} points from {len(used)} evolution(s)"))
    fr.plot_front(out / "front.png", points, front, marks, title)
    _write(out, front, points, marks, used)
    if args.json:
        print(json.dumps({"out": str(out), "front": front, "marks": marks, "sources": used}))
        return 0
    print(f"uavtraffic front: {title}")
    print(f"  {'collisions':>10} {'v_eff m/s':>9} {'F':>6}  source")
    for p in front:
        f = "" if p.get("fitness") is None else f"{p['fitness']:.3f}"
        print(f"  {p['collisions']:10.2f} {p['v_eff']:9.3f} {f:>6}  {p['source']} ({p['kind']}, "
              f"{p.get('seeds', '?')} seed(s))")
    for k, p in marks.items():
        if p is not None:
            print(f"  {k}: {p['collisions']:.2f} collisions, v_eff {p['v_eff']:.3f} m/s")
        else:
            print(f"  {k}: none")
    print(f"  table and plot: {out}/front.csv, {out}/front.png")
    return 0


def _write(out: Path, front, points, marks, used) -> None:
    keys = ["collisions", "v_eff", "fitness", "source", "kind", "generation", "seeds", "cap"]
    with open(out / "front.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=["role"] + keys, extrasaction="ignore", restval="")
        w.writeheader()
        for p in front:
            w.writerow({"role": "front", **p})
        for k, p in marks.items():
            if p is not None:
                w.writerow({"role": k, **p})
    (out / "front.json").write_text(json.dumps({"front": front, "marks": marks, "sources": used,
                                                "points": len(points)}, indent=1) + "\n")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("front", help="the v_eff–collisions trade-off (table and plot)",
                       description="The v_eff–collisions trade-off of one algorithm in one "
                       "scenario: from every candidate the evolutions flew, or one constrained "
                       "evolution per collision cap; the paper's Table II point (t_del 1 s), "
                       "the F-optimal set and the tableii set marked.")
    add_algo_arg(p, default=None)
    p.add_argument("--scenario", choices=SCENARIOS, required=True)
    p.add_argument("--dim", type=int, choices=(2, 3), default=2, help="default 2")
    p.add_argument("--caps", default=None, metavar="C1,C2,...",
                   help="collision caps (sorted): one constrained evolution per cap, in "
                        "OUT/cap-C/ (resumed if there)")
    p.add_argument("--dir", action="append", default=None, metavar="DIR",
                   help="folders of evolutions to read (repeatable; default evolutions-paper/, "
                        "evolutions-tableii/, evolutions/ and evolutions-spe3/ of the current "
                        "directory, a checkout; only those at --r-target count)")
    add_r_target_arg(p)
    p.add_argument("--out", metavar="DIR", default=None,
                   help="front.csv, front.json, front.png (default runs/front-<set>-<time>/)")
    g = p.add_argument_group("with --caps: the evolutions' budget")
    g.add_argument("--mfp", type=positive_float, default=None,
                   help="default: the paper's density for the scenario")
    g.add_argument("--n", type=positive_int, default=100)
    g.add_argument("--popsize", type=int_at_least(2), default=16)
    g.add_argument("--generations", type=int_at_least(1), default=30)
    g.add_argument("--seeds-per-eval", type=int_at_least(3), default=3)
    g.add_argument("--final-seeds", type=int_at_least(3), default=10)
    g.add_argument("--duration", type=positive_float, default=None)
    g.add_argument("--start", metavar="SET", default=None,
                   help="start point (default: the shipped F-optimal set)")
    add_parallel_args(p)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=cmd_front)

"""``uavtraffic scan`` and ``uavtraffic delay-study``."""
from __future__ import annotations

import argparse
import csv
import json
import math
import sys
import time
from pathlib import Path

from logs.paths import output_dir
from traffic_algos.sim.scenarios import SCENARIOS, Scenario
from uavtraffic.commands.argtypes import (UsageError, int_at_least, nonneg_float, positive_float,
                                          usage_errors)
from uavtraffic.commands.evolve import add_parallel_args
from uavtraffic.commands.sim import add_r_target_arg, positive_int


def _bar(label: str, quiet: bool):
    """A progress bar over runs on a terminal (silent in a pipe or with --json)."""
    tty = sys.stderr.isatty() and not quiet
    t0 = time.perf_counter()

    def show(k: int, total: int) -> None:
        if not tty:
            return
        fill = int(30 * k / total)
        el = time.perf_counter() - t0
        eta = el / k * (total - k) if k else 0.0
        sys.stderr.write(f"\r  {label} [{'#' * fill}{'.' * (30 - fill)}] {k}/{total} runs, "
                         f"ETA {eta:4.0f} s")
        if k == total:
            sys.stderr.write("\n")
        sys.stderr.flush()

    return show


def _out_dir(arg: str | None, stem: str) -> Path:
    out = Path(arg) if arg else Path("runs") / f"{stem}-{time.strftime('%Y%m%d-%H%M%S')}"
    return Path(output_dir(out, "--out"))      # the one output-path rule (logs.paths)


def _flat(row: dict) -> dict:
    """Nested figures as ``key_sub`` columns (``paper_v_eff_1``); None stays empty."""
    out: dict = {}
    for k, v in row.items():
        if isinstance(v, dict):
            out.update({f"{k}_{kk}": vv for kk, vv in v.items()})
        elif v is not None:
            out[k] = v
    return out


def _write_csv(path: Path, rows: list[dict]) -> None:
    flat = [_flat(r) for r in rows]
    names = list(dict.fromkeys(k for r in flat for k in r))    # every column, first-seen order
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=names, restval="")
        w.writeheader()
        w.writerows(flat)


def cmd_scan(args: argparse.Namespace) -> int:
    from traffic_algos.experiments.evaluate import make_evaluator
    from traffic_algos.experiments.figures import plot_scan
    from traffic_algos.algorithms.params import resolve_params
    from traffic_algos.experiments.study import density_scan, parse_mfp_range

    with usage_errors():                          # the settings the user typed
        mfps = parse_mfp_range(args.mfp)
        specs = [s for s in args.params.split(",") if s]
        if not specs:
            raise UsageError("--params names no parameter set")
        sets = [(Path(s).stem if s.endswith(".json") else Path(s).name, resolve_params(s))
                for s in specs]
        for m in mfps:                            # bad --r-target: refused before any output
            Scenario(args.scenario, dim=args.dim, n=args.n, mfp_m=m, r_target_m=args.r_target)
        out = _out_dir(args.out, f"scan-{args.scenario}")
        evaluator = make_evaluator(args.workers, args.cluster)
    try:
        rows = density_scan(evaluator, sets, args.scenario, args.dim, mfps, args.seeds, n=args.n,
                            t_del_s=args.t_del, duration_s=args.duration,
                            progress=_bar("scan", args.json), r_target_m=args.r_target)
    finally:
        evaluator.close()
    _write_csv(out / "scan.csv", rows)
    (out / "scan.json").write_text(json.dumps(rows, indent=1, default=float) + "\n")
    plot_scan(out / "scan.png", rows, f"{args.scenario.upper()} {args.dim}D, N={args.n}, "
              f"t_del={args.t_del:g} s, r_target={args.r_target:g} m, {args.seeds} seeds per "
              "point (mean ± s.e.m.)")
    if args.json:
        print(json.dumps({"out": str(out), "rows": rows}, default=float))
        return 0
    print(f"uavtraffic scan: {args.scenario.upper()} {args.dim}D, N={args.n}, "
          f"r_target={args.r_target:g} m, {args.seeds} seeds per point")
    w = max([22] + [len(r["set"]) for r in rows])       # long names keep the columns aligned
    print(f"  {'set':<{w}} {'MFP m':>6} {'v_eff m/s':>14} {'ψ':>18} {'Φ 1/s':>8} {'coll.':>6} "
          f"{'jammed':>7}")
    for r in rows:
        print(f"  {r['set']:<{w}} {r['mfp_m']:6g} {r['v_eff']:7.3f} ±{r['v_eff_sem']:5.3f} "
              f"{r['collision_risk']:9.2e} ±{r['collision_risk_sem']:7.1e} {r['flux']:8.4f} "
              f"{r['collisions']:6.1f} {100 * r['jammed_share']:6.1f}%")
    print(f"  table and plot: {out}/scan.csv, {out}/scan.png")
    return 0


def tableii_sets(algos: list[str]) -> dict:
    """The delay study's rows flown with the ``<algo>-2d-<scenario>-tableii`` sets (evolved
    for v_eff under the paper's collisions); ValueError naming every one that is missing."""
    from traffic_algos.algorithms.params import PARAMSETS_DIR, SET_FILE, param_class, resolve_params
    from traffic_algos.experiments.study import PAPER_TABLE_II, STUDY_SCENARIOS

    tags = [param_class(a).algo for a in algos]
    bare = [t for t in tags if not any(a == t for a, _ in PAPER_TABLE_II)]
    if bare:
        raise ValueError(f"--sets tableii: the paper's Table II has no row for {', '.join(bare)} "
                         f"(only {', '.join(dict.fromkeys(a for a, _ in PAPER_TABLE_II))})")
    rows = {(t, sc): f"{t}-2d-{sc}-tableii" for t in tags for sc in STUDY_SCENARIOS}
    missing = [n for n in rows.values() if not (PARAMSETS_DIR / n / SET_FILE).is_file()]
    if missing:
        raise ValueError(f"--sets tableii: no shipped set {', '.join(missing)} (evolve them with "
                         "scripts/evolve_shipped.py --tableii, or name --algos that have them)")
    return {k: (name, resolve_params(name)) for k, name in rows.items()}


def study_sets(algos: list[str]) -> dict:
    """The (algo, scenario) rows of the delay study with the set each one flies: the paper's
    Table II rows for CV and FIFO, every 2D scenario for any other algorithm; the shipped
    evolved set where there is one, else the algorithm's hand-tuned default."""
    from traffic_algos.algorithms.params import (PARAMSETS_DIR, SET_FILE, param_class,
                                                 scenario_default, set_name)
    from traffic_algos.experiments.study import PAPER_TABLE_II, STUDY_SCENARIOS

    out = {}
    paper_algos = [a for a, _ in PAPER_TABLE_II]
    order = sorted(algos, key=lambda a: paper_algos.index(a) if a in paper_algos else len(paper_algos))
    for algo in order:
        for scenario in STUDY_SCENARIOS:
            tag = param_class(algo).algo
            name = set_name(tag, scenario, 2)
            shipped = (PARAMSETS_DIR / name / SET_FILE).is_file()
            out[(tag, scenario)] = (name if shipped else f"{tag}_default",
                                    scenario_default(algo, scenario, 2))
    return out


def _fmt(x: float, nd: int = 2) -> str:
    return "  n/a" if not math.isfinite(x) else f"{x:.{nd}f}"


def _paren(x: float | None, width: int = 4) -> str:
    return f"({'—':>{width}})" if x is None else f"({x:{width}.2f})"


def fitness_table(rows: list[dict], seconds: float) -> str:
    """F at t_del 1 s beside the paper's, as estimated by ``paper_fitness``."""
    w = max([15] + [len(r["set"]) for r in rows])
    how = (f"one collision keeping its pair within r_coll for {seconds:.1f} s, as ours did"
           if math.isfinite(seconds) else "none of ours collided, so there is no duration to scale by")
    lines = [f"  F at t_del 1 s, of the means (the paper's ⟨ψ⟩ from its collisions per run, {how}):",
             f"  {'situation':<16} {'set':<{w}} {'F ours':>8} {'F paper':>8}  F at least the paper's"]
    for r in rows:
        if r["paper"] is None:
            continue
        verdict = {True: "yes", False: "NO", None: "n/a"}[r["meets_paper_f"]]
        lines.append(f"  {r['algo'].upper() + ' 2D ' + r['scenario']:<16} {r['set']:<{w}} "
                     f"{_fmt(r['f_of_means_1'], 3):>8} {_fmt(r['paper_f_1'], 3):>8}  {verdict}")
    return "\n".join(lines)


def delay_table(rows: list[dict], avg: dict, by_algo: dict[str, dict]) -> str:
    """The delay study as text, each figure with the paper's in parentheses (— where the
    paper has no such row)."""
    from traffic_algos.experiments.study import PAPER_AVERAGES

    w = max([15] + [len(r["set"]) for r in rows])
    head = (f"  {'situation':<16} {'MFP':>4} {'set':<{w}} {'v_eff 0 s':>12} {'v_eff 1 s':>12} "
            f"{'ratio':>12} {'coll. 0 s':>13} {'coll. 1 s':>13} {'ratio':>12}  meets paper at 1 s")
    lines = [head]
    for r in rows:
        p = r["paper"] or dict.fromkeys(("v_eff_0", "v_eff_1", "v_eff_ratio", "coll_0",
                                         "coll_1", "coll_ratio"))
        meets = {True: "yes", False: "NO", None: "(no paper row)"}[r["meets_paper_at_1s"]]
        lines.append(
            f"  {r['algo'].upper() + ' 2D ' + r['scenario']:<16} {r['mfp_m']:4g} {r['set']:<{w}} "
            f"{_fmt(r['v_eff_0'])} {_paren(p['v_eff_0'])} {_fmt(r['v_eff_1'])} {_paren(p['v_eff_1'])} "
            f"{_fmt(r['v_eff_ratio'])} {_paren(p['v_eff_ratio'])} {_fmt(r['coll_0'], 2):>6} "
            f"{_paren(p['coll_0'], 5)} {_fmt(r['coll_1'], 2):>6} {_paren(p['coll_1'], 5)} "
            f"{_fmt(r['coll_ratio'])} {_paren(p['coll_ratio'])}  {meets}")
    pa = PAPER_AVERAGES
    lines.append(f"  average of the paper's rows: v_eff ratio {_fmt(avg['v_eff_ratio'])} "
                 f"({pa['v_eff_ratio']:.2f}), collision ratio {_fmt(avg['collision_ratio'])} "
                 f"({pa['collision_ratio']:.2f}), decrease of collisions 1 s → 0 s "
                 f"{_fmt(100 * avg['decrease'], 0)} % ({100 * pa['decrease']:.0f} %); paper's "
                 f"figures in parentheses")
    for algo, a in by_algo.items():
        lines.append(f"  average of {algo.upper()}: v_eff ratio {_fmt(a['v_eff_ratio'])}, "
                     f"collision ratio {_fmt(a['collision_ratio'])}, decrease of collisions "
                     f"1 s → 0 s {_fmt(100 * a['decrease'], 0)} % (not in the paper)")
    return "\n".join(lines)


def cmd_delay_study(args: argparse.Namespace) -> int:
    from traffic_algos.experiments.evaluate import make_evaluator
    from traffic_algos.experiments.study import averages, delay_study, paper_fitness

    from traffic_algos.algorithms.params import param_class

    algos = [a for a in (args.algos or ("cv,fifo" if args.sets == "tableii" else "cv,fifo,mvp")).split(",") if a]
    if not algos:
        raise UsageError("--algos names no algorithm")
    from traffic_algos.experiments.study import STUDY_SCENARIOS

    with usage_errors():                          # the settings the user typed
        for a in algos:
            param_class(a)                        # unknown or broken plugin: refused up front
        sets = tableii_sets(algos) if args.sets == "tableii" else study_sets(algos)
        for sc, mfp in STUDY_SCENARIOS.items():   # bad --r-target: refused before the study
            Scenario(sc, dim=2, n=args.n, mfp_m=mfp, r_target_m=args.r_target)
        out = _out_dir(args.out, "delay-study") if args.out else None   # refused before the study
        evaluator = make_evaluator(args.workers, args.cluster)
    try:
        rows = delay_study(evaluator, sets, args.seeds, n=args.n, duration_s=args.duration,
                           progress=_bar("delay study", args.json), r_target_m=args.r_target,
                           first_seed=args.first_seed)
    finally:
        evaluator.close()
    seconds = paper_fitness(rows)
    avg = averages([r for r in rows if r["paper"] is not None])
    avg["collision_seconds"] = seconds
    others = dict.fromkeys(r["algo"] for r in rows if r["paper"] is None)
    by_algo = {a: averages([r for r in rows if r["algo"] == a]) for a in others}
    text = delay_table(rows, avg, by_algo)
    if any(r["paper"] is not None for r in rows):
        text += "\n" + fitness_table(rows, seconds)
    if out is not None:
        _write_csv(out / "delay_study.csv", rows)
        (out / "delay_study.json").write_text(json.dumps({"rows": rows, "averages": avg,
                                                          "averages_by_algo": by_algo},
                                                         indent=1, default=float) + "\n")
        (out / "delay_study.txt").write_text(text + "\n")
    if args.json:
        print(json.dumps({"rows": rows, "averages": avg, "averages_by_algo": by_algo},
                         default=float))
        return 0
    print(f"uavtraffic delay-study: N={args.n}, 2D, r_target={args.r_target:g} m, seeds "
          f"{args.first_seed}–{args.first_seed + args.seeds - 1}, {args.sets} sets, mean per run (paper's Table II in parentheses)")
    print(text)
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("scan", help="density scan: v_eff, ψ and Φ against MFP (the paper's Fig. 5)",
                       description="Fly parameter sets over a range of densities on the fast path.")
    p.add_argument("--params", required=True, metavar="P[,P...]",
                   help="parameter sets: JSON files, evolve output dirs, shipped names or "
                        "algorithms for their defaults (cv, mvp, package.module:name)")
    p.add_argument("--scenario", choices=SCENARIOS, required=True)
    p.add_argument("--dim", type=int, choices=(2, 3), default=2, help="default 2")
    p.add_argument("--mfp", required=True, metavar="START:STOP:STEP",
                   help="MFP values in m, inclusive range or comma list (e.g. 10:120:10)")
    p.add_argument("--seeds", type=int_at_least(1), default=5, help="seeds per point (default 5)")
    p.add_argument("--n", type=positive_int, default=100, help="agents (default 100)")
    p.add_argument("--t-del", type=nonneg_float, default=1.0, help="radio delay in s (default 1)")
    p.add_argument("--duration", type=positive_float, default=None,
                   help="simulated s per run (default: each run's full length, 10·L/v0)")
    p.add_argument("--out", metavar="DIR", default=None,
                   help="scan.csv, scan.json, scan.png (default runs/scan-<scenario>-<time>/)")
    add_r_target_arg(p)
    add_parallel_args(p)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=cmd_scan)

    p = sub.add_parser("delay-study", help="the paper's Table II for the shipped 2D sets",
                       description="v_eff and collisions at t_del = 0 s and 1 s for every 2D "
                       "scenario and algorithm, beside the paper's figures.")
    p.add_argument("--algos", default=None, metavar="A[,A...]",
                   help="algorithms: built-in names or plugins (default cv,fifo,mvp; with "
                   "--sets tableii cv,fifo: the paper has figures for cv and fifo)")
    p.add_argument("--seeds", type=int_at_least(1), default=10, help="seeds per row and delay (default 10)")
    p.add_argument("--first-seed", type=int_at_least(1), default=1, metavar="S",
                   help="fly seeds S … S+K-1 (default 1): another fresh sample of runs")
    p.add_argument("--n", type=positive_int, default=100, help="agents (default 100)")
    p.add_argument("--duration", type=positive_float, default=None,
                   help="simulated s per run (default: the full length, 10·L/v0)")
    p.add_argument("--out", metavar="DIR", default=None, help="also write csv/json/txt here")
    p.add_argument("--sets", choices=("evolved", "tableii"), default="evolved",
                   help="evolved: the F-optimal sets (the paper's method, default); tableii: "
                        "the <algo>-2d-<scenario>-tableii sets, evolved for v_eff under the "
                        "paper's collisions")
    add_r_target_arg(p)
    add_parallel_args(p)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=cmd_delay_study)

"""``uavtraffic validate PARAMS``: pre-flight validation of a parameter set against a flight
profile — the profile's cases on the fast path over K seeds (local processes or Dask), the
nominal and companion-lost cases once more in the loop, a statistical verdict per case and
a report directory.  ``validate --logs FILE…`` judges flights already flown instead.
Exit 0: every case PASS; 1: any FAIL or INCONCLUSIVE; 2: bad input.

It lives here, not in traffic_algos, because the in-the-loop flights need the MAVLink side.
"""
from __future__ import annotations

import argparse
import json
import math
import shutil
import sys
import time
from pathlib import Path

from logs.paths import output_dir, output_file
from traffic_algos.algorithms.params import resolve_params
from uavtraffic.commands.argtypes import UsageError, int_at_least, positive_float, usage_errors
from uavtraffic.commands.evolve import add_parallel_args


def _bar(total_cases: int, quiet: bool):
    """A one-line progress bar over cases on a terminal (silent in a pipe)."""
    tty = sys.stderr.isatty() and not quiet
    state = {"case": 0, "key": None}

    def show(key: str, done: int, total: int) -> None:
        if key != state["key"]:
            state["key"] = key
            state["case"] += 1
        if not tty:
            return
        frac = (state["case"] - 1 + (done / total if total else 1.0)) / total_cases
        fill = int(30 * frac)
        sys.stderr.write(f"\r  [{'#' * fill}{'.' * (30 - fill)}] case {min(state['case'], total_cases)}"
                         f"/{total_cases} {key:<34.34} {done}/{total}   ")
        sys.stderr.flush()

    def end() -> None:
        if tty:
            sys.stderr.write("\n")

    return show, end


@usage_errors()
def _inputs(args: argparse.Namespace):
    """Profile, parameter set and its source text (UsageError on bad input)."""
    from traffic_algos.validation.profile import load_profile

    profile = _with_r_target(load_profile(args.profile), args.r_target)
    if args.seeds is not None:
        from dataclasses import replace

        profile = replace(profile, seeds=args.seeds, loop_seeds=min(profile.loop_seeds, args.seeds))
    params = resolve_params(args.params, None if profile.algo == "any" else profile.algo)
    from traffic_algos.validation.validate import check_profile

    check_profile(profile, params)            # before anything flies: one line, exit 2
    return profile, params


def _with_r_target(profile, r_target_m: float | None):
    """The profile with ``--r-target`` in place of its ``fleet.r_target_m``, if given."""
    from dataclasses import replace

    return profile if r_target_m is None else replace(profile, r_target_m=r_target_m)


@usage_errors()
def _target(path: str | None, profile) -> Path:
    """The report directory, checked before anything flies (the one output-path rule)."""
    target = Path(path or f"validation/{time.strftime('%Y%m%d-%H%M%S')}-{profile.name}")
    if target.exists() and not target.is_dir():
        raise ValueError(f"--report {str(target)!r} exists and is not a directory")
    output_dir(target.parent, "--report")
    return target


def _write(tmp: Path, target: Path, summ: dict, results, profile, times: dict) -> bytes:
    """summary.json, plots, report.md and junit.xml into ``tmp``, then ``tmp`` into place."""
    from traffic_algos.validation import report as vr

    (tmp / "summary.json").write_text(json.dumps(_finite(summ), indent=2, allow_nan=False) + "\n")
    vr.write_plots(results, tmp / "plots", {"min_separation_m": profile.min_separation_m,
                                            "min_v_eff_m_s": profile.min_v_eff_m_s})
    (tmp / "report.md").write_text(vr.report_md(summ, results))
    junit = vr.junit_xml(results, f"validate.{profile.name}", times, profile.confidence)
    (tmp / "junit.xml").write_bytes(junit)
    vr.commit_report_dir(tmp, target)
    return junit


def validate_set(profile, params, source: str, target: Path, workers=None, cluster=None,
                 quiet: bool = False) -> tuple[dict, list, bytes]:
    """Validate one parameter set against a checked profile: every case on the fast path,
    the loop cases, the report directory ``target`` (replaced whole).  Returns the
    summary, the judged cases and the JUnit XML."""
    from traffic_algos.validation.loop import run_loop_cases
    from traffic_algos.validation import validate as va
    from traffic_algos.validation import report as vr
    from traffic_algos.experiments.evaluate import make_evaluator
    from traffic_algos.experiments.provenance import provenance_base

    flown = va.effective_params(profile, params)
    seeds = va.seeds_of(profile)
    specs = va.case_specs(profile)
    n_loop = sum(s.case in ("nominal", "companion_lost") for s in specs)
    with usage_errors():
        evaluator = make_evaluator(workers, cluster)   # unreachable cluster: ValueError
    tmp = vr.new_report_dir(target)
    bar, end_bar = _bar(len(specs) + n_loop, quiet)
    t0 = time.perf_counter()
    times: dict[str, float] = {}
    try:
        (tmp / "evidence").mkdir()
        params_file = tmp / "params.json"
        flown.save(params_file)
        results = []
        for spec in specs:
            t = time.perf_counter()
            results += va.run_fast_cases(profile, params, evaluator, seeds, progress=bar, specs=[spec])
            times[spec.key] = time.perf_counter() - t
        loop_t = time.perf_counter()
        for r in results:
            if r.spec.case in ("nominal", "companion_lost"):
                t = time.perf_counter()
                run_loop_cases(profile, flown, params_file, [r], seeds, tmp / "evidence", progress=bar)
                times[r.spec.key] += time.perf_counter() - t
                times[f"{r.spec.key} (loop)"] = time.perf_counter() - t
        end_bar()
        loop_s = time.perf_counter() - loop_t
        meta = {"params_source": source, "seeds": seeds, "loop_seeds": seeds[:profile.loop_seeds],
                "evaluator": (f"Dask {cluster}" if cluster else f"{evaluator.workers} local workers"),
                "wall_s": time.perf_counter() - t0, "loop_wall_s": loop_s,
                "case_wall_s": {k: round(v, 3) for k, v in times.items()},
                "provenance": provenance_base(), "notes": va.attainable(profile)}
        summ = vr.summary(results, profile.to_toml_dict(), flown.to_dict(), meta)
        junit = _write(tmp, target, summ, results, profile, times)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    finally:
        evaluator.close()
    return summ, results, junit


def cmd_validate(args: argparse.Namespace) -> int:
    from traffic_algos.validation import report as vr

    if args.logs:
        return _cmd_logs(args)
    if args.params is None:
        raise UsageError("give a parameter set (PARAMS) to fly, or --logs FILE… of flights already flown")
    profile, params = _inputs(args)
    target = _target(args.report, profile)
    if args.junit:                        # the one output-path rule (logs.paths)
        output_file(args.junit, "--junit")
    summ, results, junit = validate_set(profile, params, str(args.params), target, args.workers,
                                        args.cluster, args.json)
    if args.junit:
        vr.write_text_atomic(Path(args.junit), junit)
    _print(summ, results, target, args.json)
    return 0 if summ["verdict"] == "PASS" else 1


@usage_errors()
def _logs_inputs(args: argparse.Namespace):
    """Profile, report directory and every log read and matched (UsageError on bad input)."""
    from traffic_algos.validation import from_logs as vl
    from traffic_algos.validation.profile import load_profile

    if args.params is not None:
        raise ValueError("--logs judges the parameter set the logs flew; give no PARAMS with it")
    for opt in ("seeds", "cluster"):
        if getattr(args, opt, None) is not None:
            raise ValueError(f"--{opt} has no meaning with --logs (nothing is flown)")
    profile = _with_r_target(load_profile(args.profile), args.r_target)
    target = _target(args.report, profile)
    if args.junit:
        output_file(args.junit, "--junit")
    matched, params, assumed = vl.load_logs(profile, args.logs)
    return profile, target, matched, params, assumed


def _cmd_logs(args: argparse.Namespace) -> int:
    """Judge flights already flown: every log read and matched to a case first (bad input:
    one line, exit 2, nothing written), then the report."""
    from traffic_algos.validation import report as vr
    from traffic_algos.validation import from_logs as vl
    from traffic_algos.experiments.provenance import provenance_base
    from traffic_algos.validation.validate import case_specs

    profile, target, matched, params, assumed = _logs_inputs(args)
    results = vl.judge_logs(profile, matched)
    t0 = time.perf_counter()
    stands: dict[str, list[str]] = {}
    for (spec, _), path in zip(matched, args.logs):
        stands.setdefault(spec.key, []).append(str(path))
    judged = {r.spec.key for r in results}
    missing = [s.key for s in case_specs(profile) if s.key not in judged]
    not_judged = (f"Cases not judged (no log stands for them): {', '.join(missing)}." if missing else "")
    if assumed:
        not_judged += (f" The logs do not record {', '.join(sorted(assumed))}: taken as the "
                       "profile's nominal values.")
    meta = {"params_source": "the logs", "logs": [str(p) for p in args.logs], "stands_for": stands,
            "not_judged": not_judged.strip(), "cases_not_judged": missing,
            "assumed_nominal": sorted(assumed), "seeds": [f.seed for _, f in matched],
            "loop_seeds": [], "wall_s": 0.0, "provenance": provenance_base(),
            "notes": []}
    summ = vr.summary(results, profile.to_toml_dict(), params, meta)
    tmp = vr.new_report_dir(target)
    try:
        summ["wall_s"] = time.perf_counter() - t0
        junit = _write(tmp, target, summ, results, profile, {})
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    if args.junit:
        vr.write_text_atomic(Path(args.junit), junit)
    _print(summ, results, target, args.json)
    return 0 if summ["verdict"] == "PASS" else 1


def _finite(x):
    """JSON-safe: non-finite floats become null (summary.json stays standard JSON)."""
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_finite(v) for v in x]
    return x


def _print(summ: dict, results, target: Path, as_json: bool) -> None:
    if as_json:
        print(json.dumps({"verdict": summ["verdict"], "report": str(target),
                          "cases": {r.spec.key: {"verdict": r.verdict, "seeds_needed": r.seeds_needed,
                                                 "failures": r.failures} for r in results},
                          "params_sha256": summ["params_sha256"], "wall_s": round(summ["wall_s"], 1)},
                         allow_nan=False))
        return
    prof = summ["profile"]["profile"]["name"]
    print(f"uavtraffic validate: {summ['params_source']} against profile {prof}: {summ['verdict']}")
    for r in results:
        note = "; ".join(r.failures) or ", ".join(f"{c.name} {c.verdict}" for c in r.all_criteria if c.verdict != "PASS")
        if r.verdict == "INCONCLUSIVE":
            note += f" (needs ≈ {r.seeds_needed} seeds)" if r.seeds_needed else " (not decidable)"
        print(f"  {r.spec.label + (' [' + r.spec.scenario + ']' if r.spec.scenario else ''):<32} "
              f"{r.verdict:<12} {note}")
    print(f"  report: {target / 'report.md'} ({summ['wall_s']:.0f} s)")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("validate", help="pre-flight validation of a parameter set against a flight profile",
                       description="Judge a parameter set against a flight profile: nominal and "
                       "adverse cases on the fast path over K seeds, the nominal case once more in "
                       "the MAVLink loop, a confidence-bound verdict per case and a report; or, with "
                       "--logs, judge flights already flown. Exit 0: all PASS, 1: any FAIL or "
                       "INCONCLUSIVE, 2: bad input.")
    p.add_argument("params", metavar="PARAMS", nargs="?", default=None,
                   help="parameter set: a JSON file, an `evolve --out` directory, a shipped "
                        "name or an algorithm for its defaults (not with --logs)")
    p.add_argument("--logs", nargs="+", metavar="FILE", default=None,
                   help="judge flights already flown instead: MCAP logs of `run` (or `sim --log`); "
                        "each stands for the profile's case whose conditions it flew")
    p.add_argument("--profile", default="default", metavar="default|strict|FILE",
                   help="flight profile: a built-in name or a TOML file (default: default)")
    p.add_argument("--seeds", type=int_at_least(1), default=None,
                   help="fast-path flights per case (default: the profile's runs.seeds)")
    p.add_argument("--r-target", type=positive_float, default=None, metavar="M",
                   help="capture radius: a target counts as reached within M metres (default: "
                        "the profile's fleet.r_target_m; at most the arena side)")
    add_parallel_args(p)
    p.add_argument("--report", metavar="DIR", default=None,
                   help="report directory (default validation/<time>-<profile>); replaced whole")
    p.add_argument("--junit", metavar="FILE", default=None, help="also write JUnit XML here")
    p.add_argument("--json", action="store_true", help="print one JSON summary, no progress bar")
    p.set_defaults(func=cmd_validate)

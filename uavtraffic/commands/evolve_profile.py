"""``uavtraffic evolve --profile P.toml --algo A --out DIR``: from a flight profile to a
flight-ready set — the constrained search of :mod:`traffic_algos.experiments.evolve_profile` on the
fast path, then ``validate`` of the result against the same profile (the loop included),
its report written beside the set in ``DIR/validation``.

Exit 0: the set found PASSES the profile; 1: it does not (FAIL or INCONCLUSIVE: the best
there was, with the report saying why); 2: bad input, refused before anything flies.
It extends the ``evolve`` command (registered by traffic_algos) here because validation
needs the MAVLink loop.
"""
from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path

from logs.paths import output_dir
from traffic_algos.algorithms.params import SET_FILE
from traffic_algos.algorithms.params import default_params, resolve_params
from uavtraffic.commands.argtypes import usage_errors
from uavtraffic.commands.validate import validate_set

# evolve flags the profile decides (given with --profile they are refused)
PROFILE_DECIDES = ("scenario", "dim", "mfp", "n", "t_del", "duration", "objective", "max_collisions",
                   "combine", "resume", "final_seeds", "converge_limit")


@usage_errors()
def _checked(args: argparse.Namespace):
    """Profile, search and start set, every check before anything flies (ValueError)."""
    from traffic_algos.experiments.evolve_profile import ProfileSearch
    from traffic_algos.validation.profile import load_profile
    from traffic_algos.validation.validate import check_profile

    given = [f"--{k.replace('_', '-')}" for k in PROFILE_DECIDES if getattr(args, k, None) is not None]
    if given:
        raise ValueError(f"{', '.join(given)}: the profile decides these with --profile")
    if args.algo is None:
        raise ValueError("--algo is required with --profile")
    if args.out is None:
        raise ValueError("--out DIR is required")
    profile = load_profile(args.profile)
    if profile.algo not in ("any", args.algo):
        raise ValueError(f"profile {profile.name!r} is for fleet.algo = {profile.algo}, not --algo {args.algo}")
    start = resolve_params(args.start, args.algo) if args.start else default_params(args.algo)
    check_profile(profile, start)
    search = ProfileSearch(algo=args.algo, popsize=args.popsize or 6, generations=args.generations or 4,
                           seeds=args.seeds_per_eval or profile.seeds, seed=1 if args.seed is None else args.seed,
                           sigma0=args.sigma0 or 0.2)
    out = Path(args.out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise ValueError(f"--out {str(out)!r} exists and is not an empty directory")
    output_dir(out.parent, "--out")
    return profile, search, start, out


def cmd_evolve_profile(args: argparse.Namespace) -> int:
    from traffic_algos.experiments.evaluate import make_evaluator
    from traffic_algos.experiments.evolve import write_csv
    from traffic_algos.experiments.evolve_profile import evolve_for_profile
    from traffic_algos.experiments.provenance import provenance_base, write_json_atomic

    profile, search, start, out = _checked(args)
    quiet = args.json

    def say(text: str) -> None:
        if not quiet:
            sys.stderr.write(f"uavtraffic evolve: {text}\n")

    with usage_errors():
        evaluator = make_evaluator(args.workers, args.cluster)
    t0 = time.perf_counter()
    try:
        found = evolve_for_profile(
            profile, search, evaluator, start=start,
            on_generation=lambda r: say(f"generation {r['generation']}/{search.generations}: best v_eff "
                                        f"{r['best_v_eff']:.3f} m/s, {'feasible' if r['best_feasible'] else 'infeasible'}"
                                        f", {r['feasible_candidates']} of {search.popsize} feasible ({r['wall_s']:.0f} s)"))
    finally:
        evaluator.close()
    search_s = time.perf_counter() - t0
    tmp = Path(tempfile.mkdtemp(dir=out.parent, prefix=f".{out.name}.tmp-"))
    try:
        found["params"].save(tmp / SET_FILE)
        write_csv(tmp / "generations.csv", found["rows"])
        write_csv(tmp / "candidates.csv", found["candidates"])
        say(f"chosen: {found['chosen']} ({'feasible' if found['feasible'] else 'infeasible'} on the fast path); "
            "validating it against the profile")
        t1 = time.perf_counter()
        summ, results, _ = validate_set(profile, found["params"], str(out / SET_FILE), tmp / "validation",
                                        args.workers, args.cluster, quiet)
        validate_s = time.perf_counter() - t1
        prov = provenance_base()
        prov.update({"kind": "profile evolution", "profile": profile.to_toml_dict(), "algo": search.algo,
                     "search": {"popsize": search.popsize, "generations": search.generations,
                                "seeds_per_case": search.seeds, "seed": search.seed, "sigma0": search.sigma0,
                                "start": args.start or "the hand-tuned default"},
                     "objective": "maximise the nominal case's mean v_eff",
                     "feasibility": "every case's one-sided bounds at the profile's confidence meet "
                                    "its thresholds (what validate calls PASS)",
                     "bounds": found["bounds"], "rule": found["rule"], "chosen": found["chosen"],
                     "final_selection": found["final"], "final_seeds": found["final_seeds"],
                     "feasible_on_the_fast_path": found["feasible"], "validation": summ["verdict"],
                     "wall_s": {"search": round(search_s, 1), "validate": round(validate_s, 1),
                                "total": round(time.perf_counter() - t0, 1)}})
        write_json_atomic(tmp / "provenance.json", prov)
        if out.exists():
            out.rmdir()                               # checked empty above
        tmp.rename(out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    total = time.perf_counter() - t0
    if quiet:
        print(json.dumps({"verdict": summ["verdict"], "out": str(out), "feasible": found["feasible"],
                          "v_eff": found["score"]["v_eff"], "chosen": found["chosen"],
                          "wall_s": {"search": round(search_s, 1), "validate": round(validate_s, 1),
                                     "total": round(total, 1)}}))
    else:
        print(f"uavtraffic evolve --profile {profile.name}: {search.algo} set in {out / SET_FILE} "
              f"(nominal v_eff {found['score']['v_eff']:.3f} m/s on the fast path, "
              f"{'feasible' if found['feasible'] else 'not feasible'}); validation {summ['verdict']}: "
              f"{out / 'validation' / 'report.md'} ({total:.0f} s: search {search_s:.0f} s, validate {validate_s:.0f} s)")
    return 0 if summ["verdict"] == "PASS" else 1


def extend_evolve(sub: argparse._SubParsersAction) -> None:
    """Add ``--profile`` to the ``evolve`` command (dispatching to the profile evolution)."""
    p = sub.choices.get("evolve")
    if p is None:
        return
    p.add_argument("--profile", metavar="default|strict|FILE", default=None,
                   help="evolve for a flight profile: the set with the most nominal v_eff whose "
                        "every case meets the profile's acceptance on its bounds (fast path), then "
                        "validated against it; report in OUT/validation (flags the profile decides "
                        "are refused; defaults --popsize 6 --generations 4, --seeds-per-eval: the "
                        "profile's runs.seeds)")
    plain = p.get_default("func")

    def dispatch(args: argparse.Namespace) -> int:
        return cmd_evolve_profile(args) if args.profile is not None else plain(args)
    p.set_defaults(func=dispatch)


def register(sub: argparse._SubParsersAction) -> None:
    """``evolve --profile``: added to the evolve command (registered before this module)."""
    extend_evolve(sub)

"""``uavtraffic evolve``: CMA-ES on the fast path (scan and delay-study are in study_cli)."""
from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import asdict, replace
from pathlib import Path

from logs.paths import output_dir
from traffic_algos.experiments.provenance import git_commit
from traffic_algos.sim.scenarios import R_TARGET_M, SCENARIOS
from uavtraffic.commands.algorithms import add_algo_arg
from uavtraffic.commands.argtypes import (UsageError, cluster_address, int_at_least, nonneg_float,
                                          positive_float, usage_errors)
from uavtraffic.commands.sim import add_r_target_arg, positive_int

EVOLVE_DEFAULTS = {"dim": 2, "mfp": (25.0,), "n": 100, "popsize": 100, "generations": 100,
                   "seeds_per_eval": 1, "seed": 1, "t_del": 1.0, "combine": "mean",
                   "sigma0": 0.2, "duration": None, "final_seeds": 10,
                   "objective": "fitness", "max_collisions": None, "start": None,
                   "r_target": R_TARGET_M, "final_history": 0}


def scenario_list(text: str) -> tuple[str, ...]:
    """An argparse type: comma-separated scenario names."""
    names = tuple(s.strip() for s in text.split(",") if s.strip())
    bad = [s for s in names if s not in SCENARIOS]
    if not names or bad:
        raise argparse.ArgumentTypeError(f"unknown scenario {(bad or [text])[0]!r}; choose from "
                                         f"{', '.join(SCENARIOS)}")
    return names


def mfp_list(text: str) -> tuple[float, ...]:
    """An argparse type: one MFP or a comma-separated list (one per scenario)."""
    return tuple(positive_float(s) for s in text.split(","))


def add_parallel_args(p: argparse.ArgumentParser) -> None:
    """``--workers W | --cluster tcp://HOST:PORT``, shared by every experiment."""
    g = p.add_mutually_exclusive_group()
    g.add_argument("--workers", type=int_at_least(1), default=None,
                   help="local worker processes (default: one per core)")
    g.add_argument("--cluster", metavar="tcp://HOST:PORT", type=cluster_address, default=None,
                   help="run on a Dask distributed scheduler instead (pip install 'uavtraffic[dask]')")


@usage_errors()
def _evolve_config(args: argparse.Namespace, base: dict | None):
    """The EvolveConfig the flags ask for; with ``base`` (a checkpoint's), unset flags take
    its values and set ones must agree with it."""
    from traffic_algos.experiments.evolve import EvolveConfig

    names = {"algo": "algo", "scenario": "scenarios", "dim": "dim", "mfp": "mfp_m", "n": "n",
             "popsize": "popsize", "generations": "generations",
             "seeds_per_eval": "seeds_per_eval", "seed": "seed", "t_del": "t_del_s",
             "combine": "combine", "sigma0": "sigma0", "duration": "duration_s",
             "final_seeds": "final_seeds", "objective": "objective",
             "max_collisions": "max_collisions", "start": "start", "r_target": "r_target_m",
             "final_history": "final_history"}
    values = {}
    for flag, key in names.items():
        given = getattr(args, flag)
        if base is not None:
            values[key] = given if given is not None else base[key]
        elif given is not None:
            values[key] = given
        elif flag in EVOLVE_DEFAULTS:
            values[key] = EVOLVE_DEFAULTS[flag]
        else:
            raise UsageError(f"--{flag.replace('_', '-')} is required (or --resume DIR)")
    if (base is None and args.seeds_per_eval is None
            and (values["objective"] != "fitness" or values["max_collisions"] is not None)):
        from traffic_algos.experiments.evolve import MIN_CONSTRAINED_SEEDS

        values["seeds_per_eval"] = MIN_CONSTRAINED_SEEDS   # a feasibility verdict needs them
    values["scenarios"] = tuple(values["scenarios"])
    values["mfp_m"] = tuple(values["mfp_m"])
    return EvolveConfig(**values)


def _differences(a: dict, b: dict) -> list[str]:
    return [k for k in a if a[k] != b.get(k)]


def _converge_limit(given: int | None, state) -> int | None:
    """``--converge-limit``, or, resuming a run stopped while it went on to converge, that
    run's limit (a plain ``--resume`` then finishes what it was doing)."""
    if given is not None or not state.sessions:
        return given
    last = state.sessions[-1]
    stopped = last.get("interrupted") or "until_generation" not in last
    limit = last.get("converge_limit") if stopped else None
    return limit if limit is not None and limit >= state.config.generations else None


def _check_converge_limit(limit: int | None, cfg) -> None:
    """Refuse (one line, exit 2) a limit the evolution cannot use: constrained, or below budget."""
    if limit is None:
        return
    if cfg.constrained:
        raise UsageError("--converge-limit judges the median F: not with --objective v_eff or "
                         "--max-collisions")
    if limit < cfg.generations:
        raise UsageError(f"--converge-limit {limit} is below --generations {cfg.generations}")


def _out_dir(args: argparse.Namespace) -> Path:
    if args.resume and args.out and Path(args.out).resolve() != Path(args.resume).resolve():
        raise UsageError("--out must be the --resume directory (an evolution continues in place)")
    out = Path(args.resume or args.out or "")
    if not (args.resume or args.out):
        raise UsageError("--out DIR is required")
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {str(out)!r} exists and is not a directory")
    return out


def cmd_evolve(args: argparse.Namespace) -> int:
    from traffic_algos.experiments import evolve as ev
    from traffic_algos.experiments.evaluate import make_evaluator
    from traffic_algos.sim.fastpath import ControllerError

    out = _out_dir(args)
    if args.resume:
        with usage_errors():                      # not an evolution directory
            state = ev.load_checkpoint(out)
        cfg = _evolve_config(args, asdict(state.config))
        diff = _differences(cfg.identity(), state.config.identity())
        if diff:
            raise UsageError(f"--resume {str(out)!r} is an evolution of another configuration "
                             f"(differs in: {', '.join(diff)})")
        state.config = cfg
        limit = _converge_limit(args.converge_limit, state)
        _check_converge_limit(limit, cfg)
    else:
        cfg = _evolve_config(args, None)
        limit = args.converge_limit
        _check_converge_limit(limit, cfg)
        if (out / ev.CHECKPOINT).exists():
            raise UsageError(f"{str(out)!r} already holds an evolution; continue it with --resume {out}")
        output_dir(out, "--out")                  # the one output-path rule (logs.paths)
        with usage_errors():                      # --start: a set of another algorithm
            state = ev.new_state(cfg)
    with usage_errors():                          # an unreachable cluster
        evaluator = make_evaluator(args.workers, args.cluster)
    session = {"started_utc": _utc(), "from_generation": state.generation,
               "commit": git_commit(),            # a resumed evolution may run newer code
               "workers": evaluator.workers, "cluster": bool(args.cluster)}
    if limit is not None:
        session["converge_limit"] = limit
    state.sessions.append(session)
    t_start = time.perf_counter()
    try:
        _generations(state, evaluator, out, quiet=args.json, converge_limit=limit)
        if state.generation and state.selection is None:
            state.selection = ev.final_selection(state, evaluator)
        session.update(until_generation=state.generation, wall_s=round(time.perf_counter() - t_start, 1))
        ev.save_checkpoint(out, state)
        ev.write_outputs(out, state, state.selection)
    except KeyboardInterrupt:
        session.update(until_generation=state.generation, interrupted=True,
                       wall_s=round(time.perf_counter() - t_start, 1))
        if state.rows:
            ev.write_outputs(out, state, None)
        if (out / ev.CHECKPOINT).exists():
            sys.stderr.write(f"uavtraffic evolve: interrupted after generation {state.generation}; "
                             f"continue with --resume {out}\n")
        else:                                     # no generation finished: nothing to resume
            sys.stderr.write("uavtraffic evolve: interrupted in generation 1, before the first "
                             "checkpoint; nothing to resume, run the same command again\n")
        return 130
    except ControllerError as exc:   # a candidate's run failed: stop, keep what is done
        if state.rows:
            ev.write_outputs(out, state, None)
        sys.stderr.write(f"uavtraffic evolve: error: {exc} (in generation {state.generation + 1}); "
                         f"results of earlier generations kept in {out}\n")
        return 1
    finally:
        evaluator.close()
    _report(out, state, args.json)
    return 0


def _generations(state, evaluator, out: Path, quiet: bool, converge_limit: int | None) -> None:
    from traffic_algos.experiments import evolve as ev

    cfg = state.config
    tty = sys.stderr.isatty() and not quiet
    goal = _goal(cfg, converge_limit)
    while _more(state, converge_limit):
        state.selection = None            # more generations: the old selection is stale
        g = state.generation + 1

        def bar(k: int, total: int) -> None:
            if tty:
                fill = int(30 * k / total)
                sys.stderr.write(f"\r  gen {g:>3}/{goal} [{'#' * fill}{'.' * (30 - fill)}] "
                                 f"{k}/{total} runs")
                sys.stderr.flush()

        row = ev.run_generation(state, evaluator, progress=bar)
        ev.save_checkpoint(out, state)
        ev.write_csv(out / ev.CSV_FILE, state.rows)
        _warn_no_signal(g, row)
        if not quiet:
            sys.stderr.write(_progress_line(cfg, state, g, row, converge_limit))
            sys.stderr.flush()
    if converge_limit is not None and not quiet:
        sys.stderr.write(_convergence_line(state, converge_limit))
    if state.generation > cfg.generations:     # went on to converge: record what it ran
        state.config = replace(cfg, generations=state.generation)


def _more(state, converge_limit: int | None) -> bool:
    """Whether to fly another generation: up to --generations, then, with --converge-limit,
    while the median F has not converged and the limit is not reached."""
    from traffic_algos.experiments.convergence import converged

    if state.generation < state.config.generations:
        return True
    return (converge_limit is not None and state.generation < converge_limit
            and not converged(_medians(state)))


def _medians(state) -> list[float]:
    """Each generation's median F so far: what the convergence rule judges."""
    return [float(r["median_fitness"]) for r in state.rows]


def _goal(cfg, converge_limit: int | None) -> str:
    """The generations aimed at, for the progress lines: ``167`` or ``167..300``."""
    return f"{cfg.generations}" if converge_limit is None else f"{cfg.generations}..{converge_limit}"


def _convergence_line(state, converge_limit: int) -> str:
    from traffic_algos.experiments.convergence import convergence, converged

    medians = _medians(state)
    change = convergence(medians)
    trend = "too few generations to judge" if change is None else f"median F {change:+.1%}"
    verdict = ("converged" if converged(medians) else
               f"not converged by --converge-limit {converge_limit}")
    return f"uavtraffic evolve: {verdict} at generation {state.generation} ({trend})\n"


def _progress_line(cfg, state, g: int, row: dict, limit: int | None) -> str:
    """One generation's line: the objective's best, the best so far, the time left."""
    per = state.wall_s / max(1, len(state.rows))
    end = cfg.generations if state.generation < cfg.generations or limit is None else limit
    eta = per * max(0, end - state.generation) / 60.0     # past the budget: to the limit, at most
    if cfg.constrained:
        best = (f"best v_eff {row['best_v_eff']:.3f} ({row['best_collisions']:.2f} coll., "
                f"{'feasible' if row['best_feasible'] else 'INFEASIBLE'})  feasible "
                f"{row['feasible_candidates']}/{cfg.popsize}  best so far v_eff "
                f"{row['best_so_far_v_eff']:.3f} ({row['best_so_far_collisions']:.2f} coll.)")
    else:
        best = (f"best F {row['best_fitness']:.4f}  median {row['median_fitness']:.4f}  best so far "
                f"{row['best_so_far']:.4f}  (v_eff {row['best_v_eff']:.2f} m/s, "
                f"{row['best_collisions']:.1f} coll.)")
    return (f"\r  gen {g:>3}/{_goal(cfg, limit)}  {best}  {row['wall_s']:.1f} s/gen  "
            f"ETA {eta:.0f} min\n")

NO_SIGNAL_F = 5e-5          # below this every F prints as 0.0000: nothing to select on


def _warn_no_signal(generation: int, row: dict) -> None:
    """Say when every candidate of a generation scored F ≈ 0: CMA-ES then ranks noise."""
    best = float(row["best_fitness"])
    if best >= NO_SIGNAL_F:
        return
    sys.stderr.write(f"\nuavtraffic evolve: warning: every candidate of generation {generation} "
                     f"scored F {'= 0' if best <= 0 else f'≈ 0 (best {best:.1e})'}: no signal to "
                     "select on (collision risk too high or v_eff <= 0); try a larger --mfp, "
                     "fewer agents (--n) or a longer --duration\n")
    sys.stderr.flush()


def _report(out: Path, state, as_json: bool) -> None:
    sel = state.selection
    summary = {"out": str(out), "generations": state.generation, "evaluations": state.evaluations,
               "wall_s": round(state.wall_s, 1), "chosen": sel["chosen"] if sel else None,
               "fitness": sel["scores"][sel["chosen"]] if sel else None,
               "feasible": sel["feasible"][sel["chosen"]] if sel and "feasible" in sel else None}
    if as_json:
        print(json.dumps(summary))
        return
    print(f"uavtraffic evolve: {state.generation} generations, {state.evaluations} candidates, "
          f"{state.wall_s / 60:.1f} min")
    if sel:
        s = sel["scores"][sel["chosen"]]
        print(f"  chosen ({sel['chosen']}, {len(sel['seeds'])} fresh seeds): F {s['fitness']:.4f}, "
              f"v_eff {s['v_eff']:.3f} m/s, {s['collisions']:.2f} collisions per run"
              + ("" if "feasible" not in sel else
                 " (feasible)" if sel["feasible"][sel["chosen"]] else
                 f" (INFEASIBLE: above --max-collisions {state.config.max_collisions:g})"))
    print(f"  parameter set: {out / 'params.json'} (use it as --params {out})")


def _utc() -> str:
    from datetime import datetime, timezone

    return datetime.now(timezone.utc).isoformat(timespec="seconds")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("evolve", help="CMA-ES evolution of an algorithm's parameters (fast path)",
                       description="Evolve an algorithm's parameters with CMA-ES on the fast path, "
                       "fitness F over the paper's setup; checkpoint every generation.")
    add_algo_arg(p, default=None)
    p.add_argument("--scenario", type=scenario_list, default=None, metavar="S[,S...]",
                   help="scenario(s); several are evolved together (see --combine)")
    p.add_argument("--dim", type=int, choices=(2, 3), default=None, help="2 or 3 (default 2)")
    p.add_argument("--mfp", type=mfp_list, default=None, metavar="M[,M...]",
                   help="mean free path in m, one or one per scenario (default 25)")
    p.add_argument("--n", type=positive_int, default=None, help="agents per run (default 100)")
    p.add_argument("--popsize", type=int_at_least(2), default=None, help="default 100 (the paper's)")
    p.add_argument("--generations", type=int_at_least(1), default=None,
                   help="total generations (default 100); raise it with --resume to continue")
    p.add_argument("--seeds-per-eval", type=int_at_least(1), default=None,
                   help="runs per candidate and scenario (default 1)")
    p.add_argument("--seed", type=int, default=None, help="seed of CMA-ES and the runs (default 1)")
    p.add_argument("--t-del", type=nonneg_float, default=None, help="radio delay in s (default 1)")
    p.add_argument("--combine", choices=("mean", "worst"), default=None,
                   help="fitness over several scenarios: their mean (default) or the worst")
    p.add_argument("--sigma0", type=positive_float, default=None,
                   help="initial CMA-ES step size, in units of each parameter's range (default 0.2)")
    p.add_argument("--duration", type=positive_float, default=None,
                   help="simulated s per run (default: the scenario's full length, 10·L/v0)")
    p.add_argument("--final-seeds", type=int_at_least(1), default=None,
                   help="fresh seeds on which the final choice is flown (default 10)")
    p.add_argument("--final-history", type=int_at_least(0), default=None, metavar="K",
                   help="fly also the K best candidates of the history in the final choice "
                        "(constrained: among those whose collisions meet the cap with 84 %% "
                        "confidence); default 0; may change on --resume")
    p.add_argument("--objective", choices=("fitness", "v_eff"), default=None,
                   help="what is maximised: F, the paper's fitness (default), or mean v_eff")
    p.add_argument("--max-collisions", type=nonneg_float, default=None, metavar="C",
                   help="constrained evolution: mean collisions per run must stay <= C "
                        "(judged on >= 3 seeds per candidate; violations rank below every "
                        "feasible candidate, by their excess)")
    p.add_argument("--start", metavar="SET", default=None,
                   help="parameter set to start the search from (a shipped name, JSON file or "
                        "evolve --out directory; default: the hand-tuned default)")
    p.add_argument("--converge-limit", type=int_at_least(1), default=None, metavar="G",
                   help="after --generations, go on until the median F has converged (its "
                        "median over the last 10 generations within 3 %% of the 10 before), "
                        "at most G generations in all")
    add_r_target_arg(p, default=None)
    add_parallel_args(p)
    p.add_argument("--resume", metavar="DIR", default=None, help="continue the evolution in DIR")
    p.add_argument("--out", metavar="DIR", default=None,
                   help="output directory (required unless --resume): params.json, generations.csv, fitness.png, "
                        "provenance.json, checkpoint.pkl")
    p.add_argument("--json", action="store_true", help="print one JSON summary, no progress")
    p.set_defaults(func=cmd_evolve)

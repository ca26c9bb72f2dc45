"""``uavtraffic sim``: the fast path from the command line."""
from __future__ import annotations

import argparse
import json
import signal
import sys
import time
from dataclasses import replace
from typing import Callable

from logs.identity import MAX_VEHICLES   # one SITL: 8-bit system ids
from logs.live import open_live
from logs.metrics import TRANSIENT_S, factor_text, format_table
from logs.paths import output_file
from sitl.radio import RadioParams
from traffic_algos.algorithms.params import flown_params
from traffic_algos.algorithms.paramset import ParamSet
from traffic_algos.sim.memory import memory_problem
from traffic_algos.sim.scenarios import MAX_AGENTS, R_TARGET_M, SCENARIOS, Scenario
from uavtraffic.commands.algorithms import add_algo_arg
from uavtraffic.commands.argtypes import (UsageError, add_live_args, int_at_least, nonneg_float,
                                          positive_float, usage_errors)


positive_int = int_at_least(2)   # fleet sizes: metrics need two agents


def fleet_size(text: str) -> int:
    """An argparse type: a fleet size, 2 … MAX_AGENTS (placement's stated limit) that fits
    in the memory available (:mod:`traffic_algos.sim.memory`)."""
    n = positive_int(text)
    if n > MAX_AGENTS:
        raise argparse.ArgumentTypeError(f"at most {MAX_AGENTS} agents, got {n}")
    try:
        problem = memory_problem(n)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    if problem:
        raise argparse.ArgumentTypeError(problem)
    return n


def add_scenario_args(p: argparse.ArgumentParser, default_n: int = 100,
                      fast_path: bool = True) -> None:
    """The flags `sim` and `run` share (``default_n``: the command's default fleet size;
    ``fast_path``: whether plain-Python plugins are accepted)."""
    add_algo_arg(p, None, fast_path, "the --params set's algorithm, else cv")
    p.add_argument("--scenario", choices=SCENARIOS, default="random", help="default random")
    p.add_argument("--dim", type=int, choices=(2, 3), default=2, help="2 or 3 (default 2)")

    most = MAX_AGENTS if fast_path else MAX_VEHICLES
    p.add_argument("--n", type=fleet_size, default=default_n,
                   help=f"number of agents, 2 … {most} (default {default_n})")
    p.add_argument("--mfp", type=positive_float, default=25.0, help="mean free path in m (default 25)")
    p.add_argument("--duration", type=positive_float, default=None,
                   help="simulated seconds (default: the time to travel 10·L at v0)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--params", metavar="SET", default=None,
                   help="parameter set: a JSON file, an `evolve --out` directory, a shipped "
                        "name such as cv-2d-star or an algorithm for its defaults (default: the "
                        "scenario's shipped evolved set, else the hand-tuned default)")
    p.add_argument("--t-del", type=nonneg_float, default=1.0, help="radio delay in s (default 1)")
    add_r_target_arg(p)
    p.add_argument("--json", action="store_true", help="print one JSON object")


def add_r_target_arg(p: argparse.ArgumentParser, default: float | None = R_TARGET_M) -> None:
    """``--r-target M``: the capture rule, shared by every command that flies scenarios."""
    p.add_argument("--r-target", type=positive_float, default=default, metavar="M",
                   help="a target counts as reached within M metres of the agent's position "
                        f"estimate (default {R_TARGET_M:g}; at most the arena side)")


@usage_errors()
def scenario_and_params(args: argparse.Namespace) -> tuple[Scenario, ParamSet]:
    """The scenario and parameter set the shared flags name (UsageError on bad content)."""
    params = flown_params(args.params, args.algo, args.scenario, args.dim)
    if args.algo is None:                  # what flies: the --params set's algorithm
        args.algo = params.algo
    return Scenario(name=args.scenario, dim=args.dim, n=args.n, mfp_m=args.mfp,
                    r_target_m=args.r_target), params


@usage_errors()
def sim_config_from_args(args: argparse.Namespace):
    """SimConfig from the shared flags (UsageError on bad content)."""
    from traffic_algos.sim.fastpath import SimConfig

    sc, params = scenario_and_params(args)
    return SimConfig(scenario=sc, params=params, duration_s=args.duration, seed=args.seed,
                     radio=replace(RadioParams(), t_del_s=args.t_del))


def progress_bar(stream=None, after_s: float = 2.0) -> Callable[[float], None]:
    """A one-line progress bar on a terminal (default: the current stderr, looked up when
    called, not when imported), shown once a run has taken ``after_s``."""
    stream = sys.stderr if stream is None else stream
    t0 = time.perf_counter()
    tty = stream.isatty()

    def show(frac: float) -> None:
        if not tty or time.perf_counter() - t0 < after_s:
            return
        width = 30
        fill = int(frac * width)
        spent = time.perf_counter() - t0
        eta = f"  ~{_duration_text(spent * (1 - frac) / frac)} left" if 0 < frac < 1 else ""
        stream.write(f"\r\x1b[K  [{'#' * fill}{'.' * (width - fill)}] {100 * frac:5.1f} %{eta}")
        if frac >= 1.0:
            stream.write("\n")
        stream.flush()

    return show


def _duration_text(s: float) -> str:
    return f"{s:.0f} s" if s < 120 else (f"{s / 60:.0f} min" if s < 7200 else f"{s / 3600:.1f} h")


def check_duration(args: argparse.Namespace) -> None:
    """Refuse up front a run too short to have statistics (they skip the transient)."""

    if args.duration is not None and args.duration <= TRANSIENT_S:
        raise UsageError(f"--duration {args.duration:g}: statistics skip the first "
                         f"{TRANSIENT_S:g} s, so give more than {TRANSIENT_S:g} s")


def cmd_sim(args: argparse.Namespace) -> int:
    from traffic_algos.sim.fastpath import ControllerError, run_sim

    check_duration(args)
    if args.speed is not None and args.live is None:
        raise UsageError("--speed paces the live view; use it with --live")
    cfg = sim_config_from_args(args)
    if cfg.scenario.n > 5000 and not args.json:
        print(f"uavtraffic sim: setting up {cfg.scenario.n} agents (seconds per 10 000; a "
              "progress bar follows)", file=sys.stderr, flush=True)
    writer = live = None
    if args.log:
        output_file(args.log, "--log")
    if args.log or args.live is not None:
        from logs.mcap_log import RunLogWriter  # here: a run without a log skips its imports
        live = open_live(args.live, args.live_host, "sim")
        writer = RunLogWriter(args.log, cfg.to_dict(), cfg.scenario.n, "sim", live=live)
    result = None
    interrupted = False
    guard = _WriteGuard()
    try:
        pace = None if live is None else (args.speed or 1.0)
        on_samples = guard.wrap(_log_samples(writer, pace, guard.check)) if writer else None
        result = run_sim(cfg, on_samples=on_samples,
                         progress=guard.wrap(None if args.json else progress_bar()))
    except KeyboardInterrupt:        # Ctrl-C: the log is closed with what was flown, and kept
        interrupted = True
    except ControllerError as exc:   # the run ends; what it recorded stays
        if writer is not None:
            writer.event(exc.t_s, exc.agent, "controller-failure", str(exc))
        kept = f"; log kept: {args.log}" if args.log else ""
        sys.stderr.write(f"uavtraffic sim: error: {exc}{kept}\n")
        return 1
    finally:   # an interrupted run keeps what it recorded
        guard.busy = True                  # a second Ctrl-C waits for the log to close
        if writer is not None:
            writer.close({"metrics": result.metrics.to_dict()} if result
                         else {"interrupted": True} if interrupted else None)
        if live is not None:
            live.close()
        guard.restore()
    if interrupted:
        sys.stderr.write(f"uavtraffic sim: {_interrupted_text(args.log)}\n")
        return 130
    out = {**result.metrics.to_dict(), "sim_s": result.sim_s, "wall_s": round(result.wall_s, 3),
           "compile_s": round(result.compile_s, 3), "algo": cfg.params.algo,
           "scenario": cfg.scenario.name, "dim": cfg.scenario.dim, "seed": cfg.seed,
           "r_target_m": cfg.scenario.r_target_m}
    if args.log:
        out["log"] = args.log
    if args.json:
        print(json.dumps(out))
    else:
        sc = cfg.scenario
        print(f"uavtraffic sim: {cfg.params.algo.upper()} {sc.name.upper()} {sc.dim}D, "
              f"N={sc.n}, MFP={sc.mfp_m:g} m, t_del={cfg.radio.t_del_s:g} s, "
              f"r_target={sc.r_target_m:g} m, seed={cfg.seed}")
        print(format_table(result.metrics, {"simulated (s)": f"{result.sim_s:.1f}",
                                            "wall (s)": f"{result.wall_s:.2f}",
                                            "real-time factor": factor_text(result.sim_s / result.wall_s)}))
        if args.log:
            print(f"log: {args.log}")
    return 0


class _WriteGuard:
    """Ctrl-C stops the run between two sample blocks (the callbacks are the safe points),
    never inside a log write (the log would be closed around a half-written record) nor
    inside a numba kernel (which turns KeyboardInterrupt into SystemError); a second
    Ctrl-C outside a log write stops it at once."""

    def __init__(self) -> None:
        self.busy = self.pending = False
        self._old = None
        if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
            return                         # started with SIGINT ignored: keep it so
        try:
            self._old = signal.signal(signal.SIGINT, self._on_int)
        except ValueError:                 # not the main thread: leave SIGINT alone
            pass

    def _on_int(self, signum, frame) -> None:
        if self.busy or not self.pending:
            self.pending = True
            return
        raise KeyboardInterrupt

    def wrap(self, fn):
        """``fn`` (None: nothing) as a safe point: a pending Ctrl-C is raised after it."""
        def guarded(*args) -> None:
            if self.pending:
                raise KeyboardInterrupt
            self.busy = True
            try:
                if fn is not None:
                    fn(*args)
            finally:
                self.busy = False
            if self.pending:
                raise KeyboardInterrupt
        return guarded

    def check(self) -> None:
        """Between two whole samples: a pending Ctrl-C stops here (a paced live view)."""
        if self.pending:
            raise KeyboardInterrupt

    def restore(self) -> None:
        if self._old is not None:
            signal.signal(signal.SIGINT, self._old)
            self._old = None


def _interrupted_text(log: str | None) -> str:
    """The line a Ctrl-C'd `sim` ends with: how far it flew, and where its log is kept."""
    if not log:
        return "interrupted (no --log: nothing recorded)"
    from logs.reader import logged_until_s
    t = logged_until_s(log)
    at = f" at t = {t:.1f} s" if t is not None else ""
    return f"interrupted{at}; log kept: {log} (closed; `uavtraffic log info` reads it)"


def _log_samples(writer, pace: float | None = None, between: Callable[[], None] | None = None):
    """Feed fast-path samples to a run log: state and targets at the sample rate; with
    ``pace`` (a live view), each sample waits until wall time reaches its time / pace."""
    import numpy as np

    clock: list[float] = []

    def write(samples, collisions) -> None:
        mode = np.zeros(samples.pos_ned_m.shape[1], dtype=np.uint8)
        pending = iter(collisions)
        event = next(pending, None)
        for k, t in enumerate(samples.times_s):
            if between is not None:
                between()
            if pace is not None:
                if not clock:
                    clock.append(time.monotonic() - float(t) / pace)
                delay = clock[0] + float(t) / pace - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
            writer.state(float(t), samples.pos_ned_m[k], samples.vel_ned_m_s[k], mode)
            writer.targets(float(t), samples.tgt_last_ned_m[k], samples.tgt_next_ned_m[k])
            while event is not None and event[0] <= t:
                writer.event(event[0], event[1], "collision",
                             f"vehicles {event[1] + 1} and {event[2] + 1} closer than r_coll")
                event = next(pending, None)

    return write


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sim", help="fast in-process fleet simulation (no sockets)",
                       description="Fly a scenario in the fast path and print the paper's metrics.")
    add_scenario_args(p)
    p.add_argument("--log", metavar="FILE", default=None,
                   help="write an MCAP run log (missing directories are created)")
    add_live_args(p)
    p.add_argument("--speed", type=positive_float, default=None, metavar="K",
                   help="with --live: simulated time runs K x wall time (default 1)")
    p.set_defaults(func=cmd_sim)

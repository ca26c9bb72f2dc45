"""``uavtraffic run``: the SITL and the companions as subprocesses, then the metrics.

The SITL writes the run log (with the scenario configuration merged in via
``--run-config``, so ``uavtraffic metrics LOG`` gives the same numbers); the printed
metrics are computed from that log with :func:`logs.info.metrics_from_log`.  Children run
in their own sessions, so Ctrl-C reaches only this process, which then stops the
companions and the SITL in order (the SITL closes its log) and exits 130.
"""
from __future__ import annotations

import json
import os
import resource
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path
from typing import Callable

from autopilot_bridge.runner import EXIT_CONTROLLER_FAILED, FleetPlan, merge_summaries
from logs.errors import UsageError, usage_errors
from logs.info import metrics_from_log
from logs.mavframe import parse_signing_key
from logs.metrics import R_COLL_M, factor_text, format_table
from logs.paths import output_file
from logs.reader import interrupted_text, logged_until_s, read_run
from sitl.config import MAX_VEHICLES, fleet_remote_base, is_loopback
from sitl.runspec import RunSpec
from sitl.shard_wire import shard_ranges
from traffic_algos.sim.scenarios import TRANSIENT_S

Progress = Callable[[float], None]   # shown the fraction of the run flown


class JobError(Exception):
    """The job could not complete (SITL died, …): one line, exit 1 — or 2 when a child
    refused its input (a port in use, …), as README promises for bad input."""

    def __init__(self, text: str, status: int = 1) -> None:
        super().__init__(text)
        self.status = status


def _proc(cmd: list[str], **kw) -> subprocess.Popen:
    return subprocess.Popen(cmd, start_new_session=True, **kw)


def _stop(p: subprocess.Popen | None, sig: int = signal.SIGINT, wait_s: float = 10.0) -> None:
    """Signal ``p`` and wait; if it does not end, kill its whole process group (each child
    is a session leader: a sharded SITL's shards go with it, and hold no ports after)."""
    if p is None or p.poll() is not None:
        return
    try:
        p.send_signal(sig)
        p.wait(wait_s)
    except subprocess.TimeoutExpired:
        try:
            os.killpg(p.pid, signal.SIGKILL)
        except OSError:
            p.kill()
        p.wait(5)
    except ProcessLookupError:
        pass


def exit_text(rc: int) -> str:
    """A child's exit status in words: ``status 1``, ``signal SIGKILL``."""
    if rc >= 0:
        return f"status {rc}"
    try:
        return f"signal {signal.Signals(-rc).name}"
    except ValueError:
        return f"signal {-rc}"


def default_log_path(scenario: str) -> str:
    return str(Path("runs") / f"{time.strftime('%Y%m%d-%H%M%S')}-{scenario}.mcap")


def check_capacity(n: int, base_port: int) -> None:
    """Refuse up front a fleet whose UDP ports or sockets this machine cannot provide."""
    remote = fleet_remote_base(base_port, n)
    top = max(base_port, remote) + n - 1
    if top > 65535:
        most = (65535 - base_port + 1) // 2
        raise UsageError(f"--n {n} needs UDP ports up to {top} (> 65535); with --base-port "
                         f"{base_port} at most {most} vehicles")
    soft, _ = resource.getrlimit(resource.RLIMIT_NOFILE)
    if soft != resource.RLIM_INFINITY and n + 64 > soft:
        raise UsageError(f"--n {n} needs {n + 64} open files per process but the limit is "
                         f"{soft} (raise it with `ulimit -n`)")


def run_config(plan: FleetPlan, spec: RunSpec, duration_s: float, start_s: float) -> dict:
    """Keys the metrics readers need plus the scenario definition."""
    sc = plan.scenario
    return {"algo": plan.params.algo, "scenario": sc.name, "dim": sc.dim, "n": sc.n,
            "mfp_m": sc.mfp_m, "arena_m": sc.arena_m, "seed": plan.seed,
            "v0_m_s": plan.params.v0_m_s, "r_coll_m": R_COLL_M, "transient_s": TRANSIENT_S,
            "t0_s": start_s, "scenario_duration_s": duration_s, "t_end_s": start_s + duration_s,
            "params": plan.params.to_dict(), "r_target_m": sc.r_target_m,
            "t_del_s": spec.radio.t_del_s, "flavour": spec.fleet.flavour, "source": "run",
            "conditions": run_conditions(spec)}


def run_conditions(spec: RunSpec) -> dict:
    """The flight's conditions as flown (what `validate --logs` matches to a profile's cases)."""
    r, w = spec.radio, spec.world
    return {"r_c_m": r.r_c_m, "loss_ratio": r.loss_ratio, "loss_distance_m": r.loss_distance_m,
            "gps_xy_m2_s2": w.gps_xy_m2_s2, "wind_xy_m2_s3": w.wind_xy_m2_s3,
            "faults": {str(a): t for a, t in spec.fleet.faults_agent_t_s}}


def flown_spec(spec: RunSpec, plan: FleetPlan) -> RunSpec:
    """The spec the child processes fly: algorithm and start time resolved once, here."""
    return replace(spec, algorithm=spec.algorithm or plan.params.algo,
                   world=replace(spec.world, start_s=plan.start_time_s()))


def sitl_command(td: Path, flown: RunSpec, end_s: float, log: str) -> list[str]:
    """The SITL process: the spec's settings plus this run's files and its length."""
    wait = ["--lockstep-wait-all"] if flown.clock.lockstep else []
    return [sys.executable, "-m", "uavtraffic", "sitl", "--config", str(td / "run.json"), *wait,
            "--spawn", str(td / "spawn.json"), "--duration", f"{end_s:.6g}", "--log", log,
            "--ready-file", str(td / "ready.json"), "--no-gcs", "--quiet",
            "--run-config", str(td / "config.json"), "--summary", str(td / "sitl.json")]


def companion_commands(td: Path, flown: RunSpec) -> list[tuple[list[str], list[int]]]:
    """The companions processes: k per SITL shard (agent i of a shard's vehicles in
    process i mod k), so no process talks to two shards."""
    n, k = flown.world.n, flown.fleet.companion_procs
    shards = [list(r[j::k]) for r in shard_ranges(n, flown.ports.shards) for j in range(k)]
    return [([sys.executable, "-m", "uavtraffic", "companions", "--config", str(td / "run.json"),
              "--agents", ",".join(map(str, agents)),
              "--ready-file", str(td / f"companions{j}.ready"), "--json", "--strict-setup"], agents)
            for j, agents in enumerate(shards) if agents]


def prepare(spec: RunSpec) -> tuple[FleetPlan, float, float, str]:
    """The plan, start time, scenario duration and log path; UsageError up front for what
    cannot fly (too many vehicles, ports, files, a bad key or set)."""
    with usage_errors():
        plan = FleetPlan.from_spec(spec)
        parse_signing_key(spec.fleet.signing_key_hex)
        shard_ranges(plan.scenario.n, spec.ports.shards)
    sc = plan.scenario
    if sc.n > MAX_VEHICLES:
        raise UsageError(f"--n {sc.n}: one SITL hosts at most {MAX_VEHICLES} vehicles (four "
                         "port groups of 250 MAVLink system ids); use `uavtraffic sim` for "
                         "larger fleets")
    away = [h for h in spec.ports.shard_hosts if not is_loopback(h)]
    if away:
        raise UsageError(f"--shard-hosts {away[0]}: `run` starts every shard on this machine, "
                         "so give loopback addresses (127.x.y.z); for shards on other hosts "
                         "start `uavtraffic sitl --shard k` there (docs/mavlink.md, Shards)")
    duration = spec.world.duration_s or sc.duration_s(plan.params.v0_m_s)
    log = output_file(spec.log_path or default_log_path(sc.name), "--log")
    check_capacity(sc.n, spec.ports.base_port)
    return plan, plan.start_time_s(), duration, log


def write_inputs(td: Path, spec: RunSpec, plan: FleetPlan, duration: float, start_s: float) -> RunSpec:
    """The children's input files in ``td``; the spec they fly."""
    spawn = plan.initial_positions()
    spawn[:, 2] = 0.0                                  # on the ground below the start point
    (td / "spawn.json").write_text(json.dumps({"pos_ned_m": spawn.tolist()}))
    (td / "config.json").write_text(json.dumps(run_config(plan, spec, duration, start_s)))
    flown = flown_spec(spec, plan)
    flown.write(str(td / "run.json"))
    return flown


def run_job(spec: RunSpec, as_json: bool = False,
            progress: Callable[[], Progress] | None = None) -> int:
    """Fly ``spec`` in the loop and print its metrics (one JSON object with ``as_json``);
    ``progress()``, called once the SITL is up, makes what is shown the fraction of vehicle
    time logged. The exit status."""
    plan, start_s, duration, log = prepare(spec)
    tmp = tempfile.TemporaryDirectory(prefix="uavtraffic-run-")
    td = Path(tmp.name)
    flown = write_inputs(td, spec, plan, duration, start_s)
    timeout = spec.clock.ready_timeout_s
    sitl_err = open(td / "sitl.stderr", "w+")
    interrupted = False
    procs: list[tuple[subprocess.Popen, list[int]]] = []
    comp_errs: list = []
    sitl = None
    wall0 = time.monotonic()

    def on_int(*_: object) -> None:
        nonlocal interrupted
        interrupted = True

    old = signal.signal(signal.SIGINT, on_int)
    old_term = signal.signal(signal.SIGTERM, on_int)
    try:
        for j, (cmd, agents) in enumerate(companion_commands(td, flown)):
            err = open(td / f"companions{j}.stderr", "w+")
            comp_errs.append(err)
            procs.append((_proc(cmd, stdout=subprocess.PIPE, stderr=err, text=True), agents))
        # companions first (their sockets must listen before the SITL's clock starts)
        _wait_files([td / f"companions{j}.ready" for j in range(len(procs))],
                    [p for p, _ in procs], timeout, "companions", lambda: interrupted,
                    comp_errs)
        sitl = _proc(sitl_command(td, flown, start_s + duration, log), stdout=subprocess.DEVNULL,
                     stderr=sitl_err)
        _wait_files([td / "ready.json"], [sitl], timeout, "SITL", lambda: interrupted, [sitl_err])
        if spec.ports.live_port is not None:
            sys.stderr.write(f"uavtraffic run: Foxglove live view on "
                             f"ws://{spec.ports.live_host}:{spec.ports.live_port}\n")
        _watch(sitl, procs, comp_errs, sitl_err, log, start_s + duration, progress,
               lambda: interrupted)
    except KeyboardInterrupt:
        _shutdown(procs, sitl)
        sys.stderr.write(f"uavtraffic run: {_interrupted_line(log, start_s + duration)}\n")
        _interrupted_summary(as_json, plan, log)
        return 130
    except JobError as exc:
        _shutdown(procs, sitl)
        sys.stderr.write(f"uavtraffic run: error: {exc}\n")
        return exc.status
    finally:
        signal.signal(signal.SIGINT, old)
        signal.signal(signal.SIGTERM, old_term)
    wall = time.monotonic() - wall0
    summaries, lost = _collect(procs)
    try:
        sitl_summary = json.loads((td / "sitl.json").read_text())
    except (OSError, ValueError):
        sitl_summary = {}
    tmp.cleanup()
    return _report(spec, as_json, plan, log, start_s, duration, wall, summaries, lost, sitl_summary)


def _watch(sitl: subprocess.Popen, procs: list, comp_errs: list, sitl_err, log: str,
           end_s: float, make_progress: Callable[[], Progress] | None,
           interrupted: Callable[[], bool]) -> None:
    """Until the SITL ends the run: progress from the log, a JobError when a companion
    process fails or the SITL exits badly, KeyboardInterrupt when interrupted."""
    progress = make_progress() if make_progress is not None else None
    next_look = time.monotonic() + 2.0
    while sitl.poll() is None and not interrupted():
        time.sleep(0.1)
        if progress is not None and time.monotonic() >= next_look:   # vehicle time logged
            next_look = time.monotonic() + 2.0
            t = logged_until_s(log)
            if t is not None:
                progress(min(max(t, 0.0) / end_s, 0.999))
        bad = [j for j, (p, _) in enumerate(procs) if p.poll() == 3]
        if bad:
            raise JobError("a companion could not set its vehicle up; log kept: "
                           f"{log}{_tail(comp_errs[bad[0]], 'companion stderr')}")
        broken = [p for p, _ in procs if p.poll() == EXIT_CONTROLLER_FAILED]
        if broken:
            raise JobError(f"{_controller_failure(broken[0])}; log kept: {log}")
        if all(p.poll() is not None for p, _ in procs):      # every companion gone
            raise JobError("all companions exited early: "
                           + "; ".join(exit_text(p.returncode) for p, _ in procs)
                           + _tail(comp_errs[0], "companion stderr"))
    if interrupted():
        raise KeyboardInterrupt
    if progress is not None and sitl.returncode == 0:
        progress(1.0)
    if sitl.returncode != 0:
        raise JobError(f"SITL exited unexpectedly ({exit_text(sitl.returncode)}); "
                       f"log kept: {log}{_tail(sitl_err, 'SITL stderr')}")


def _interrupted_line(log: str, end_s: float) -> str:
    """What an interrupted run leaves: how far it flew and that its log is kept."""
    t = logged_until_s(log)
    if t is None:
        return f"interrupted before the first recorded second; log kept: {log}"
    return (f"interrupted at t = {max(t, 0.0):.1f} s of {end_s:.1f} s; log kept: {log} "
            "(`uavtraffic log info`/`metrics` report it as interrupted)")


def _interrupted_summary(as_json: bool, plan: FleetPlan, log: str) -> None:
    """The metrics of what an interrupted run flew, headed as interrupted (nothing if the
    log is unreadable or ends inside the transient: the stderr line has said why)."""
    try:
        run = read_run(log)
        metrics = metrics_from_log(run)
    except (ValueError, OSError):
        return
    stop = float(run.times_s[-1])
    if as_json:
        print(json.dumps({**metrics.to_dict(), "complete": False, "interrupted_at_s": stop,
                          "algo": plan.params.algo, "scenario": plan.scenario.name,
                          "dim": plan.scenario.dim, "seed": plan.seed, "log": log}))
        return
    sc = plan.scenario
    print(f"uavtraffic run: {plan.params.algo.upper()} {sc.name.upper()} {sc.dim}D, N={sc.n}, "
          f"MFP={sc.mfp_m:g} m, seed={plan.seed}, {interrupted_text(stop, run.config)}")
    print(format_table(metrics, {"logged (s)": f"{stop:.1f}"}))
    print(f"log: {log}")


def _controller_failure(p: subprocess.Popen) -> str:
    """The failure line of a companion process that stopped because a controller broke."""
    try:
        out, _ = p.communicate(timeout=5)
        summary = json.loads([ln for ln in out.splitlines() if ln.startswith("{")][-1])
        return next(f["error"] for f in summary["failed"] if f["error"].startswith("algorithm"))
    except (subprocess.TimeoutExpired, ValueError, IndexError, KeyError, StopIteration):
        return "a companion's controller failed (see above)"


def _wait_files(paths: list, procs: list, timeout_s: float, what: str, interrupted,
                errfiles: list) -> None:
    """Until every file exists; a process exiting first or a timeout is a JobError
    (with the last lines of that process's stderr)."""
    deadline = time.monotonic() + timeout_s
    while not all(p.exists() for p in paths):
        for k, pr in enumerate(procs):
            if pr.poll() is not None:
                if pr.returncode == 2:          # it refused its input: its one line, exit 2
                    raise JobError(f"{what} refused to start: {_last_line(errfiles[k])}", 2)
                raise JobError(f"{what} failed to start ({exit_text(pr.returncode)})"
                               + _tail(errfiles[k], f"{what} stderr"))
        if interrupted():
            raise KeyboardInterrupt
        if time.monotonic() > deadline:
            raise JobError(f"{what} not ready within {timeout_s:g} s")
        time.sleep(0.02)


def _last_line(fh) -> str:
    """The last non-empty line of a child's stderr file."""
    text = _tail(fh, "stderr", 1)
    return text.rsplit("\n", 1)[-1].strip() if "\n" in text else "no output"


def _tail(fh, what: str, n: int = 6) -> str:
    """The last ``n`` non-empty lines of a child's stderr file, indented below a heading."""
    try:
        fh.flush()
        fh.seek(0)
        lines = [ln for ln in fh.read().splitlines() if ln.strip()][-n:]
    except (OSError, ValueError):
        lines = []
    if not lines:
        return f"; {what}: no output"
    return f"\n  last lines of the {what}:\n" + "\n".join(f"    {ln}" for ln in lines)


def _shutdown(procs: list, sitl: subprocess.Popen | None) -> None:
    for p, _ in procs:
        _stop(p, signal.SIGINT, 5.0)
    _stop(sitl, signal.SIGINT, 20.0)


def _collect(procs: list) -> tuple[list[dict], list[dict]]:
    """Stop the companions (the SITL has finished) and gather their summaries."""
    for p, _ in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
    summaries, lost = [], []
    for p, agents in procs:
        try:
            out, _ = p.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            p.kill()
            out, _ = p.communicate()
        s = None
        for line in (out or "").splitlines()[::-1]:
            if line.startswith("{"):
                try:
                    s = json.loads(line)
                    break
                except ValueError:
                    pass
        if s is None:
            lost.append({"agents": agents, "why": f"companion process died ({exit_text(p.returncode)})"})
            continue
        summaries.append(s)
        for f in s["failed"]:
            lost.append({"agents": [f["agent"]], "why": f["error"]})
    return summaries, lost


def _cpu(sitl: dict, summaries: list[dict], n: int, vehicle_s: float) -> dict:
    """CPU seconds of each process (SITL, companion processes; start-up included) and the
    total per vehicle-second flown, which says how many cores a fleet needs in real time."""
    comp = [s.get("cpu_s") for s in summaries]
    parts = [sitl.get("cpu_s"), *comp]
    total = sum(c for c in parts if c is not None)
    out = {"sitl": sitl.get("cpu_s"), "companions": comp, "total": round(total, 3),
           "per_vehicle_s": round(total / (n * vehicle_s), 6) if n * vehicle_s > 0 else None}
    if "cpu_s_shards" in sitl:                  # a sharded SITL: each shard's process too
        out["sitl_shards"] = sitl["cpu_s_shards"]
    return out


def _report(spec: RunSpec, as_json: bool, plan: FleetPlan, log: str, start_s: float,
            duration: float, wall: float, summaries: list[dict], lost: list[dict],
            sitl: dict) -> int:
    """The metrics of the run's log and the job's counters (the exit status: 0)."""
    speed = spec.clock.speed
    run = read_run(log)
    metrics = metrics_from_log(run)
    failsafes = sorted({e["vehicle"] for e in run.events if e.get("kind") == "failsafe"})
    tot = merge_summaries(summaries)
    ticks = tot["ticks"]
    sim_s = float(run.times_s[-1] - start_s) if len(run.times_s) else 0.0
    lost_agents = sorted({a for x in lost for a in x["agents"]})
    out = {**metrics.to_dict(), "sim_s": round(sim_s, 3), "wall_s": round(wall, 3),
           "algo": plan.params.algo, "scenario": plan.scenario.name, "dim": plan.scenario.dim,
           "seed": plan.seed, "clock": "lockstep" if speed is None else f"speed {speed:g}",
           "r_target_m": plan.scenario.r_target_m,
           "companions_r_target_m": sorted({s["r_target_m"] for s in summaries if "r_target_m" in s}),
           "flavour": spec.fleet.flavour, "t0_s": start_s, "log": log,
           "losses": {"companions": lost_agents, "failsafe_vehicles": failsafes,
                      "details": lost},
           "ticks": ticks, "late_fraction": tot["late_fraction"],
           "late_tick_share": tot["late_fraction"] if speed is not None else None,
           "cpu_s": _cpu(sitl, summaries, plan.scenario.n, start_s + sim_s),
           "max_late_s": tot["max_late_s"],
           "late_ticks_s": [t / 1000 for t in tot["late_ticks_ms"]],
           **{k: tot[k] for k in ("missed", "late", "late_scenario", "frames_in", "frames_out", "utm_in")},
           "sitl": {k: sitl.get(k) for k in ("ticks", "frames_in", "frames_out", "radio_relayed",
                                              "radio_datagrams", "datagrams_out", "radio_batch",
                                              "lockstep_timeouts", "overruns", "handler_errors",
                                              "crashes")}}
    if as_json:
        print(json.dumps(out))
        return 0
    sc = plan.scenario
    rtf = (start_s + duration) / wall if wall > 0 else float("inf")
    print(f"uavtraffic run: {plan.params.algo.upper()} {sc.name.upper()} {sc.dim}D, N={sc.n}, "
          f"MFP={sc.mfp_m:g} m, t_del={spec.radio.t_del_s:g} s, r_target={sc.r_target_m:g} m, "
          f"seed={plan.seed}, {spec.fleet.flavour}, "
          f"{out['clock']}")
    extra = {"simulated (s)": f"{sim_s:.1f}", "wall (s)": f"{wall:.1f}",
             "real-time factor": factor_text(rtf), "companion ticks": str(ticks),
             "late ticks": (f"{100 * out['late_fraction']:.2f} %" if speed is not None
                            else "n/a (lockstep)"),
             "lost companions": ",".join(map(str, lost_agents)) or "none",
             "failsafe vehicles": ",".join(map(str, failsafes)) or "none",
             "SITL overruns/timeouts": f"{sitl.get('overruns')}/{sitl.get('lockstep_timeouts')}",
             "SITL handler errors": str(sitl.get("handler_errors")),
             "CPU s (SITL / companions)": f"{sitl.get('cpu_s')} / "
                                          + "+".join(str(c) for c in out["cpu_s"]["companions"])}
    print(format_table(metrics, extra))
    for x in lost:
        print(f"  lost: agents {x['agents']}: {x['why']}")
    print(f"log: {log}")
    return 0

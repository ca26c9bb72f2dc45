"""The in-the-loop part of pre-flight validation: flights with ``uavtraffic run``
(lockstep, PX4 flavour, real UDP on loopback), their MCAP logs kept as evidence.

* the nominal case once more over the first ``loop_seeds`` seeds; the MAVLink path must
  agree with the fast path, judged like every other criterion from confidence bounds: an
  equivalence test (two one-sided tests at the profile's confidence) on the per-seed
  v_eff differences with the agreement tests' margin ±0.3 m/s (tests/test_run_agreement.py,
  docs/PATHS.md), and one on the difference of the collision rates (overdispersed Poisson,
  φ = 2) with the profile's collision threshold as margin.  PASS, FAIL or INCONCLUSIVE,
  with the seeds that would decide;
* the companion-lost case once (first seed): the companion of agent 0 is killed at the
  profile's time (``run --fault``); the case fails unless the run reports it lost and the
  log holds the PX4 offboard-loss failsafe of its vehicle.  In the loop the lost vehicle
  is silent (its companion sent the UTM frames), so the run's collisions are reported,
  not judged: the fast path judges the case.
"""
from __future__ import annotations

import json
import math
import os
import socket
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Callable

import numpy as np

from logs.reader import read_run
from sitl.config import fleet_remote_base
from sitl.runspec import ClockSpec, FleetSpec, PortSpec, RadioSpec, RunSpec, WorldSpec
from traffic_algos.algorithms.params import AlgoParams
from traffic_algos.algorithms.registry import loading_spec
from traffic_algos.sim.scenarios import default_start_s
from traffic_algos.validation import verdict as vd
from traffic_algos.validation.profile import Profile
from traffic_algos.validation.validate import LOST_AGENT, CaseResult, nominal_parts

V_EFF_TOL_M_S = 0.3       # tests/test_run_agreement.py
PHI = 2.0
LOST_LOCKSTEP_TIMEOUT_S = 0.5   # a dead companion holds each lockstep tick this long (wall)


def _free_block(n: int, start: int = 21000, stop: int = 60000, step: int = 100) -> int:
    """A base port whose offboard binds and remotes (PX4 layout) are free on loopback."""
    for base in range(start + (os.getpid() % 50) * step, stop, step):
        ports = [base + i for i in range(n)] + [fleet_remote_base(base, n) + i for i in range(n)]
        socks = []
        try:
            for p in ports:
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                socks.append(s)
                s.bind(("127.0.0.1", p))
            return base
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    raise RuntimeError("no free block of UDP ports on 127.0.0.1 for the in-the-loop flights")


def run_spec(profile: Profile, params: AlgoParams, params_file: Path, scenario: str, seed: int,
             log: Path, base_port: int, lost_at_s: float | None = None) -> RunSpec:
    """The settings of one in-the-loop flight (``params_file`` holds ``params``, the set
    flown); ``lost_at_s``: agent 0's companion stops this long after the start."""
    sc, radio, veh = nominal_parts(profile, scenario)
    start_s = default_start_s(sc, params.v0_m_s, profile.f_s_hz)
    lost = lost_at_s is not None
    world = WorldSpec(scenario=sc.name, dim=sc.dim, n=sc.n, mfp_m=sc.mfp_m,
                      r_target_m=sc.r_target_m, seed=seed, duration_s=profile.flight_s,
                      start_s=start_s, gps_xy_m2_s2=veh.sigma_gps_xy_m2_s2,
                      wind_xy_m2_s3=veh.sigma_outer_xy_m2_s3)
    return RunSpec(world=world,
                   radio=RadioSpec(t_del_s=radio.t_del_s, r_c_m=radio.r_c_m,
                                   loss_ratio=radio.loss_ratio,
                                   loss_distance_m=radio.loss_distance_m),
                   fleet=FleetSpec(faults_agent_t_s=((LOST_AGENT, start_s + lost_at_s),) if lost else ()),
                   clock=ClockSpec(lockstep_timeout_s=LOST_LOCKSTEP_TIMEOUT_S if lost else 2.0),
                   ports=PortSpec(base_port=base_port), algorithm=loading_spec(params),
                   paramset=str(params_file), log_path=str(log))


def run_command(spec_file: Path) -> list[str]:
    """The ``uavtraffic run`` of the flight whose settings ``spec_file`` holds."""
    return [sys.executable, "-m", "uavtraffic", "run", "--config", str(spec_file), "--json"]


def fly_in_loop(cmd: list[str], timeout_s: float) -> dict:
    """Run one flight; its JSON summary, or {"error": one line}."""
    try:
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s)
    except subprocess.TimeoutExpired:
        return {"error": f"in-the-loop flight did not finish within {timeout_s:.0f} s"}
    lines = [ln for ln in p.stdout.strip().splitlines() if ln.startswith("{")]
    if p.returncode != 0 or not lines:
        tail = (p.stderr.strip().splitlines() or ["no output"])[-1]
        return {"error": f"uavtraffic run exited with status {p.returncode}: {tail}"}
    return json.loads(lines[-1])


def agreement(fast_v: list[float], loop_v: list[float], fast_c: int, loop_c: int,
              exposure_h: float, profile: Profile, fast_sd_m_s: float) -> list[vd.Criterion]:
    """The agreement criteria on paired per-seed v_eff and the collision totals over the
    same seeds (``exposure_h`` vehicle flight-hours per path); ``fast_sd_m_s`` is the fast
    path's per-flight v_eff spread, what one seed's difference is judged by."""
    d = [b - a for a, b in zip(fast_v, loop_v)]
    conf = profile.confidence
    sd_one = math.sqrt(2.0) * fast_sd_m_s if math.isfinite(fast_sd_m_s) else None
    v = vd.equivalence(np.array(d), V_EFF_TOL_M_S, conf, "paths agree: v_eff", "m/s", sd_one=sd_one)
    c = vd.rate_equivalence(fast_c, loop_c, exposure_h, len(d), profile.max_collisions_per_flight_hour,
                            conf, PHI)
    return [v, c]


def lost_evidence(log: Path, agent: int, fault_at_s: float) -> dict:
    """What the log shows of the lost companion: its failsafe event and how far its
    vehicle moved after it."""
    run = read_run(log)
    fs = [e for e in run.events if e.get("kind") == "failsafe" and e.get("vehicle") == agent]
    out = {"failsafe_events": [{"t_s": e["t_s"], "text": e.get("text", "")} for e in fs],
           "fault_at_s": fault_at_s}
    if fs:
        t_fs = float(fs[0]["t_s"])
        after = run.times_s >= t_fs + 5.0         # once braked
        if after.any():
            p = run.pos_ned_m[after, agent, :2]
            out["held_drift_m"] = float(np.max(np.linalg.norm(p - p[0], axis=1)))
        out["failsafe_delay_s"] = t_fs - fault_at_s
    return out


def run_loop_cases(profile: Profile, params: AlgoParams, params_file: Path, results: list[CaseResult], seeds: list[int],
                   evidence_dir: Path, progress: Callable[[str, int, int], None] | None = None) -> None:
    """Fly the in-the-loop flights and attach their evidence (and failures) to the
    nominal and companion-lost cases of ``results``."""
    with tempfile.TemporaryDirectory(prefix="uavtraffic-validate-") as td:
        for res in results:
            _fly_case(res, profile, params, params_file, seeds, evidence_dir, Path(td), progress)


def _fly_case(res: CaseResult, profile: Profile, params: AlgoParams, params_file: Path,
              seeds: list[int], evidence_dir: Path, td: Path,
              progress: Callable[[str, int, int], None] | None) -> None:
    """The in-the-loop flights of one case, their evidence attached to ``res``."""
    loop_seeds = seeds[:profile.loop_seeds]
    timeout = 120.0 + 3.0 * profile.flight_s
    spec = res.spec
    if spec.case not in ("nominal", "companion_lost"):
        return
    lost = spec.case == "companion_lost"
    flights = loop_seeds[:1] if lost else loop_seeds
    runs = []
    for j, seed in enumerate(flights):
        if progress:
            progress(f"{spec.key} (loop)", j, len(flights))
        log = evidence_dir / f"{spec.key.replace('[', '-').rstrip(']')}-seed{seed}.mcap"
        base = _free_block(profile.n)
        settings = td / f"{log.stem}.json"
        run_spec(profile, params, params_file, spec.scenario, seed, log, base,
                 profile.companion_lost_at_s if lost else None).write(str(settings))
        out = fly_in_loop(run_command(settings), timeout)
        out["seed"], out["log_file"] = seed, log.name
        runs.append(out)
    if progress:
        progress(f"{spec.key} (loop)", len(flights), len(flights))
    errors = [r["error"] for r in runs if "error" in r]
    loop = {"flights": [_brief(r) for r in runs]}
    if errors:
        res.failures.append(f"in-the-loop flight failed: {errors[0]}")
    elif lost:
        r = runs[0]
        ev = lost_evidence(evidence_dir / r["log_file"], LOST_AGENT, r["t0_s"] + profile.companion_lost_at_s)
        loop["lost"] = ev
        if LOST_AGENT not in r["losses"]["companions"] or not ev["failsafe_events"]:
            res.failures.append("companion not lost in the loop (no loss or no PX4 failsafe in the log)")
    else:
        fast = {f.seed: f for f in res.flights}
        sd = float(np.std([f.v_eff_m_s for f in res.flights], ddof=1)) if len(res.flights) > 1 else math.nan
        res.agreement = agreement([fast[r["seed"]].v_eff_m_s for r in runs], [r["v_eff"] for r in runs],
                                  sum(fast[r["seed"]].collisions for r in runs),
                                  sum(r["collisions"] for r in runs),
                                  sum(fast[r["seed"]].vehicle_hours for r in runs), profile, sd)
        loop["agreement"] = {"criteria": [c.to_dict() for c in res.agreement],
                             "v_eff_diff_per_seed_m_s": [r["v_eff"] - fast[r["seed"]].v_eff_m_s
                                                         for r in runs]}
    res.loop = loop
    res.rejudge()


def _brief(r: dict) -> dict:
    keys = ("seed", "log_file", "error", "v_eff", "collisions", "min_separation", "wall_s", "sim_s",
            "t0_s", "losses", "clock")
    return {k: r[k] for k in keys if k in r}

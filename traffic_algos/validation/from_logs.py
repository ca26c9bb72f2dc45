"""Judge flights already flown: MCAP logs (of `uavtraffic run`, `sim --log`, or any log with
the fleet-state channel and a run configuration) against a flight profile's acceptance
criteria, with the same statistics as the fast-path cases.

Each log stands for the one case of the profile whose conditions it flew: the nominal
case, unless the log records conditions of another (density ±50 %, delay ×2, GPS noise
or wind ×2, a companion lost).  Conditions a log does not record (noise in logs written
before they were) are taken as the profile's nominal ones, and the report says so.  A log
that matches no case of the profile is refused.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from logs.info import metrics_from_log
from logs.metrics import effective_velocity
from logs.reader import RunLog, read_run
from traffic_algos.validation.profile import Profile
from traffic_algos.validation.validate import (LOST_AGENT, SEP_BINS_M, SERIES_DT_S, CaseResult,
                                               CaseSpec, Flight, case_specs, judge)

REL_TOL = 0.02          # conditions within 2 % are the same
LENGTH_TOL = 0.10       # a flight within 10 % of the profile's length stands for it


def _close(a: float, b: float, tol: float = REL_TOL) -> bool:
    return abs(a - b) <= tol * max(abs(a), abs(b), 1e-12)


def conditions_of(config: dict) -> tuple[dict, list[str]]:
    """The flown conditions a log's configuration records (run or sim layout) and the
    names of those it does not."""
    c: dict = {}
    radio, veh, cond = config.get("radio") or {}, config.get("vehicle") or {}, config.get("conditions") or {}
    for key, sources in (("t_del_s", (config, radio)), ("r_c_m", (cond, radio)),
                         ("loss_ratio", (cond, radio)), ("loss_distance_m", (cond, radio)),
                         ("gps_xy_m2_s2", (cond,)), ("wind_xy_m2_s3", (cond,))):
        for src in sources:
            if key in src:
                c[key] = float(src[key])
                break
    if "sigma_gps_xy_m2_s2" in veh:
        c["gps_xy_m2_s2"] = float(veh["sigma_gps_xy_m2_s2"])
    if "sigma_outer_xy_m2_s3" in veh:
        c["wind_xy_m2_s3"] = float(veh["sigma_outer_xy_m2_s3"])
    faults = cond.get("faults") if "faults" in cond else None
    if "vehicle" in config:                        # the fast path's layout records every fault
        ff = config.get("faults") or {}
        faults = {str(a): t for a, t in (ff.get("lost_at_s") or [])}
        c["extra_loss"] = float(ff.get("extra_loss", 0.0))
    if faults is not None:
        c["faults"] = faults
    missing = [k for k in ("t_del_s", "gps_xy_m2_s2", "wind_xy_m2_s3", "faults") if k not in c]
    return c, missing


def case_of(profile: Profile, run: RunLog, name: str) -> tuple[CaseSpec, list[str]]:
    """The profile's case this log stands for, and the conditions taken as nominal
    (ValueError naming the first mismatch when it stands for none)."""
    cfg = run.config
    where = f"log {name} cannot stand for a case of profile {profile.name!r}"
    for key in ("scenario", "dim", "n", "mfp_m", "v0_m_s"):
        if key not in cfg:
            raise ValueError(f"{where}: its configuration does not record {key}")
    if cfg["scenario"] not in profile.scenarios:
        raise ValueError(f"{where}: scenario {cfg['scenario']} is not among {', '.join(profile.scenarios)}")
    if int(cfg["dim"]) != profile.dim or int(cfg["n"]) != profile.n:
        raise ValueError(f"{where}: it flew {cfg['n']} vehicles in {cfg['dim']}D, the profile "
                         f"{profile.n} in {profile.dim}D")
    if profile.algo != "any" and cfg.get("algo") != profile.algo:
        raise ValueError(f"{where}: it flew {cfg.get('algo')}, the profile is for {profile.algo}")
    if profile.v0_m_s is not None and not _close(float(cfg["v0_m_s"]), profile.v0_m_s):
        raise ValueError(f"{where}: v0 {cfg['v0_m_s']:g} m/s, the profile's {profile.v0_m_s:g}")
    if "r_target_m" in cfg and not _close(float(cfg["r_target_m"]), profile.r_target_m):
        raise ValueError(f"{where}: r_target {cfg['r_target_m']:g} m, the profile's {profile.r_target_m:g}")
    length = float(cfg.get("scenario_duration_s", cfg.get("duration_s", run.duration_s)))
    if not _close(length, profile.flight_s, LENGTH_TOL):
        raise ValueError(f"{where}: it flew {length:g} s, the profile's flights {profile.flight_s:g} s")
    cond, missing = conditions_of(cfg)
    for key, mine in (("r_c_m", profile.r_c_m), ("loss_ratio", profile.loss_ratio),
                      ("loss_distance_m", profile.loss_distance_m)):
        if key in cond and not _close(cond[key], mine):
            raise ValueError(f"{where}: {key} {cond[key]:g}, the profile's {mine:g}")
    off = []                                       # conditions that differ from nominal
    ratio = float(cfg["mfp_m"]) / profile.mfp_for()
    dim = profile.dim
    for case, factor in (("density_plus_50", 1.5), ("density_minus_50", 0.5)):
        if _close(ratio, factor ** (-1.0 / dim)):
            off.append(case)
    if not off and not _close(ratio, 1.0):
        raise ValueError(f"{where}: MFP {cfg['mfp_m']:g} m is neither the profile's "
                         f"{profile.mfp_for():g} m nor its density ±50 %")
    for key, mine, factor, case in (("t_del_s", profile.t_del_s, 2.0, "delay_x2"),
                                    ("gps_xy_m2_s2", profile.gps_xy_m2_s2, 4.0, "gps_noise_x2"),
                                    ("wind_xy_m2_s3", profile.wind_xy_m2_s3, 4.0, "wind_x2")):
        if key not in cond or _close(cond[key], mine):
            continue
        if _close(cond[key], factor * mine):
            off.append(case)
        else:
            raise ValueError(f"{where}: {key} {cond[key]:g}, neither the profile's {mine:g} nor ×{factor:g}")
    if cond.get("extra_loss"):
        if not _close(cond["extra_loss"], 0.2):
            raise ValueError(f"{where}: extra packet loss {cond['extra_loss']:g}, the profile's case 0.2")
        off.append("loss_plus_20")
    if cond.get("faults"):
        if list(cond["faults"]) != [str(LOST_AGENT)]:
            raise ValueError(f"{where}: it lost companions {', '.join(cond['faults'])}; the profile's "
                             f"case loses agent {LOST_AGENT}'s")
        off.append("companion_lost")
    if len(off) > 1:
        raise ValueError(f"{where}: it differs from nominal in {' and '.join(off)}; a case changes one")
    key = off[0] if off else "nominal"
    spec = next(s for s in case_specs(profile) if s.case == key
                and (s.scenario in ("", cfg["scenario"])))
    return spec, missing


def flight_from_log(run: RunLog, spec: CaseSpec, seed: int) -> Flight:
    """The figures validation judges, computed from a flown log's fleet state."""

    m = metrics_from_log(run)
    cfg = run.config
    t0 = float(cfg.get("t0_s", 0.0))
    t_start = t0 + float(cfg.get("transient_s", 30.0)) - 1e-9
    n = run.n_vehicles
    coop = np.ones(n, dtype=bool)
    coop[[a for a in spec.special if a < n]] = False
    flying = run.times_s >= t0
    last = run.tgt_last_ned_m[flying]
    first = last[0]
    moved = np.any(np.nan_to_num(last, nan=1e30) != np.nan_to_num(first, nan=1e30), axis=(0, 2))
    v = effective_velocity(run.pos_ned_m[:, coop], run.vel_ned_m_s[:, coop],
                           run.tgt_last_ned_m[:, coop], run.tgt_next_ned_m[:, coop])
    v = np.nan_to_num(v.mean(axis=1))
    win = run.times_s >= t_start
    rel = run.times_s - t0
    n_bins = int(math.ceil(max(rel[-1], SERIES_DT_S) / SERIES_DT_S))
    bins = np.clip(np.floor(rel / SERIES_DT_S).astype(np.int64), 0, n_bins - 1)
    series = np.full(n_bins, np.nan)
    sums = np.bincount(bins[win], weights=v[win], minlength=n_bins)
    cnt = np.bincount(bins[win], minlength=n_bins)
    series[cnt > 0] = sums[cnt > 0] / cnt[cnt > 0]
    hist = np.zeros(SEP_BINS_M.size, dtype=np.int64)
    next_t = -math.inf
    for t in np.flatnonzero(win):                  # nearest-neighbour distances, 1 Hz
        if run.times_s[t] < next_t:
            continue
        next_t = run.times_s[t] + 1.0 - 1e-6
        p = run.pos_ned_m[t]
        d2 = np.sum((p[coop, None, :] - p[None, :, :]) ** 2, axis=2)
        d2[np.arange(d2.shape[0]), np.flatnonzero(coop)] = np.inf
        nn = np.sqrt(d2.min(axis=1))
        hist += np.bincount(np.minimum((nn / 0.5).astype(np.int64), SEP_BINS_M.size - 1),
                            minlength=SEP_BINS_M.size)
    return Flight(seed=seed, collisions=m.collisions, min_separation_m=m.min_separation,
                  v_eff_m_s=float(v[win].mean()) if win.any() else math.nan,
                  jammed=int(np.sum(~moved & coop)), cooperative=int(coop.sum()),
                  vehicle_hours=n * m.window_s / 3600.0, v_eff_series=tuple(float(x) for x in series),
                  sep_hist=tuple(int(x) for x in hist), wall_s=0.0)


def load_logs(profile: Profile, paths: list[str]) -> tuple[list[tuple[CaseSpec, Flight]], dict, set[str]]:
    """Read and match every log before anything is judged or written (ValueError or
    OSError, one line, on the first bad one): the (case, flight) pairs, the parameter set
    they flew, and the conditions some log did not record."""
    out, params, assumed = [], None, set()
    for path in paths:
        name = Path(path).name
        run = read_run(path)
        if run.n_vehicles < 2 or run.times_s.size < 2:
            raise ValueError(f"log {name}: too few vehicles or samples to judge")
        spec, missing = case_of(profile, run, name)
        p = run.config.get("params")
        if params is None:
            params = p
        elif p != params:
            raise ValueError(f"log {name} flew another parameter set than {Path(paths[0]).name}; "
                             "judge one set at a time")
        seed = int(run.config.get("seed", len(out)))
        out.append((spec, flight_from_log(run, spec, seed)))
        assumed.update(missing)
    return out, params or {}, assumed


def judge_logs(profile: Profile, matched: list[tuple[CaseSpec, Flight]]) -> list[CaseResult]:
    """One judged case per case the logs stand for, in the profile's case order."""
    results = []
    for spec in case_specs(profile):
        flights = [f for s, f in matched if s == spec]
        if flights:
            results.append(judge(spec, flights, profile))
    return results

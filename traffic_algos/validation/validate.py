"""Pre-flight validation on the fast path: the cases of a flight profile, flown over K
seeds through the shared parallel evaluator, judged with confidence bounds.

Every profile gets the same cases (per scenario): the nominal conditions; density +50 %
and −50 % (the arena shrunk or grown at the same N); the radio delay ×2; GPS noise ×2 and
wind (outer noise) ×2 — twice the error's standard deviation, so the noise strength ×4;
20 % extra packet loss (independent of distance); one companion lost mid-flight (its
vehicle holds, PX4 Hold); and non-cooperative traffic (a few vehicles added that fly
straight lines across the arena, heard by all, reacting to nobody).  All cases fly the
same seeds.  The in-the-loop part (the MAVLink runs) is autopilot_bridge's.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Callable

import numpy as np

from logs.metrics import R_COLL_M, TRANSIENT_S, effective_velocity
from sitl.radio import RadioParams
from sitl.world import VehicleParams
from traffic_algos.algorithms.params import AlgoParams
from traffic_algos.sim.fastpath import SimConfig, run_sim
from traffic_algos.sim.faults import FleetFaults
from traffic_algos.sim.scenarios import Scenario, initial_positions
from traffic_algos.validation import verdict as vd
from traffic_algos.validation.profile import Profile

CASES = (("nominal", "nominal"), ("density_plus_50", "density +50 %"),
         ("density_minus_50", "density −50 %"), ("delay_x2", "delay ×2"),
         ("gps_noise_x2", "GPS noise ×2"), ("wind_x2", "wind ×2"),
         ("loss_plus_20", "+20 % packet loss"), ("companion_lost", "companion lost"),
         ("non_cooperative", "non-cooperative traffic"))
LOST_AGENT = 0                   # the agent whose companion dies (placement is random anyway)
SEP_BINS_M = np.arange(0.0, 40.5, 0.5)   # nearest-neighbour distance histogram (last bin: ≥ 40 m)
SEP_CAP_M = 4.0 * R_COLL_M     # minimum separations are exact below this (logs.metrics)
SERIES_DT_S = 1.0                # v_eff time series resolution
LOOP_F_S_HZ = 5.0                # the companions' control rate in the loop
MIN_WINDOW_S = 10.0              # shortest statistics window a profile may ask for


@dataclass(frozen=True)
class CaseSpec:
    """One case of one scenario: what its flights are."""

    case: str
    label: str
    scenario: str
    special: tuple[int, ...] = ()      # agents that do not fly the algorithm

    @property
    def key(self) -> str:
        return self.case if self.scenario == "" else f"{self.case}[{self.scenario}]"


@dataclass(frozen=True)
class Flight:
    """The figures of one fast-path flight that validation judges and plots."""

    seed: int
    collisions: int
    min_separation_m: float       # inf: no pair ever within 12 m
    v_eff_m_s: float              # cooperative vehicles, statistics window
    jammed: int                   # cooperative vehicles that reached no target
    cooperative: int
    vehicle_hours: float          # all vehicles × statistics window
    v_eff_series: tuple[float, ...]   # per SERIES_DT_S from t = 0 (NaN before the window)
    sep_hist: tuple[int, ...]     # nearest-neighbour distances of cooperative vehicles, 1 Hz
    wall_s: float


@dataclass
class CaseResult:
    spec: CaseSpec
    flights: list[Flight]
    criteria: list[vd.Criterion]
    verdict: str
    seeds_needed: int | None
    failures: list[str] = field(default_factory=list)    # from outside the criteria
    loop: dict | None = None                              # the in-the-loop evidence
    agreement: list[vd.Criterion] = field(default_factory=list)   # fast path vs loop

    @property
    def all_criteria(self) -> list[vd.Criterion]:
        return self.criteria + self.agreement

    def rejudge(self) -> None:
        self.verdict, self.seeds_needed = vd.combine(self.all_criteria, self.failures)


def case_specs(profile: Profile) -> list[CaseSpec]:
    """Every case of the profile, scenario by scenario."""
    many = len(profile.scenarios) > 1
    out = []
    for sc in profile.scenarios:
        for case, label in CASES:
            special: tuple[int, ...] = ()
            if case == "companion_lost":
                special = (LOST_AGENT,)
            elif case == "non_cooperative":
                special = tuple(range(profile.n, profile.n + profile.non_cooperative))
            out.append(CaseSpec(case, label, sc if many else "", special))
    return out


def effective_params(profile: Profile, params: AlgoParams) -> AlgoParams:
    """The parameter set flown: the profile's v0 if it gives one."""
    return params if profile.v0_m_s is None else replace(params, v0_m_s=float(profile.v0_m_s))


def nominal_parts(profile: Profile, scenario: str) -> tuple[Scenario, RadioParams, VehicleParams]:
    sc = Scenario(name=scenario or profile.scenarios[0], dim=profile.dim, n=profile.n,
                  mfp_m=profile.mfp_for(), r_target_m=profile.r_target_m)
    radio = RadioParams(t_del_s=profile.t_del_s, r_c_m=profile.r_c_m, loss_ratio=profile.loss_ratio,
                        loss_distance_m=profile.loss_distance_m, f_s_hz=profile.f_s_hz)
    veh = VehicleParams(f_s_hz=profile.f_s_hz, sigma_gps_xy_m2_s2=profile.gps_xy_m2_s2,
                        sigma_outer_xy_m2_s3=profile.wind_xy_m2_s3)
    return sc, radio, veh


def case_config(profile: Profile, params: AlgoParams, spec: CaseSpec, seed: int) -> SimConfig:
    """The fast-path configuration of one flight of one case."""
    sc, radio, veh = nominal_parts(profile, spec.scenario)
    faults = None
    c = spec.case
    if c in ("density_plus_50", "density_minus_50"):
        factor = 1.5 if c == "density_plus_50" else 0.5      # vehicles per area (volume)
        sc = replace(sc, mfp_m=sc.mfp_m / factor ** (1.0 / sc.dim))
    elif c == "delay_x2":
        radio = replace(radio, t_del_s=2.0 * radio.t_del_s)
    elif c == "gps_noise_x2":
        veh = replace(veh, sigma_gps_xy_m2_s2=4.0 * veh.sigma_gps_xy_m2_s2)
    elif c == "wind_x2":
        veh = replace(veh, sigma_outer_xy_m2_s3=4.0 * veh.sigma_outer_xy_m2_s3)
    elif c == "loss_plus_20":
        faults = FleetFaults(extra_loss=0.2)
    elif c == "companion_lost":
        faults = FleetFaults(lost_at_s=((LOST_AGENT, profile.companion_lost_at_s),),
                             lost_visible=profile.lost_vehicle_visible)
    elif c == "non_cooperative":
        n = sc.n + profile.non_cooperative
        sc = replace(sc, n=n, mfp_m=sc.arena_m / n ** (1.0 / sc.dim))   # same arena
        faults = FleetFaults(non_cooperative=spec.special)
    return SimConfig(scenario=sc, params=effective_params(profile, params),
                     duration_s=profile.flight_s, seed=seed, vehicle=veh, radio=radio, faults=faults)


def fly(task: tuple[SimConfig, tuple[int, ...]]) -> Flight:
    """One flight on the fast path with the figures validation needs (top-level and
    picklable: what the evaluator's workers run)."""
    cfg, special = task
    n = cfg.scenario.n
    coop = np.ones(n, dtype=bool)
    coop[list(special)] = False
    t_start = cfg.transient_s - 1e-9
    veff_t: list[np.ndarray] = []
    veff_v: list[np.ndarray] = []
    hist = np.zeros(SEP_BINS_M.size, dtype=np.int64)
    first_last: list[np.ndarray] = []
    moved = np.zeros(n, dtype=bool)
    every = max(1, int(round(cfg.sample_rate_hz)))        # 1 Hz for the distances

    def on_samples(smp, _events) -> None:
        if smp.times_s.size == 0:
            return
        if not first_last:
            first_last.append(smp.tgt_last_ned_m[0].copy())
        moved[:] |= np.any(smp.tgt_last_ned_m != first_last[0], axis=(0, 2))
        v = effective_velocity(smp.pos_ned_m[:, coop], smp.vel_ned_m_s[:, coop],
                               smp.tgt_last_ned_m[:, coop], smp.tgt_next_ned_m[:, coop])
        veff_t.append(smp.times_s)
        veff_v.append(v.mean(axis=1))
        k = np.flatnonzero((np.round(smp.times_s * cfg.sample_rate_hz).astype(np.int64) % every == 0)
                           & (smp.times_s >= t_start))
        for t in k:
            p = smp.pos_ned_m[t]
            d2 = np.sum((p[coop, None, :] - p[None, :, :]) ** 2, axis=2)
            d2[np.arange(d2.shape[0]), np.flatnonzero(coop)] = np.inf
            nn = np.sqrt(d2.min(axis=1))
            hist[:] += np.bincount(np.minimum((nn / 0.5).astype(np.int64), SEP_BINS_M.size - 1),
                                   minlength=SEP_BINS_M.size)

    res = run_sim(cfg, on_samples=on_samples)
    times = np.concatenate(veff_t)
    vals = np.concatenate(veff_v)
    win = times >= t_start
    bins = np.floor(times / SERIES_DT_S).astype(np.int64)
    n_bins = int(math.ceil(cfg.length_s / SERIES_DT_S))
    series = np.full(n_bins, np.nan)
    sums = np.bincount(bins[win], weights=vals[win], minlength=n_bins)[:n_bins]
    cnt = np.bincount(bins[win], minlength=n_bins)[:n_bins]
    series[cnt > 0] = sums[cnt > 0] / cnt[cnt > 0]
    m = res.metrics
    return Flight(seed=cfg.seed, collisions=m.collisions, min_separation_m=m.min_separation,
                  v_eff_m_s=math.fsum(vals[win]) / max(1, int(win.sum())),
                  jammed=int(np.sum(~moved & coop)), cooperative=int(coop.sum()),
                  vehicle_hours=n * m.window_s / 3600.0,
                  v_eff_series=tuple(float(x) for x in series),
                  sep_hist=tuple(int(x) for x in hist), wall_s=res.wall_s)


def judge(spec: CaseSpec, flights: list[Flight], profile: Profile) -> CaseResult:
    """The criteria and verdict of one case from its flights."""
    conf = profile.confidence
    k = len(flights)
    crit = [
        vd.collision_rate(sum(f.collisions for f in flights), sum(f.vehicle_hours for f in flights),
                          k, profile.max_collisions_per_flight_hour, conf),
        vd.separation_tail(np.array([f.min_separation_m for f in flights]), profile.min_separation_m,
                           profile.max_share_below_min_separation, conf),
        vd.mean_at_least(np.array([f.v_eff_m_s for f in flights]), profile.min_v_eff_m_s, conf,
                         "v_eff", "m/s"),
        vd.share_at_most(sum(f.jammed for f in flights), sum(f.cooperative for f in flights), k,
                         profile.max_jammed_share, conf, "jammed share"),
    ]
    verdict, need = vd.combine(crit, [])
    return CaseResult(spec, flights, crit, verdict, need)


def check_profile(profile: Profile, params: AlgoParams) -> None:
    """Refuse (ValueError, one line) a profile the fast path or the loop cannot fly, before
    anything flies: the loop's control rate, every case's configuration and initial
    placement, and thresholds no flight could be judged against (the loop's fleet limit
    is the range of ``fleet.n``)."""

    where = f"profile {profile.name!r}"
    if profile.f_s_hz != LOOP_F_S_HZ:
        raise ValueError(f"{where}: radio.f_s_hz = {profile.f_s_hz:g}: the in-the-loop flights run "
                         f"the companions at {LOOP_F_S_HZ:g} Hz; only {LOOP_F_S_HZ:g} is supported")
    if profile.flight_s - TRANSIENT_S < MIN_WINDOW_S:
        raise ValueError(f"{where}: fleet.flight_s = {profile.flight_s:g} leaves "
                         f"{profile.flight_s - TRANSIENT_S:g} s after the {TRANSIENT_S:g} s transient; "
                         f"statistics need at least {MIN_WINDOW_S:g} s")
    if profile.min_separation_m >= SEP_CAP_M:
        raise ValueError(f"{where}: acceptance.min_separation_m = {profile.min_separation_m:g}: minimum "
                         f"separations are measured only below {SEP_CAP_M:g} m")
    if profile.min_separation_m <= 0:
        raise ValueError(f"{where}: acceptance.min_separation_m = 0: no flight can fall below it; "
                         "give a distance > 0")
    for key in ("max_share_below_min_separation", "max_jammed_share"):
        if getattr(profile, key) == 0:
            raise ValueError(f"{where}: acceptance.{key} = 0 can never PASS (the upper bound of a "
                             "share from finitely many flights is above 0)")
    v0 = effective_params(profile, params).v0_m_s
    if profile.min_v_eff_m_s > v0:
        raise ValueError(f"{where}: acceptance.min_v_eff_m_s = {profile.min_v_eff_m_s:g} exceeds the "
                         f"cruise speed v0 = {v0:g} m/s; v_eff cannot")
    if profile.first_seed + profile.seeds > 2**31:
        raise ValueError(f"{where}: runs.first_seed + runs.seeds exceeds 2^31")
    flown = effective_params(profile, params)
    for spec in case_specs(profile):
        try:
            cfg = case_config(profile, flown, spec, profile.first_seed)
            initial_positions(cfg.scenario, np.random.default_rng(profile.first_seed))
        except ValueError as exc:
            raise ValueError(f"{where}: case {spec.key} cannot fly on the fast path: {exc}") from None


def attainable(profile: Profile) -> list[str]:
    """Notes on criteria no case can PASS at the profile's seed count even with a perfect
    record (flying is still allowed: INCONCLUSIVE says how many seeds would decide)."""
    k, conf = profile.seeds, profile.confidence
    notes = []
    best = vd._cp(0, k, conf)[1]
    if best > profile.max_share_below_min_separation:
        need = vd._search(lambda n: vd._cp(0, n, conf)[1] <= profile.max_share_below_min_separation)
        notes.append(f"with {k} seeds the minimum separation cannot PASS (0 of {k} flights below "
                     f"gives a bound of {100 * best:.3g} %, allowed "
                     f"{100 * profile.max_share_below_min_separation:g} %); {need} seeds could")
    hours = k * profile.n * (profile.flight_s - TRANSIENT_S) / 3600.0
    best = vd.poisson_bounds(0, conf)[1] / hours
    if best > profile.max_collisions_per_flight_hour:
        notes.append(f"with {k} seeds the collision rate cannot PASS (0 collisions gives a bound of "
                     f"{best:.3g} per flight-hour, allowed {profile.max_collisions_per_flight_hour:g})")
    return notes


def seeds_of(profile: Profile, k: int | None = None) -> list[int]:
    k = profile.seeds if k is None else k
    return list(range(profile.first_seed, profile.first_seed + k))


def run_fast_cases(profile: Profile, params: AlgoParams, evaluator, seeds: list[int],
                   progress: Callable[[str, int, int], None] | None = None,
                   specs: list[CaseSpec] | None = None) -> list[CaseResult]:
    """Every case on the fast path: one evaluator map per case (K flights in parallel)."""
    out = []
    for spec in specs or case_specs(profile):
        tasks = [(case_config(profile, params, spec, s), spec.special) for s in seeds]
        cb = (lambda done, key=spec.key: progress(key, done, len(tasks))) if progress else None
        flights = evaluator.map(fly, tasks, progress=cb)
        out.append(judge(spec, flights, profile))
    return out



"""What `companions`, `run` and `sitl` build from their flags: the run's settings as one
:class:`~sitl.runspec.RunSpec` (and back, for ``--config FILE``), the fleet plan, the agents
and faults (one module below the commands, so none imports another)."""
from __future__ import annotations

import argparse
from typing import Any

from autopilot_bridge.runner import EXIT_CONTROLLER_FAILED, FleetPlan  # noqa: F401  (re-exported)
from logs.mavframe import parse_signing_key
from sitl.radio import RadioParams
from sitl.runspec import ClockSpec, FleetSpec, PortSpec, RadioSpec, RunSpec, WorldSpec
from sitl.world import VehicleParams
from uavtraffic.commands.argtypes import UsageError, nonneg_float, positive_float, usage_errors
from uavtraffic.commands.sitl import parse_home


def parse_agents(text: str | None, n: int) -> list[int]:
    """'0-9,12' → [0..9, 12]; None → all n agents."""
    if text is None:
        return list(range(n))
    out: list[int] = []
    try:
        for part in text.split(","):
            a, _, b = part.partition("-")
            out.extend(range(int(a), int(b or a) + 1))
    except ValueError:
        raise UsageError(f"bad --agents {text!r}: expected e.g. 0-9,12") from None
    if not out or len(set(out)) != len(out):
        raise UsageError(f"bad --agents {text!r}: empty or repeated")
    return out


def parse_faults(items: list[str] | None) -> dict[int, float]:
    """--fault AGENT@T_S (repeatable) → {agent: vehicle time}."""
    out = {}
    for it in items or []:
        a, _, t = it.partition("@")
        try:
            out[int(a)] = float(t)
        except ValueError:
            raise UsageError(f"bad --fault {it!r}: expected AGENT@SECONDS") from None
    return out


@usage_errors()
def plan_from_args(args: argparse.Namespace) -> FleetPlan:
    """The fleet plan of `companions`' flags (the same rule as `run`'s spec)."""
    return FleetPlan.from_spec(spec_from_args(args))


@usage_errors()
def spec_from_args(args: argparse.Namespace) -> RunSpec:
    """The run's settings from `run`'s (or `companions`') parsed flags: built once, here."""
    get = lambda name, default=None: getattr(args, name, default)   # noqa: E731
    world = WorldSpec(scenario=args.scenario, dim=args.dim, n=args.n, mfp_m=args.mfp,
                      r_target_m=args.r_target, seed=args.seed, duration_s=args.duration,
                      start_s=args.start_s, home_lat_deg_lon_deg_alt_m=_home(args.home),
                      gps_xy_m2_s2=get("gps_noise", WorldSpec.gps_xy_m2_s2),
                      wind_xy_m2_s3=get("wind_noise", WorldSpec.wind_xy_m2_s3))
    radio = RadioSpec(t_del_s=get("t_del", RadioSpec.t_del_s), r_c_m=get("r_c", RadioSpec.r_c_m),
                      loss_ratio=get("loss_ratio", RadioSpec.loss_ratio),
                      loss_distance_m=get("loss_distance", RadioSpec.loss_distance_m),
                      batch=get("radio_batch", True))
    if args.signing_key is not None:
        parse_signing_key(args.signing_key)              # a bad key: one line, exit 2
    fleet = FleetSpec(flavour=get("flavour", "px4"), companion_procs=get("companion_procs", 1),
                      faults_agent_t_s=tuple(parse_faults(args.fault).items()),
                      signing_key_hex=args.signing_key)
    speed = None if args.lockstep else args.speed
    clock = ClockSpec(speed=speed, lockstep_timeout_s=get("lockstep_timeout", 2.0),
                      ready_timeout_s=get("ready_timeout", 60.0))
    ports = PortSpec(base_port=get("base_port", PortSpec.base_port), live_port=get("live"),
                     live_host=get("live_host", PortSpec.live_host), shards=get("shards", 1),
                     shard_hosts=tuple(get("shard_hosts") or ()), shard_port=get("shard_port"))
    return RunSpec(world=world, radio=radio, fleet=fleet, clock=clock, ports=ports,
                   algorithm=args.algo, paramset=args.params, log_path=get("log"))


def _home(home: tuple[float, float, float]) -> tuple[float, float, float]:
    """The home every process of a run shares: as the SITL and companions have always read
    it (9 significant digits, longitude wrapped), so runs fly as they did with flags."""
    return parse_home(",".join(f"{x:.9g}" for x in home))


def run_flags(spec: RunSpec) -> dict[str, Any]:
    """`run`'s flag values (argparse dests) of a spec: the inverse of :func:`spec_from_args`."""
    w, r, f, c, p = spec.world, spec.radio, spec.fleet, spec.clock, spec.ports
    return {**companion_flags(spec, with_ports=False), "duration": w.duration_s,
            "lockstep": c.lockstep, "speed": c.speed, "lockstep_timeout": c.lockstep_timeout_s,
            "ready_timeout": c.ready_timeout_s, "flavour": f.flavour, "log": spec.log_path,
            "base_port": p.base_port, "live": p.live_port, "live_host": p.live_host,
            "companion_procs": f.companion_procs, "radio_batch": r.batch, "t_del": r.t_del_s,
            "r_c": r.r_c_m, "loss_ratio": r.loss_ratio, "loss_distance": r.loss_distance_m,
            "gps_noise": w.gps_xy_m2_s2, "wind_noise": w.wind_xy_m2_s3, "shards": p.shards,
            "shard_hosts": list(p.shard_hosts) or None, "shard_port": p.shard_port}


def companion_flags(spec: RunSpec, with_ports: bool = True) -> dict[str, Any]:
    """`companions`' flag values of a spec (agent i on the port the layout rule gives; the
    companions fly until stopped, the SITL ends the run)."""
    w, c = spec.world, spec.clock
    out = {"n": w.n, "algo": spec.algorithm, "scenario": w.scenario, "dim": w.dim,
           "mfp": w.mfp_m, "r_target": w.r_target_m, "seed": w.seed, "params": spec.paramset,
           "home": w.home_lat_deg_lon_deg_alt_m, "start_s": w.start_s,
           "fault": [f"{a}@{t!r}" for a, t in spec.fleet.faults_agent_t_s] or None,
           "signing_key": spec.fleet.signing_key_hex}
    if with_ports:
        out.update(shards=spec.ports.shards,
                   connect_base=f"udpin:127.0.0.1:{spec.ports.remote_base(w.n)}",
                   connect_timeout=c.ready_timeout_s, lockstep=c.lockstep, speed=c.speed or 1.0)
    return out


def add_world_args(p: argparse.ArgumentParser) -> None:
    """Radio and noise conditions `run` hands to its SITL (defaults: the paper's)."""
    p.add_argument("--r-c", type=positive_float, default=RadioParams.r_c_m, help="radio range in m (default 80)")
    p.add_argument("--loss-ratio", type=nonneg_float, default=RadioParams.loss_ratio,
                   help="radio loss p = ratio·d²/d_loss² (default 0)")
    p.add_argument("--loss-distance", type=positive_float, default=RadioParams.loss_distance_m,
                   help="d_loss of the loss model in m (default 80)")
    p.add_argument("--gps-noise", type=nonneg_float, default=VehicleParams.sigma_gps_xy_m2_s2,
                   help="GPS noise strength in m²/s² (default 0.005)")
    p.add_argument("--wind-noise", type=nonneg_float, default=VehicleParams.sigma_outer_xy_m2_s3,
                   help="outer (wind) noise strength in m²/s³ (default 0.2)")

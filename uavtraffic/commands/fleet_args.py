"""What `companions` and `run` both build from their flags: the fleet plan, the agents and
faults, and the world flags `run` hands to its SITL (one module below both commands, so
neither imports the other)."""
from __future__ import annotations

import argparse

from autopilot_bridge.runner import FleetPlan
from uavtraffic.commands.argtypes import UsageError, nonneg_float, positive_float, usage_errors
from uavtraffic.commands.sim import scenario_and_params

EXIT_CONTROLLER_FAILED = 4   # `companions`: an agent's controller raised or returned NaN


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
    sc, params = scenario_and_params(args)
    return FleetPlan(sc, params, seed=args.seed, start_s=args.start_s, home=args.home)


def add_world_args(p: argparse.ArgumentParser) -> None:
    """Radio and noise conditions `run` hands to its SITL (defaults: the paper's)."""
    from sitl.radio import RadioParams
    from sitl.world import VehicleParams

    p.add_argument("--r-c", type=positive_float, default=RadioParams.r_c_m, help="radio range in m (default 80)")
    p.add_argument("--loss-ratio", type=nonneg_float, default=RadioParams.loss_ratio,
                   help="radio loss p = ratio·d²/d_loss² (default 0)")
    p.add_argument("--loss-distance", type=positive_float, default=RadioParams.loss_distance_m,
                   help="d_loss of the loss model in m (default 80)")
    p.add_argument("--gps-noise", type=nonneg_float, default=VehicleParams.sigma_gps_xy_m2_s2,
                   help="GPS noise strength in m²/s² (default 0.005)")
    p.add_argument("--wind-noise", type=nonneg_float, default=VehicleParams.sigma_outer_xy_m2_s3,
                   help="outer (wind) noise strength in m²/s³ (default 0.2)")


def world_flags(args: argparse.Namespace) -> list[str]:
    """The SITL flags of :func:`add_world_args`."""
    return ["--r-c", f"{args.r_c!r}", "--loss-ratio", f"{args.loss_ratio!r}",
            "--loss-distance", f"{args.loss_distance!r}", "--gps-noise", f"{args.gps_noise!r}",
            "--wind-noise", f"{args.wind_noise!r}"]

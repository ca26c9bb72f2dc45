"""``uavtraffic companions`` (many companions, one process) and ``uavtraffic run`` (SITL +
companions as subprocesses, metrics from the SITL's log)."""
from __future__ import annotations

import argparse
import gc
import json
import os
import sys

from autopilot_bridge.orchestrate import run_job
from autopilot_bridge.runner import (Runner, build_companions, install_signal_handlers,
                                     report_failure)
from logs.geo import DEFAULT_HOME
from logs.paths import output_file
from logs.mavframe import parse_signing_key
from traffic_algos.sim.scenarios import SCENARIOS
from sitl.shard_wire import shard_ranges
from uavtraffic.commands.algorithms import add_algo_arg
from uavtraffic.commands.argtypes import (UsageError, add_config_arg, add_live_args, int_at_least,
                                          nonneg_float, port_number, positive_float, usage_errors)
from uavtraffic.commands.fleet_args import (EXIT_CONTROLLER_FAILED, add_world_args,
                                            companion_flags, parse_agents, parse_faults,
                                            plan_from_args, run_flags, spec_from_args)
from uavtraffic.commands.sim import (add_r_target_arg, add_scenario_args, check_duration,
                                     positive_int, progress_bar)
from uavtraffic.commands.sitl import (add_shard_args, allow_negative_values, check_shard,
                                      parse_home)


def cmd_companions(args: argparse.Namespace) -> int:
    if args.n is None:                        # as argparse words it: --config may give it
        raise UsageError("the following arguments are required: --n")
    plan = plan_from_args(args)
    agents = parse_agents(args.agents, plan.scenario.n)
    if args.shard is not None:               # the agents of one SITL shard's vehicles
        if args.agents is not None:
            raise UsageError("give --agents or --shard, not both")
        with usage_errors():
            ranges = shard_ranges(plan.scenario.n, args.shards)
        agents = list(ranges[check_shard(args.shard, args.shards)])
    end_s = None if args.duration is None else plan.start_time_s() + args.duration
    with usage_errors():                      # a bad key or connection string
        comps = build_companions(plan, agents, args.connect_base, end_s=end_s,
                                 speed=None if args.lockstep else args.speed,
                                 connect_timeout_s=args.connect_timeout,
                                 signing_key=parse_signing_key(args.signing_key),
                                 land_at_end=end_s is not None, faults=parse_faults(args.fault),
                                 give_up_s=args.link_timeout)
    gc.freeze()                               # long-lived setup objects: out of the collector's way
    runner = Runner(comps)

    def on_fail(c) -> None:
        report_failure(c)
        if args.strict_setup and c.failed_in_setup:   # a held lockstep clock would wait forever
            runner.stop()
            runner.setup_failed = True
        if c.controller_failed:                       # the algorithm broke: the run ends
            runner.stop()
            runner.controller_failed = True
    runner.setup_failed = runner.controller_failed = False
    runner.on_fail = on_fail
    install_signal_handlers(runner)
    if args.ready_file:                       # sockets are bound: the SITL may start
        output_file(args.ready_file, "--ready-file")
        with open(args.ready_file, "w") as fh:
            fh.write(json.dumps({"agents": agents}))
    prof = os.environ.get("UAVTRAFFIC_PROFILE")      # bench/mavlink_loop.py --profile
    try:
        if prof:
            import cProfile
            cProfile.runctx("runner.run()", globals(), {"runner": runner}, prof)
        else:
            runner.run()
    finally:
        runner.close()
    summ = runner.summary()
    summ["start_s"] = plan.start_time_s()
    summ["r_target_m"] = plan.scenario.r_target_m        # the capture rule these agents flew
    if args.json:
        print(json.dumps(summ), flush=True)
    else:
        print(f"uavtraffic companions: {summ['companions']} companions, {summ['ticks']} ticks, "
              f"late {100 * summ['late_fraction']:.2f} %, missed {summ['missed']}, "
              f"failed {len(summ['failed'])}, frames in {summ['frames_in']} out {summ['frames_out']}",
              file=sys.stderr)
    if runner.setup_failed:
        return 3
    if runner.controller_failed:
        return EXIT_CONTROLLER_FAILED
    return 1 if summ["failed"] else 0


def cmd_run(args: argparse.Namespace) -> int:
    check_duration(args)
    spec = spec_from_args(args)                     # the run's settings, built once, here
    if args.write_config:
        output_file(args.write_config, "--write-config")
        spec.write(args.write_config)
        return 0
    return run_job(spec, as_json=args.json, progress=None if args.json else progress_bar)


def _common(p: argparse.ArgumentParser) -> None:
    allow_negative_values(p)                 # --home -33.9,151.2,0 (as the SITL's)
    p.add_argument("--home", type=parse_home, default=DEFAULT_HOME,
                   help="LAT,LON,ALT of the shared NED origin (the SITL's --home)")
    p.add_argument("--start-s", type=nonneg_float, default=None,
                   help="vehicle time at which the scenario starts (default: derived from the "
                        "arena height, enough to take off and climb)")
    p.add_argument("--fault", action="append", metavar="AGENT@T",
                   help="fault injection: the companion of AGENT stops dead at vehicle time T")
    p.add_argument("--signing-key", default=None,
                   help="MAVLink 2 signing key (64 hex digits; on every link of a run)")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("companions", help="fly the traffic algorithm as offboard companions",
                       description="Host one companion per vehicle link in one process: connect, "
                       "arm, take off, offboard/GUIDED, then fly the scenario in vehicle time.")
    p.add_argument("--n", type=positive_int, default=None,
                   help="number of agents in the scenario (required unless --config)")
    add_algo_arg(p, "cv", fast_path=False)
    p.add_argument("--scenario", choices=SCENARIOS, default="random", help="default random")
    p.add_argument("--dim", type=int, choices=(2, 3), default=2, help="2 or 3 (default 2)")
    p.add_argument("--mfp", type=positive_float, default=25.0,
                   help="mean free path in m (default 25)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--params", metavar="SET", default=None,
                   help="parameter set, as for `run` (default: the scenario's shipped evolved "
                        "set, else the hand-tuned default)")
    add_r_target_arg(p)
    p.add_argument("--agents", default=None, help="which agents to host, e.g. 0-9,12 (default all)")
    p.add_argument("--shards", type=int_at_least(1), default=1,
                   help="with --shard: the SITL's --shards (default 1)")
    p.add_argument("--shard", type=int_at_least(0), default=None,
                   help="host the agents of SITL shard k's vehicles (as `run --shards` does)")
    p.add_argument("--connect-base", default="udpin:127.0.0.1:14540",
                   help="connection string of agent 0; agent i uses port + i (default "
                        "udpin:127.0.0.1:14540)")
    p.add_argument("--duration", type=positive_float, default=None,
                   help="scenario seconds to fly, then land (default: until stopped)")
    clock = p.add_mutually_exclusive_group()
    clock.add_argument("--speed", type=positive_float, default=1.0,
                       help="the SITL's vehicle/wall time ratio (for late-tick accounting)")
    clock.add_argument("--lockstep", action="store_true", help="the SITL runs in lockstep")
    p.add_argument("--connect-timeout", type=positive_float, default=10.0,
                   help="give up if no autopilot answers within S seconds (default 10)")
    p.add_argument("--link-timeout", type=positive_float, default=10.0,
                   help="give up if a flying autopilot is silent for S seconds (default 10)")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    p.add_argument("--ready-file", default=None, help="write this file once the links are open")
    p.add_argument("--strict-setup", action="store_true",
                   help="exit (status 3) as soon as any companion fails before flying")
    _common(p)
    add_config_arg(p, companion_flags)
    p.set_defaults(func=cmd_companions)

    p = sub.add_parser("run", help="the main job: SITL + companions over MAVLink, then metrics",
                       description="Start the SITL (which writes the run log) and the companions "
                       "as processes, fly the scenario over UDP on loopback, print the metrics.")
    add_scenario_args(p, default_n=20, fast_path=False)
    clock = p.add_mutually_exclusive_group()
    clock.add_argument("--speed", type=positive_float, default=None,
                       help="vehicle time runs K x wall time (default: lockstep)")
    clock.add_argument("--lockstep", action="store_true", help="lockstep clock (the default)")
    p.add_argument("--lockstep-timeout", type=positive_float, default=2.0,
                   help="wall seconds the SITL waits for a silent companion per tick (default 2)")
    p.add_argument("--flavour", choices=("px4", "ardupilot"), default="px4")
    p.add_argument("--log", metavar="FILE", default=None,
                   help="MCAP run log (default runs/<time>-<scenario>.mcap)")
    p.add_argument("--base-port", type=port_number, default=14580,
                   help="the SITL's --base-port (default 14580)")
    add_live_args(p)
    p.add_argument("--companion-procs", type=int_at_least(1), default=1,
                   help="companions processes per SITL shard (default 1)")
    add_shard_args(p, one_shard=False)
    p.add_argument("--radio-batch", action=argparse.BooleanOptionalAction, default=True,
                   help="the SITL packs radio relays with telemetry into shared datagrams "
                        "(default on; our companions parse several frames per datagram)")
    p.add_argument("--ready-timeout", type=positive_float, default=60.0,
                   help="seconds to wait for the SITL to bind its ports")
    add_world_args(p)
    _common(p)
    add_config_arg(p, run_flags)
    p.add_argument("--write-config", metavar="FILE", default=None,
                   help="write the run's settings as JSON to FILE (for --config) and exit "
                        "without flying")
    p.set_defaults(func=cmd_run)

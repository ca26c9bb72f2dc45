"""``uavtraffic sitl``: host N simulated PX4/ArduPilot autopilots (see sitl.server)."""
from __future__ import annotations

import argparse
import json
import math
import re
import signal
import socket
import sys
import time
from typing import Any

from logs.geo import DEFAULT_HOME, MAX_HOME_LAT_DEG
from logs.live import open_live
from logs.mavframe import parse_signing_key
from logs.paths import output_file
from sitl.config import is_loopback
from sitl.flavours import BEHAVIOUR_NAMES
from sitl.radio import RadioParams
from sitl.runspec import RunSpec
from sitl.server import ServerConfig, SitlServer, write_ready_file
from sitl.shard_wire import ShardError, shard_log
from sitl.world import VehicleParams
from uavtraffic.commands.argtypes import (UsageError, add_config_arg, add_live_args, int_at_least,
                                          nonneg_float, port_number, positive_float, usage_errors)


def parse_home(text: str) -> tuple[float, float, float]:
    """LAT,LON,ALT: |LAT| <= 89.9 (east has no finite scale at a pole), LON wrapped to
    [-180, 180), all finite."""
    try:
        lat, lon, alt = (float(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--home wants LAT,LON,ALT, got {text!r}") from None
    if not all(math.isfinite(x) for x in (lat, lon, alt)):
        raise argparse.ArgumentTypeError(f"--home must be finite, got {text!r}")
    if abs(lat) > MAX_HOME_LAT_DEG:
        raise argparse.ArgumentTypeError(f"latitude {lat:g} is outside ±{MAX_HOME_LAT_DEG:g}° "
                                         "(the local frame has no east scale at a pole)")
    return (lat, (lon + 180.0) % 360.0 - 180.0, alt)


# "-33.9,151.2,0" looks like an option to argparse (only "-1" or "-.5" pass as values)
_NEGATIVE_VALUE = re.compile(r"^-\.?\d[\d.,eE+-]*$")


def allow_negative_values(parser: argparse.ArgumentParser) -> None:
    """Let option values like ``--home -33.9,151.2,0`` parse (as ``--home=-33.9,…`` does);
    the parser has no option that looks like a negative number, so nothing is shadowed."""
    parser._negative_number_matcher = _NEGATIVE_VALUE


def _key(text: str) -> bytes:
    try:
        return parse_signing_key(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _host(text: str) -> str:
    """A host the links can send to: refused at start if it does not resolve (the sends
    would otherwise fail silently for the whole run)."""
    try:
        socket.getaddrinfo(text, None, socket.AF_INET, socket.SOCK_DGRAM)
    except socket.gaierror as exc:
        raise argparse.ArgumentTypeError(f"cannot resolve {text!r} ({exc.strerror})") from None
    return text


def sitl_flags(spec: RunSpec) -> dict[str, Any]:
    """`sitl`'s flag values of a spec (the vehicles' run length stays a flag: it depends on
    the parameter set, which the SITL does not read)."""
    w, r, c, p = spec.world, spec.radio, spec.clock, spec.ports
    key = spec.fleet.signing_key_hex
    return {"n": w.n, "flavour": spec.fleet.flavour, "lockstep": c.lockstep,
            "speed": c.speed or 1.0, "lockstep_timeout": c.lockstep_timeout_s,
            "base_port": p.base_port, "remote_base": p.remote_base(w.n),
            "home": w.home_lat_deg_lon_deg_alt_m, "seed": w.seed, "log": spec.log_path,
            "live": p.live_port, "live_host": p.live_host, "radio_batch": r.batch,
            "t_del": r.t_del_s, "r_c": r.r_c_m, "loss_ratio": r.loss_ratio,
            "loss_distance": r.loss_distance_m, "gps_noise": w.gps_xy_m2_s2,
            "wind_noise": w.wind_xy_m2_s3, "signing_key": parse_signing_key(key) if key else None,
            "shards": p.shards, "shard_hosts": list(p.shard_hosts) or None,
            "shard_port": p.shard_port}


def register(subparsers) -> None:
    p = subparsers.add_parser("sitl", help="run N simulated autopilots (MAVLink over UDP)",
                              description="Host N simulated PX4 or ArduPilot autopilots, each its "
                              "own MAVLink 2 system on its own UDP ports; the endpoint table is "
                              "printed at start.")
    allow_negative_values(p)
    p.add_argument("--n", type=int_at_least(1), default=1, help="number of vehicles (default 1)")
    p.add_argument("--flavour", choices=("px4", "ardupilot"), default="px4",
                   help="autopilot behaviour and MAVLink dialect to mimic (default px4)")
    clock = p.add_mutually_exclusive_group()
    clock.add_argument("--speed", type=positive_float, default=1.0,
                       help="vehicle time / wall time (default 1: real time)")
    clock.add_argument("--lockstep", action="store_true",
                       help="advance a control period only when controlled vehicles answered")
    p.add_argument("--lockstep-timeout", type=positive_float, default=2.0,
                   help="wall seconds a lockstep tick waits for silent vehicles (default 2)")
    p.add_argument("--lockstep-wait-all", action="store_true",
                   help="hold t=0 until every vehicle is under offboard control (reproducible starts)")
    p.add_argument("--period", type=positive_float, default=0.2,
                   help="control period T in s (default 0.2)")
    p.add_argument("--base-port", type=port_number, default=14580,
                   help="offboard bind P+i, offboard remote P-40+i, gcs bind P+3990+i, gcs remote P-30")
    p.add_argument("--remote-base", type=port_number, default=None,
                   help="offboard remote port of vehicle 0 (default P-40; needed for n > 40)")
    p.add_argument("--gcs-remote", type=port_number, default=None,
                   help="GCS remote port (default P-30)")
    p.add_argument("--home", type=parse_home, default=DEFAULT_HOME, help="LAT,LON,ALT of the NED origin (|LAT| <= 89.9, LON wrapped; "
                   "--home -33.9,151.2,0 and --home=-33.9,151.2,0 both work)")
    p.add_argument("--bind", default=None,
                   help="address to bind (default 127.0.0.1, or this shard's --shard-hosts "
                        "entry; any address off loopback needs --signing-key or --insecure)")
    p.add_argument("--insecure", action="store_true",
                   help="allow a non-loopback --bind without --signing-key (warns every start)")
    p.add_argument("--remote", type=_host, default="127.0.0.1",
                   help="host the links send to (default 127.0.0.1)")
    p.add_argument("--signing-key", type=_key, default=None, help="32-byte MAVLink 2 key (hex)")
    p.add_argument("--log", metavar="FILE", default=None,
                   help="write an MCAP run log (missing directories are created)")
    add_live_args(p)
    p.add_argument("--seed", type=int, default=0,
                   help="seed of the vehicle and radio noise (default 0)")
    p.add_argument("--spawn", default=None, help='JSON file {"pos_ned_m": [[n,e,d],...]}')
    p.add_argument("--spawn-grid", type=positive_float, default=5.0,
                   help="spacing of the default spawn grid in m (default 5)")
    p.add_argument("--duration", type=positive_float, default=None,
                   help="stop after S vehicle-seconds (default: until Ctrl-C)")
    p.add_argument("--ready-file", default=None, help="write endpoints JSON here once bound")
    p.add_argument("--no-gcs", action="store_true", help="do not open the GCS links")
    p.add_argument("--radio-batch", action=argparse.BooleanOptionalAction, default=True,
                   help="pack relayed radio frames with the tick's other frames into datagrams "
                        "of <= 1400 bytes (default on); --no-radio-batch sends one radio frame "
                        "per datagram")
    p.add_argument("--t-del", type=nonneg_float, default=RadioParams.t_del_s,
                   help=f"radio delay in s (default {RadioParams.t_del_s:g})")
    p.add_argument("--r-c", type=positive_float, default=RadioParams.r_c_m,
                   help=f"radio range in m (default {RadioParams.r_c_m:g})")
    p.add_argument("--loss-ratio", type=nonneg_float, default=RadioParams.loss_ratio,
                   help="radio loss probability at --loss-distance; p = ratio·d²/d_loss² "
                        f"(default {RadioParams.loss_ratio:g})")
    p.add_argument("--loss-distance", type=positive_float, default=RadioParams.loss_distance_m,
                   help=f"d_loss of the loss model in m (default {RadioParams.loss_distance_m:g})")
    p.add_argument("--gps-noise", type=nonneg_float, default=VehicleParams.sigma_gps_xy_m2_s2,
                   help="GPS noise strength (m²/s², horizontal; default "
                        f"{VehicleParams.sigma_gps_xy_m2_s2:g})")
    p.add_argument("--wind-noise", type=nonneg_float, default=VehicleParams.sigma_outer_xy_m2_s3,
                   help="outer (wind) noise strength on velocity (m²/s³, "
                        f"horizontal; default {VehicleParams.sigma_outer_xy_m2_s3:g})")
    p.add_argument("--summary", metavar="FILE", default=None,
                   help="write the run summary (counters) as JSON here")
    p.add_argument("--quiet", action="store_true", help="do not print the endpoint table")
    p.add_argument("--run-config", default=None, metavar="FILE",
                   help="JSON object merged into the log's configuration: v0_m_s, mfp_m "
                        "(and t0_s, the scenario start) let `uavtraffic metrics` read the log; "
                        "`uavtraffic run` passes its whole scenario this way")
    add_shard_args(p)
    add_config_arg(p, sitl_flags)
    p.set_defaults(func=main)


def add_shard_args(p: argparse.ArgumentParser, one_shard: bool = True) -> None:
    """The flags that split the world over SITL processes (sitl.shards)."""
    p.add_argument("--shards", type=int_at_least(1), default=1,
                   help="split the fleet over K SITL processes sharing one clock and one "
                        "radio (default 1)")
    if one_shard:
        p.add_argument("--shard", type=int_at_least(0), default=None,
                       help="run only shard k of --shards (one host of a multi-host world; "
                            "default: start all K here)")
    p.add_argument("--shard-hosts", type=_host_list, default=None, metavar="H0,H1,...",
                   help="address of each shard: its UDP ports and TCP link bind there "
                        "(default 127.0.0.1 for all)")
    p.add_argument("--shard-port", type=port_number, default=None,
                   help="TCP port of shard 0's link to the others; shard k uses +k "
                        "(default: the --base-port number)")
    if one_shard:
        p.add_argument("--shard-timeout", type=positive_float, default=10.0,
                       help="seconds to wait for another shard to join or answer (default 10)")


def check_shard(shard: int | None, shards: int) -> int:
    """``--shard k`` of ``--shards K`` (0 when not given): one line if it is not one."""
    if shard is None:
        return 0
    if shards == 1:
        raise UsageError(f"--shard {shard} needs --shards K (the SITL's shard count)")
    if shard >= shards:
        raise UsageError(f"--shard {shard}: give 0 to {shards - 1} (--shards {shards})")
    return shard


def _host_list(text: str) -> list[str]:
    return [_host(h.strip()) for h in text.split(",")]


def shard_addresses(n_shards: int, hosts: list[str] | None, port: int | None,
                    base_port: int) -> tuple[str, ...]:
    """HOST:PORT of every shard's TCP link."""
    if n_shards == 1:
        return ()
    hosts = hosts or ["127.0.0.1"] * n_shards
    if len(hosts) != n_shards:
        raise UsageError(f"--shard-hosts names {len(hosts)} hosts for --shards {n_shards}")
    first = base_port if port is None else port
    if first + n_shards - 1 > 65535:
        raise UsageError(f"--shard-port {first}: shard {n_shards - 1}'s port is beyond 65535")
    return tuple(f"{h}:{first + k}" for k, h in enumerate(hosts))


@usage_errors()
def build_config(args) -> ServerConfig:
    spawn = None
    if args.spawn:
        try:
            with open(args.spawn) as fh:
                spawn = json.load(fh)["pos_ned_m"]
        except (OSError, KeyError, TypeError, json.JSONDecodeError) as exc:
            raise UsageError(f"cannot read --spawn {args.spawn}: {exc}") from None
    radio = RadioParams(t_del_s=args.t_del, r_c_m=args.r_c, loss_ratio=args.loss_ratio,
                        loss_distance_m=args.loss_distance, f_s_hz=1.0 / args.period)
    vp = VehicleParams(f_s_hz=1.0 / args.period, sigma_gps_xy_m2_s2=args.gps_noise,
                       sigma_outer_xy_m2_s3=args.wind_noise)
    addresses = shard_addresses(args.shards, args.shard_hosts, args.shard_port, args.base_port)
    shard = check_shard(args.shard, args.shards)
    bind = args.bind or (addresses[shard].rpartition(":")[0] if addresses else "127.0.0.1")
    return ServerConfig(n=args.n, flavour=args.flavour, speed=args.speed, lockstep=args.lockstep,
                        lockstep_timeout_s=args.lockstep_timeout, period_s=args.period,
                        lockstep_wait_all=args.lockstep_wait_all,
                        base_port=args.base_port, remote_base=args.remote_base,
                        gcs_remote=args.gcs_remote, bind=bind, remote_host=args.remote,
                        home=args.home, signing_key=args.signing_key,
                        log=shard_log(args.log, shard),
                        seed=args.seed, spawn_ned_m=spawn, spawn_spacing_m=args.spawn_grid, duration_s=args.duration,
                        gcs=not args.no_gcs, insecure=args.insecure, vehicle=vp, radio=radio,
                        radio_batch=args.radio_batch, shards=args.shards, shard=shard,
                        shard_addresses=addresses, shard_timeout_s=args.shard_timeout)


def open_log(cfg: ServerConfig, run_config: dict | None = None, live=None):
    """The run log (or, with only ``live``, its channels served without a file), its
    configuration extended by what `uavtraffic run` flies."""
    if not cfg.log and live is None:
        return None
    from logs.mcap_log import RunLogWriter  # optional dependency chain (mcap, protobuf)
    conf = cfg.log_config()
    conf.update({"vehicle_params": conf.pop("vehicle"), "radio_params": conf.pop("radio")})
    conf.update(run_config or {})
    return RunLogWriter(cfg.log, conf, cfg.n, "sitl", mode_names=BEHAVIOUR_NAMES, live=live)


def _dropped(d: dict) -> str:
    """The isolation drop counters (sitl.isolation) in one phrase."""
    return (f"{d['input_datagrams']} datagrams ({d['input_bytes']} B), {d['radio']} radio "
            f"frames, {d['replies']} replies")


def main(args) -> int:
    for flag, path in (("--log", args.log), ("--summary", args.summary)):
        if path:
            output_file(path, flag)          # one rule for every output path (logs.paths)
    cfg = build_config(args)
    if cfg.log and cfg.log != args.log:      # shard k > 0 started by hand: its own file
        output_file(cfg.log, "--log")
    run_config = None
    if args.run_config:
        try:
            with open(args.run_config) as fh:
                run_config = dict(json.load(fh))
        except (OSError, TypeError, ValueError) as exc:
            raise UsageError(f"cannot read --run-config {args.run_config}: {exc}") from None
    if cfg.shards > 1 and args.shard is None:        # start every shard here, then watch them
        from uavtraffic.commands.sitl_shards import launch
        return launch(args, cfg)
    if cfg.insecure and cfg.signing_key is None and not is_loopback(cfg.bind):
        print(f"uavtraffic sitl: WARNING: --insecure: unsigned links bound to {cfg.bind}; anyone "
              "who can reach this machine can command the vehicles", file=sys.stderr, flush=True)
    server = SitlServer(cfg)

    def _stop(signum, frame):
        server.stop = True
    # installed before joining the other shards and kept until the log is closed: Ctrl-C
    # (or the launcher's SIGINT) ends the run cleanly at any point
    old = signal.signal(signal.SIGTERM, _stop), signal.signal(signal.SIGINT, _stop)
    try:
        return _serve(server, cfg, args, run_config)
    finally:
        signal.signal(signal.SIGTERM, old[0])
        signal.signal(signal.SIGINT, old[1])


def _serve(server: SitlServer, cfg: ServerConfig, args, run_config: dict | None) -> int:
    """Open, run and close one SITL process (one shard of a split world); the status."""
    with usage_errors():
        server.open()                       # PortInUseError (ValueError) -> one line, exit 2
    live = None
    failed = None                           # a peer shard's failure: this one ends with it
    crash = None                            # this shard's own: the peers are told
    try:
        live = open_live(args.live if cfg.shard == 0 else None, args.live_host, "sitl")
        server.log = open_log(cfg, run_config, live)
        if not args.quiet:
            print(server.endpoint_table(), flush=True)
        if cfg.n > 10 and cfg.gcs and cfg.gcs_remote is None and cfg.remote_base is None:
            print(f"uavtraffic sitl: note: the GCS port {cfg.ports(0)['gcs_remote']} is also vehicle "
                  "11's offboard remote (as in PX4); use --gcs-remote or --no-gcs", file=sys.stderr)
        ready = (lambda: write_ready_file(args.ready_file, cfg)) if args.ready_file else None
        server.run(ready)
    except ShardError as exc:
        failed = f"uavtraffic sitl: error: shard {cfg.shard}: {exc}"
    except BaseException as exc:
        crash = f"{type(exc).__name__}: {exc}"
        raise
    finally:
        summary = server.close(failed or crash)
        if live is not None:
            live.close()
    summary["cpu_s"] = round(time.process_time(), 3)    # this process, start-up included
    if args.summary:
        with open(args.summary, "w") as fh:
            json.dump(summary, fh)
    tot = summary["rejected_total"]
    print(f"uavtraffic sitl: stopped at t={summary['t_end_s']:.1f} s; frames in "
          f"{summary['frames_in']} out {summary['frames_out']}; rejected "
          f"{sum(tot.values())}; handler errors {summary['handler_errors']}; lockstep "
          f"timeouts {summary['lockstep_timeouts']}; dropped over budget "
          f"{_dropped(summary['dropped_total'])}", file=sys.stderr, flush=True)
    if failed:
        print(failed, file=sys.stderr, flush=True)
        return 1
    return 0

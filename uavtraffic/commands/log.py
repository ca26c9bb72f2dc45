"""``uavtraffic metrics | replay | log info | log export-tlog | plot`` over MCAP run logs."""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from logs.info import format_info, log_info
from logs.info import metrics_report
from logs.live import LiveServer, serve_log
from logs.metrics import format_table
from logs.paths import output_dir, output_file
from logs.reader import interrupted_text
from logs.reader import read_run
from logs.tlog import export_tlog
from sitl.gcs_replay import gcs_augment
from uavtraffic.commands.argtypes import (UsageError, add_live_args, int_at_least, nonneg_float,
                                          port_number, positive_float, usage_errors)


def default_output(log: str, suffix: str) -> str:
    """Next to the log: its name without .mcap plus ``suffix``."""
    p = Path(log)
    return str(p.with_suffix("") if p.suffix == ".mcap" else p) + suffix


def cmd_metrics(args: argparse.Namespace) -> int:

    overrides = {"v0_m_s": args.v0, "mfp_m": args.mfp, "t0_s": args.t0}
    with usage_errors():              # the log the user named is unreadable or incomplete
        log, m = metrics_report(args.file, overrides)
    if args.json:
        out = {**m.to_dict(), "sim_s": float(log.times_s[-1]), "complete": log.complete}
        for key in ("algo", "scenario", "dim", "seed"):
            if key in log.config:
                out[key] = log.config[key]
        if log.truncated:
            out["missing"] = log.missing
        if log.interrupted_at_s is not None:
            out["interrupted_at_s"] = log.interrupted_at_s
        print(json.dumps(out))
    else:
        print(f"uavtraffic metrics: {args.file}: {_heading(log, overrides)}")
        print(format_table(m, {"logged (s)": f"{float(log.times_s[-1]):.1f}",
                               "source": log.metadata.get("source")}))
        if log.truncated:
            print(f"warning: {log.missing}", file=sys.stderr)
    return 0


def _heading(log, overrides: dict) -> str:
    """What the log flew, as the run printed it (``CV RANDOM 2D, N=20, MFP=25 m, seed=0``);
    values given on the command line replace the log's, and what neither records is left out."""
    cfg = {**log.config, **{k: v for k, v in overrides.items() if v is not None}}
    parts = [" ".join(str(cfg[k]).upper() for k in ("algo", "scenario") if cfg.get(k))
             + (f" {cfg['dim']}D" if cfg.get("dim") else "")]
    parts.append(f"N={log.n_vehicles}")
    if cfg.get("mfp_m") is not None:
        parts.append(f"MFP={float(cfg['mfp_m']):g} m")
    if cfg.get("v0_m_s") is not None and "algo" not in log.config:
        parts.append(f"v0={float(cfg['v0_m_s']):g} m/s")
    if cfg.get("seed") is not None:
        parts.append(f"seed={cfg['seed']}")
    if log.interrupted_at_s is not None:
        parts.append(interrupted_text(log.interrupted_at_s, log.config))
    return ", ".join(p.strip() for p in parts if p.strip())


def cmd_info(args: argparse.Namespace) -> int:

    with usage_errors():
        info = log_info(args.file)
    print(json.dumps(info, default=str) if args.json else format_info(info))
    return 0


def cmd_export_tlog(args: argparse.Namespace) -> int:

    if args.vehicle < 1:
        raise UsageError("--vehicle is a MAVLink sysid (1 … N)")
    out = output_file(args.out or default_output(args.file, f"-v{args.vehicle}.tlog"), "--out")
    with usage_errors():
        count, link = export_tlog(args.file, args.vehicle, out, args.link)
    print(f"wrote {out}: {count} frames of vehicle {args.vehicle} ({link} link, in+out)")
    return 0


def cmd_replay(args: argparse.Namespace) -> int:
    from logs.replay import parse_udp, parse_vehicles, replay

    gcs = args.gcs or (None if args.foxglove is not None else "udp:127.0.0.1:14550")
    with usage_errors():
        if gcs is not None:
            parse_udp(gcs)                    # a bad address fails before the log is read
        if args.foxglove is not None:
            return _replay_foxglove(args, gcs)
        rebuilt: dict[str, int] = {}
        sent = replay(args.file, gcs=gcs, speed=args.speed,
                      vehicles=parse_vehicles(args.vehicles), base_port=args.base_port,
                      links=(args.link,) if args.link else None,
                      augment=_gcs_augment(args, rebuilt))
        print(f"replayed {sum(sent.values())} frames from {len(sent)} vehicles to {gcs}"
              + (f" ({sum(rebuilt.values())} rebuilt from the fleet state: "
                 + ", ".join(f"{k} {v}" for k, v in sorted(rebuilt.items())) + ")" if rebuilt else ""))
    return 0


def _gcs_augment(args: argparse.Namespace, rebuilt: dict[str, int] | None = None):
    """The SITL's GCS stream rebuilt around the recorded frames (None with --recorded-only).
    The CLI joins the two packages here: logs replays, sitl packs the telemetry."""
    if args.recorded_only:
        return None
    from logs.replay import parse_vehicles

    return gcs_augment(parse_vehicles(args.vehicles), rebuilt)


def _replay_foxglove(args: argparse.Namespace, gcs: str | None) -> int:
    """Serve the log to Foxglove at its recorded timing (and, with --gcs, its MAVLink to a
    ground station alongside, started when the first viewer subscribes)."""
    import threading

    from logs.replay import parse_vehicles, replay

    with usage_errors():
        read_run(args.file)               # a bad or missing log: one line before serving
        server = LiveServer(args.foxglove, args.foxglove_host)
    errors: list[BaseException] = []
    try:
        sys.stderr.write(f"uavtraffic replay: Foxglove on {server.url}; waiting for a viewer "
                         "(Open connection → Foxglove WebSocket)\n")
        sys.stderr.flush()
        thread = None
        if gcs is not None:
            def mavlink() -> None:
                while not server.has_viewer():
                    time.sleep(0.05)
                try:
                    replay(args.file, gcs=gcs, speed=args.speed, base_port=args.base_port,
                           vehicles=parse_vehicles(args.vehicles),
                           links=(args.link,) if args.link else None,
                           augment=_gcs_augment(args))
                except (ValueError, OSError) as exc:
                    errors.append(exc)
            thread = threading.Thread(target=mavlink, daemon=True)
            thread.start()
        with usage_errors():
            count = serve_log(args.file, server, args.speed)
        if thread is not None:
            thread.join()
    finally:
        server.close()
    if errors:
        raise UsageError(str(errors[0]))
    print(f"served {count} messages of {args.file} to Foxglove"
          + (f" and its MAVLink to {gcs}" if gcs else ""))
    return 0


def cmd_plot(args: argparse.Namespace) -> int:
    from logs.plot import plot_run

    with usage_errors():                  # a missing or bad log: one line, nothing created
        log = read_run(args.file)
    out = output_dir(args.out or default_output(args.file, "-plots"), "--out")
    for p in plot_run(log, out, animate=args.animate):
        print(p)
    return 0


def _gcs_stream_text() -> str:
    try:
        from sitl.gcs_replay import stream_help
    except ImportError:           # logs installed without the SITL: recorded frames only
        return "when the SITL is installed"
    return stream_help()


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("metrics", help="the paper's metrics from an MCAP run log",
                       description="Compute the paper's metrics from a run log alone. Logs of "
                       "`sim` and `run` carry everything needed; a bare `sitl --log` file needs "
                       "--v0 and --mfp (or was recorded with `sitl --run-config`).")
    p.add_argument("file", metavar="FILE")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--v0", type=positive_float, default=None, metavar="M/S",
                   help="preferred speed v0 of the flown algorithm (default: from the log)")
    p.add_argument("--mfp", type=positive_float, default=None, metavar="M",
                   help="mean free path the scenario was laid out for (default: from the log)")
    p.add_argument("--t0", type=nonneg_float, default=None, metavar="S",
                   help="vehicle time the scenario started; statistics skip the 30 s after "
                        "it (default: from the log, else 0)")
    p.set_defaults(func=cmd_metrics)

    p = sub.add_parser("replay", help="re-emit a log's MAVLink to a ground station",
                       description="Re-send each vehicle's recorded outgoing MAVLink at the "
                                   "recorded timing from per-vehicle UDP endpoints, with what "
                                   "the SITL's GCS link gives a ground station ("
                                   + _gcs_stream_text() + "): each message comes from the "
                                   "recorded frames where the link carries it at that rate "
                                   "(a `sitl --log` GCS link), else it is rebuilt from the "
                                   "recorded fleet state (a `run` log's offboard link lacks "
                                   "GLOBAL_POSITION_INT, GPS_RAW_INT, ATTITUDE and VFR_HUD; "
                                   "a `sim` log has no MAVLink at all).")
    p.add_argument("file", metavar="FILE")
    p.add_argument("--speed", type=positive_float, default=1.0, help="time scale (default 1)")
    p.add_argument("--gcs", default=None,
                   help="destination udp:HOST:PORT (default udp:127.0.0.1:14550; with "
                        "--foxglove, MAVLink is sent only if --gcs is given)")
    add_live_args(p, "--foxglove")
    p.add_argument("--vehicles", default=None, help="sysids, e.g. 1,2,5-7 (default all)")
    p.add_argument("--base-port", type=port_number, default=14580,
                   help="vehicle i (sysid) sends from base+i-1 (default 14580)")
    p.add_argument("--link", choices=("offboard", "gcs", "radio"), default=None,
                   help="recorded link to replay (default gcs if recorded, else offboard)")
    p.add_argument("--recorded-only", action="store_true",
                   help="send the recorded frames only (nothing rebuilt)")
    p.set_defaults(func=cmd_replay)

    p = sub.add_parser("plot", help="PNG plots (and a GIF) of a run log")
    p.add_argument("file", metavar="FILE")
    p.add_argument("--out", default=None, metavar="DIR",
                   help="output directory, created if missing (default: FILE without .mcap "
                        "plus -plots/, e.g. runs/x.mcap → runs/x-plots/)")
    p.add_argument("--animate", action="store_true", help="also write run.gif")
    p.set_defaults(func=cmd_plot)

    p = sub.add_parser("log", help="inspect and export MCAP run logs")
    logsub = p.add_subparsers(dest="log_command", metavar="SUBCOMMAND",
                              parser_class=type(p))
    logsub.required = True
    q = logsub.add_parser("info", help="vehicles, duration, channels, counts, configuration")
    q.add_argument("file", metavar="FILE")
    q.add_argument("--json", action="store_true")
    q.set_defaults(func=cmd_info)
    q = logsub.add_parser("export-tlog", help="one vehicle's MAVLink link as a .tlog")
    q.add_argument("file", metavar="FILE")
    q.add_argument("--vehicle", type=int_at_least(1), required=True, help="MAVLink sysid (1 … N)")
    q.add_argument("--out", default=None, metavar="FILE",
                   help="output .tlog, missing directories created (default: FILE without "
                        ".mcap plus -v{I}.tlog, e.g. runs/x-v1.tlog)")
    q.add_argument("--link", choices=("offboard", "gcs", "radio"), default=None,
                   help="default: gcs if recorded, else offboard")
    q.set_defaults(func=cmd_export_tlog)

"""``uavtraffic sitl --shards K``: start the K shards of one world as processes of this
machine (shard k on its --shard-hosts address), watch them, and end as one SITL would:
one ready file, one summary, one exit status.  A shard that refuses its input ends the
launch with its line and status 2; a shard that dies ends it with the tail of its
stderr and status 1, after the others have closed their logs."""
from __future__ import annotations

import json
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

from autopilot_bridge.orchestrate import exit_text
from logs.paths import output_file
from sitl.config import ServerConfig, write_ready_file
from sitl.shard_wire import shard_log

TAIL_LINES = 6
WAIT_CHILD_S = 15.0           # the launcher waits this long for its shards to close
PER_WORLD = ("overruns", "lockstep_timeouts")   # events of the shared clock: not added up


def shard_command(argv: list[str], k: int, td: Path) -> list[str]:
    """Shard k's command line: the launcher's own plus its index and its files (its log
    name follows from --log and k, sitl.shard_wire.shard_log)."""
    return [sys.executable, "-m", "uavtraffic", *argv, "--shard", str(k),
            "--ready-file", str(td / f"{k}.ready"), "--summary", str(td / f"{k}.json")]


def _tail(path: Path, n: int = TAIL_LINES) -> str:
    try:
        lines = path.read_text(errors="replace").strip().splitlines()
    except OSError:
        return "(no stderr)"
    return "\n".join("  | " + line for line in lines[-n:]) or "  | (empty)"


def merge_summaries(parts: list[dict]) -> dict:
    """The shards' counters as one SITL's: numbers add up (per-vehicle lists element by
    element), the clock is shard 0's, the clock's events (overruns, lockstep timeouts)
    the largest shard count's."""
    out = _merge(parts)
    out["shards"] = len(parts)
    out["cpu_s_shards"] = [p.get("cpu_s") for p in parts]
    return out


def _merge(parts: list):
    first = parts[0]
    if isinstance(first, dict):
        keys = dict.fromkeys(k for p in parts for k in p)
        return {k: (first.get(k) if k in ("t_end_s", "ticks") else
                    max(p.get(k, 0) for p in parts) if k in PER_WORLD else
                    _merge([p[k] for p in parts if k in p])) for k in keys}
    if isinstance(first, list) and all(isinstance(p, list) and len(p) == len(first) for p in parts):
        return [_merge(list(col)) for col in zip(*parts)]
    if all(isinstance(p, (int, float)) and not isinstance(p, bool) for p in parts):
        return round(sum(parts), 6)
    return first


def launch(args, cfg: ServerConfig) -> int:
    """Start the shards, forward Ctrl-C/SIGTERM to them, wait; the exit status."""
    for k in range(cfg.shards):
        if shard_log(cfg.log, k):
            output_file(shard_log(cfg.log, k), "--log")
    td = Path(tempfile.mkdtemp(prefix="uavtraffic-shards-"))
    procs: list[subprocess.Popen] = []
    errs = [td / f"{k}.stderr" for k in range(cfg.shards)]
    stopping = False

    def forward(signum, frame) -> None:
        nonlocal stopping
        if not stopping:
            stopping = True
            _signal_all(procs)

    old = signal.signal(signal.SIGINT, forward), signal.signal(signal.SIGTERM, forward)
    try:
        for k in range(cfg.shards):
            with open(errs[k], "w") as err:
                procs.append(subprocess.Popen(shard_command(list(args.cli_argv), k, td),
                                              stderr=err))
        status = _watch(procs, errs, td, args.ready_file, cfg, lambda: stopping)
        _finish(procs)
        if status == 0:
            _report(cfg, errs, td, args.summary)
        return status
    finally:
        signal.signal(signal.SIGINT, old[0])
        signal.signal(signal.SIGTERM, old[1])
        _finish(procs)
        shutil.rmtree(td, ignore_errors=True)


def _signal_all(procs: list[subprocess.Popen]) -> None:
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGINT)


def _finish(procs: list[subprocess.Popen]) -> None:
    """Ask the shards still running to stop (once), wait for them, kill what is left."""
    _signal_all(procs)
    end = time.monotonic() + WAIT_CHILD_S
    for p in procs:
        try:
            p.wait(timeout=max(0.1, end - time.monotonic()))
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def _report(cfg: ServerConfig, errs: list[Path], td: Path, summary_path: str | None) -> None:
    """Every shard's closing line, and the world's summary."""
    for e in errs:
        sys.stderr.write(e.read_text(errors="replace"))
    parts = [json.loads(p.read_text()) for p in (td / f"{k}.json" for k in range(cfg.shards))
             if p.exists()]
    if summary_path and parts:
        Path(summary_path).write_text(json.dumps(merge_summaries(parts)))


def _watch(procs: list, errs: list[Path], td: Path, ready_file: str | None,
           cfg: ServerConfig, stopping) -> int:
    """Until every shard has ended: the ready file once all are bound; the first shard
    that fails decides the status (the others are asked to stop).  Asked to stop, a
    shard still joining the others ends with 130, which is no failure."""
    ready = ready_file is None
    while True:
        if not ready and all((td / f"{k}.ready").exists() for k in range(len(procs))):
            write_ready_file(ready_file, replace(cfg, shards=1, shard=0))   # the whole fleet
            ready = True
        codes = [p.poll() for p in procs]
        bad = [k for k, rc in enumerate(codes)
               if rc not in (None, 0) and not (stopping() and rc == 130)]
        if bad:
            k = min(bad, key=lambda k: codes[k] == 1)   # a death before its peers' exit 1
            rc = codes[k]
            _signal_all(procs)
            if rc == 2:                         # the shard's own one-line refusal
                lines = errs[k].read_text(errors="replace").strip().splitlines()
                sys.stderr.write((lines[-1] if lines else
                                  f"uavtraffic sitl: error: shard {k} refused to start") + "\n")
                return 2
            sys.stderr.write(f"uavtraffic sitl: error: shard {k} exited unexpectedly "
                             f"({exit_text(rc)}); its stderr ends:\n{_tail(errs[k])}\n")
            return 1
        if all(rc is not None for rc in codes):
            return 130 if stopping() and any(rc == 130 for rc in codes) else 0
        time.sleep(0.05)

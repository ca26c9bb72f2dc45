"""Helpers for the SITL tests (no tests here): free port ranges, a server subprocess,
and a small pymavlink client."""
from __future__ import annotations

import json
import os
import random
import signal
import socket
import subprocess
import sys
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Callable

from pymavlink import mavutil

PY = sys.executable
GCS_BIND_OFFSET, GCS_REMOTE_OFFSET, REMOTE_OFFSET = 3990, -30, -40


def _free(port: int) -> bool:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.bind(("127.0.0.1", port))
        return True
    except OSError:
        return False
    finally:
        s.close()


def _ephemeral_low() -> int:
    """Where the kernel starts handing out ephemeral ports (Linux default 32768)."""
    try:
        with open("/proc/sys/net/ipv4/ip_local_port_range") as fh:
            return int(fh.read().split()[0])
    except (OSError, ValueError, IndexError):
        return 32768


def _worker_slot(span: int) -> tuple[int, int]:
    """The range of base ports this pytest-xdist worker draws from.  Layouts stay below
    the ephemeral range (no client socket can hold one of their ports) and each worker has
    its own slot, so two tests running at once do not share a port: a shared remote port
    lets one test's SITL talk to another test's client (pymavlink binds with SO_REUSEADDR),
    which then sends its commands to the wrong SITL.  With CI's four workers a slot holds
    layouts of up to ≈ 1500 vehicles; where slots cannot hold ``span`` (six or more
    workers, or bigger layouts) every worker draws from the whole range, as before, and a
    replacement worker (gwK, K ≥ count) shares the slot of gw(K mod count)."""
    lo, hi = 10000 - REMOTE_OFFSET, _ephemeral_low()
    name = os.environ.get("PYTEST_XDIST_WORKER", "")
    count = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1") or 1)
    if name.startswith("gw") and name[2:].isdigit() and count > 1:
        width = (hi - lo) // count
        if width > span + 100:
            k = int(name[2:]) % count
            return lo + k * width, lo + k * width + width - span
    if hi - lo < span + 100:                     # an unusual ephemeral range: old behaviour
        lo, hi = 20000 - REMOTE_OFFSET, 60000
    return lo, hi - span


def free_base(n: int, tries: int = 200) -> int:
    """A random base port whose whole layout (binds and remotes) is currently free, drawn
    from this worker's own slot (:func:`_worker_slot`); if the slot has none (a big layout
    in a slot where an earlier test's processes still hold ports), from the whole range."""
    rng = random.Random(os.getpid() ^ time.time_ns())
    span = GCS_BIND_OFFSET + n - REMOTE_OFFSET
    for lo, hi in (_worker_slot(span), (10000 - REMOTE_OFFSET, 60000 - span)):
        for _ in range(tries):
            p = rng.randrange(lo, hi)
            if all(_free(q) for q in _layout(p, n)):
                return p
    raise RuntimeError("no free port range")


def _layout(p: int, n: int) -> list[int]:
    """Every port a layout based at ``p`` binds or sends to."""
    ports = [p + i for i in range(n)] + [p + REMOTE_OFFSET + i for i in range(n)]
    ports += [p + n + i for i in range(n)] if n > -REMOTE_OFFSET else []   # run's remotes
    return ports + [p + GCS_BIND_OFFSET + i for i in range(n)] + [p + GCS_REMOTE_OFFSET]


def run_on_free_ports(build: Callable[[int], list[str]], n: int, timeout: float = 300,
                      tries: int = 4, **kw) -> subprocess.CompletedProcess:
    """Run the command ``build(base_port)`` on a port layout for ``n`` vehicles that was
    free a moment ago; a port another test took between the check and the bind is
    retried on a fresh layout (the only exit-2 error that mentions "already in use")."""
    for _ in range(tries):
        p = subprocess.run(build(free_base(n)), capture_output=True, text=True,
                           timeout=timeout, **kw)
        if p.returncode != 2 or "already in use" not in p.stderr:
            return p
    return p


def popen_on_free_ports(build: Callable[[int], list[str]], n: int, ready: Path,
                        timeout: float = 60, tries: int = 4) -> tuple[subprocess.Popen, int]:
    """Start ``build(base_port)`` on a layout for ``n`` vehicles that was free a moment
    ago and return (process, base port) once it wrote ``ready``; a port another test took
    between the check and the bind is retried on a fresh layout, any other early exit
    fails the test with the process's stderr."""
    for _ in range(tries):
        base = free_base(n)
        proc = subprocess.Popen(build(base), stderr=subprocess.PIPE, text=True)
        end = time.monotonic() + timeout
        while not ready.exists() and proc.poll() is None:
            if time.monotonic() > end:
                proc.kill()
                raise AssertionError(f"not ready in {timeout} s: {proc.communicate()[1]}")
            time.sleep(0.05)
        if proc.poll() is None:
            return proc, base
        err = proc.communicate()[1]
        if proc.returncode != 2 or "already in use" not in err:
            raise AssertionError(f"exited {proc.returncode} before it was ready: {err}")
    raise AssertionError(f"no free port layout in {tries} tries: {err}")


def gcs_listeners(first_port: int, count: int) -> list[socket.socket]:
    """Non-blocking UDP sockets on 127.0.0.1 ports first_port … first_port+count−1, with
    room for a whole fleet's GCS stream."""
    out = []
    for k in range(count):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
        s.bind(("127.0.0.1", first_port + k))
        s.setblocking(False)
        out.append(s)
    return out


def heartbeat_sysids(socks: list[socket.socket], done: Callable[[], bool],
                     drain_s: float = 1.0) -> list[set[int]]:
    """System ids of the HEARTBEATs each socket hears, read until ``done()``, then what is
    still queued (for at most ``drain_s``: a live stream never runs dry).  Frames are split
    by the project's scanner, CRCs checked."""
    from logs.framescan import scan_frames
    seen: list[set[int]] = [set() for _ in socks]
    stop_at = None
    while stop_at is None or time.monotonic() < stop_at:
        if stop_at is None and done():
            stop_at = time.monotonic() + drain_s
        got = False
        for k, s in enumerate(socks):
            try:
                data = s.recv(65535)
            except BlockingIOError:
                continue
            got = True
            seen[k].update(f.sysid for f in scan_frames(data, wanted={0}).frames)
        if not got:
            if stop_at is not None:
                break
            time.sleep(0.001)
    return seen


class Sitl:
    """`uavtraffic sitl` in a subprocess."""

    def __init__(self, n: int, *args: str, base: int | None = None) -> None:
        self.n = n
        self.tmp = tempfile.mkdtemp(prefix="sitl_test_")
        self.ready = os.path.join(self.tmp, "ready.json")
        self.summary_path = os.path.join(self.tmp, "summary.json")
        for attempt in range(5):
            self.base = base if base is not None else free_base(n)
            cmd = [PY, "-m", "uavtraffic", "sitl", "--n", str(n), "--base-port", str(self.base),
                   "--ready-file", self.ready, "--summary", self.summary_path, "--quiet", *args]
            self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                         text=True)
            t0 = time.monotonic()
            while time.monotonic() - t0 < 30:
                if os.path.exists(self.ready):
                    return
                if self.proc.poll() is not None:
                    break
                time.sleep(0.05)
            out, err = self.proc.communicate(timeout=5) if self.proc.poll() is not None else ("", "")
            if base is not None or "in use" not in err:
                raise RuntimeError(f"sitl did not start: rc={self.proc.returncode} {err}")
        raise RuntimeError("sitl did not start after retries")

    def remote(self, i: int) -> int:
        """The port a client of vehicle i's offboard link listens on."""
        return self.base + REMOTE_OFFSET + i

    def stop(self) -> dict:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        self.out, self.err = self.proc.communicate(timeout=20)
        with open(self.summary_path) as fh:
            return json.load(fh)

    def __enter__(self) -> "Sitl":
        return self

    def __exit__(self, *exc) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()


def connect(port: int, **kw) -> mavutil.mavfile:
    """A pymavlink GCS-style client listening where the vehicle sends."""
    m = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255,
                                   source_component=190, dialect="common", **kw)
    m.wait_heartbeat(timeout=10)
    assert m.target_system > 0, "no heartbeat"
    return m


def ack(m, command: int, timeout: float = 5.0) -> int:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        a = m.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.2)
        if a is not None and a.command == command:
            return a.result
    raise AssertionError(f"no COMMAND_ACK for {command} (asked system {m.target_system})")


def command(m, cmd: int, *params: float) -> int:
    p = list(params) + [0.0] * (7 - len(params))
    m.mav.command_long_send(m.target_system, 1, cmd, 0, *p)
    return ack(m, cmd)


def latest(m, mtype: str, timeout: float = 3.0):
    """Drain the socket and return the newest message of ``mtype``."""
    msg = m.recv_match(type=mtype, blocking=True, timeout=timeout)
    while True:
        nxt = m.recv_match(type=mtype, blocking=False)
        if nxt is None:
            return msg
        msg = nxt


VEL_MASK = 0b0000_1111_1100_0111   # ignore position, accel, yaw, yaw rate


def send_velocity(m, vn: float, ve: float, vd: float, t_ms: int = 0) -> None:
    m.mav.set_position_target_local_ned_send(t_ms, m.target_system, 1,
                                             mavutil.mavlink.MAV_FRAME_LOCAL_NED, VEL_MASK,
                                             0, 0, 0, vn, ve, vd, 0, 0, 0, 0, 0)


@contextmanager
def sitl(n: int, *args: str):
    s = Sitl(n, *args)
    try:
        yield s
    finally:
        if s.proc.poll() is None:
            try:
                s.stop()
            except Exception:
                s.proc.kill()

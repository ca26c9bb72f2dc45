"""Configuration of a SITL run and the PX4 multi-vehicle port layout.

Vehicle i (0-based), base P = 14580 by default: the offboard link binds P+i and sends to
P−40+i; the GCS link binds P+3990+i and sends to P−30 (18570+i → 14550).  Above 40 vehicles
the offboard remotes collide with the binds, so ``remote_base`` must be given.  Up to 250
vehicles that is PX4's layout with sysid i+1; above, vehicles come in port groups of 250
(:mod:`logs.identity`: vehicle i has sysid i % 250 + 1) and group g's GCS links send to
P−30+g, so each ground-station port hears 250 distinct system ids at most.
"""
from __future__ import annotations

import hashlib
import ipaddress
import json
import os
import math
import socket
from dataclasses import asdict, dataclass, field

from logs.geo import DEFAULT_HOME
from logs.identity import MAX_VEHICLES, group_of, groups
from sitl.radio import RadioParams
from sitl.shard_wire import parse_address, shard_ranges
from sitl.world import VehicleParams

GCS_BIND_OFFSET = 3990     # 18570 - 14580
GCS_REMOTE_OFFSET = -30    # 14550 - 14580
OFFBOARD_REMOTE_OFFSET = -40
MAX_DATAGRAM = 1400
MAX_READS_PER_SOCKET = 256
LINKS = ("offboard", "gcs")


def fleet_remote_base(base_port: int, n: int) -> int:
    """Offboard remote port of vehicle 0 when one command starts the SITL and the
    companions: PX4's layout (P-40+i) up to 40 vehicles; beyond, P-40+i would meet the
    SITL's binds P+i, so the remotes follow the binds (P+n+i)."""
    return base_port + (OFFBOARD_REMOTE_OFFSET if n <= -OFFBOARD_REMOTE_OFFSET else n)


def is_loopback(host: str) -> bool:
    """True if ``host`` (an address or a name) is on 127.0.0.0/8 or ::1."""
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        try:
            return ipaddress.ip_address(socket.gethostbyname(host)).is_loopback
        except (OSError, ValueError):
            return False


class PortInUseError(ValueError):
    """A UDP port the server must bind is taken."""


@dataclass
class ServerConfig:
    """Everything a SITL run is configured with (also written to the log)."""

    n: int = 1
    flavour: str = "px4"
    speed: float = 1.0
    lockstep: bool = False
    lockstep_timeout_s: float = 2.0
    lockstep_wait_all: bool = False
    period_s: float = 0.2
    base_port: int = 14580
    remote_base: int | None = None     # offboard remote of vehicle 0 (default P-40)
    gcs_remote: int | None = None      # GCS remote port (default P-30)
    bind: str = "127.0.0.1"
    remote_host: str = "127.0.0.1"
    home: tuple = DEFAULT_HOME
    signing_key: bytes | None = None
    log: str | None = None
    seed: int = 0
    spawn_ned_m: list | None = None
    spawn_spacing_m: float = 5.0
    duration_s: float | None = None
    gcs: bool = True
    insecure: bool = False             # allow a non-loopback bind without signing
    radio_batch: bool = True           # radio frames share datagrams with other frames
    shards: int = 1                    # SITL processes the world is split over (sitl.shards)
    shard: int = 0                     # which of them this process is
    shard_addresses: tuple = ()        # every shard's TCP listener, "HOST:PORT"
    shard_timeout_s: float = 10.0      # a shard silent this long has failed
    vehicle: VehicleParams = field(default_factory=VehicleParams)
    radio: RadioParams = field(default_factory=RadioParams)

    def __post_init__(self) -> None:
        if self.n < 1:
            raise ValueError("--n must be >= 1")
        if self.n > MAX_VEHICLES:
            raise ValueError(f"--n {self.n}: one SITL hosts at most {MAX_VEHICLES} vehicles "
                             "(four port groups of 250 MAVLink system ids)")
        from sitl.flavours import FLAVOURS     # here: `sim` imports this module without pymavlink
        if self.flavour not in FLAVOURS:
            raise ValueError(f"unknown flavour {self.flavour!r} (px4|ardupilot)")
        if not (math.isfinite(self.speed) and self.speed > 0):
            raise ValueError("--speed must be > 0")
        steps = self.period_s / self.vehicle.dt_s
        if abs(steps - round(steps)) > 1e-6 or round(steps) < 1:
            raise ValueError("control period must be a multiple of dt")
        top = self.base_port + GCS_BIND_OFFSET + self.n - 1 if self.gcs else self.base_port + self.n - 1
        if self.base_port + OFFBOARD_REMOTE_OFFSET < 1 or top > 65535:
            raise ValueError(f"--base-port {self.base_port} puts ports outside 1..65535 for n={self.n}")
        rb = self.offboard_remote_base
        if rb < self.base_port + self.n and rb + self.n > self.base_port:
            raise ValueError(f"offboard remote ports {rb}..{rb + self.n - 1} overlap the bind ports "
                             f"{self.base_port}..{self.base_port + self.n - 1} (PX4's layout only "
                             "fits 40 vehicles): give --remote-base")
        self._check_layout()
        self._check_shards()
        if self.signing_key is not None and len(self.signing_key) != 32:
            raise ValueError("--signing-key must be 32 bytes (64 hex digits)")
        if self.signing_key is None and not self.insecure and not is_loopback(self.bind):
            raise ValueError(f"--bind {self.bind} is reachable from other machines and the links "
                             "are unsigned (anyone could take over a vehicle): give "
                             "--signing-key, or --insecure to accept that")

    def _check_layout(self) -> None:
        """No port the SITL binds is bound twice or, on the same host, is also a port it
        sends to (two remotes may coincide: PX4's own layout sends vehicle 11's offboard
        link to 14550)."""
        binds: dict[int, str] = {}
        remotes: dict[int, str] = {}
        for i in range(self.n):
            for name, port in self.ports(i).items():
                if not self.gcs and name.startswith("gcs"):
                    continue
                (binds if name.endswith("bind") else remotes).setdefault(
                    port, f"vehicle {i + 1}'s {name.replace('_', ' ')}")
        same_host = self.bind in ("0.0.0.0", self.remote_host) or (
            is_loopback(self.bind) and is_loopback(self.remote_host))
        clash = sorted(set(binds) & set(remotes)) if same_host else []
        if clash or len(binds) < self.n * (2 if self.gcs else 1):
            port = clash[0] if clash else None
            what = f"port {port} is {binds[port]} and {remotes[port]}" if clash else \
                "two links bind one port"
            raise ValueError(f"{what} for n={self.n}, --base-port {self.base_port}: give "
                             "--remote-base / --gcs-remote apart from the binds")

    def _check_shards(self) -> None:
        shard_ranges(self.n, self.shards)
        if not 0 <= self.shard < self.shards:
            raise ValueError(f"--shard {self.shard}: give 0 to {self.shards - 1}")
        if self.shards > 1 and len(self.shard_addresses) != self.shards:
            raise ValueError(f"{self.shards} shards need {self.shards} shard addresses, got "
                             f"{len(self.shard_addresses)}")
        for a in self.shard_addresses:
            host = parse_address(a)[0]
            if self.signing_key is None and not self.insecure and not is_loopback(host):
                raise ValueError(f"shard address {a} is reachable from other machines and the "
                                 "shards' links are unsigned (anyone could join the world): "
                                 "give --signing-key, or --insecure to accept that")
        if not (math.isfinite(self.shard_timeout_s) and self.shard_timeout_s > 0):
            raise ValueError("--shard-timeout must be > 0")

    @property
    def own(self) -> range:
        """The vehicles this process flies (all of them unless the world is sharded)."""
        return shard_ranges(self.n, self.shards)[self.shard]

    def world_config(self) -> dict:
        """What every shard of one world must agree on (sitl.shards' HELLO)."""
        d = self.log_config()
        for k in ("shard", "bind", "remote_host", "log", "shard_timeout_s"):
            d.pop(k, None)
        spawn = json.dumps(self.spawn_ned_m).encode()
        d["spawn_sha256"] = hashlib.sha256(spawn).hexdigest()[:16]
        return json.loads(json.dumps(d))

    @property
    def offboard_remote_base(self) -> int:
        """Offboard remote port of vehicle 0 (``remote_base``, default P-40)."""
        return self.base_port + OFFBOARD_REMOTE_OFFSET if self.remote_base is None else self.remote_base

    def ports(self, i: int) -> dict:
        P = self.base_port
        rb = self.offboard_remote_base
        gr = P + GCS_REMOTE_OFFSET if self.gcs_remote is None else self.gcs_remote
        return {"offboard_bind": P + i, "offboard_remote": rb + i,
                "gcs_bind": P + GCS_BIND_OFFSET + i, "gcs_remote": gr + group_of(i)}

    @property
    def port_groups(self) -> int:
        """Port groups of 250 vehicles (one GCS remote port each)."""
        return groups(self.n)

    def log_config(self) -> dict:
        d = {k: v for k, v in asdict(self).items() if k not in ("signing_key", "spawn_ned_m",
                                                                  "insecure")}
        d["home"] = list(self.home)
        d["signing"] = self.signing_key is not None
        d["clock"] = "lockstep" if self.lockstep else f"speed {self.speed:g}"
        d["source"] = "sitl"
        return d


def write_ready_file(path: str, cfg: ServerConfig) -> None:
    tmp = f"{path}.tmp{os.getpid()}"
    with open(tmp, "w") as fh:
        json.dump({"pid": os.getpid(), "n": cfg.n, "flavour": cfg.flavour,
                   "shard": cfg.shard, "shards": cfg.shards, "bind": cfg.bind,
                   "shard_addresses": list(cfg.shard_addresses),
                   "vehicles": [cfg.own.start, cfg.own.stop],
                   "ports": [cfg.ports(i) for i in range(cfg.n)]}, fh)
    os.replace(tmp, path)

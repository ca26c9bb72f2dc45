"""The settings of one flight in the loop (`uavtraffic run`), as data.

A :class:`RunSpec` is built once at the command-line edge from the parsed flags (or read
from a JSON file with ``--config``) and handed down as it is: the orchestrator takes it, and
the SITL and companion processes it starts read it from a JSON file.  It lives in
:mod:`sitl` so both sides can import it; the algorithm and the parameter set are plain
names here (the SITL knows nothing of algorithms).  Units are in the field names.

:meth:`RunSpec.to_json` / :meth:`RunSpec.from_json` round-trip exactly; a JSON file with an
unknown key or a value of the wrong type is a :class:`~logs.errors.UsageError` naming the
key.  Keys left out take the defaults below (those of `uavtraffic run`).
"""
from __future__ import annotations

import dataclasses
import json
import math
import typing
from dataclasses import dataclass, field, fields
from typing import Any, Optional

from logs.errors import UsageError
from logs.geo import DEFAULT_HOME, MAX_HOME_LAT_DEG
from sitl.config import fleet_remote_base
from sitl.radio import RadioParams
from sitl.world import VehicleParams

FLAVOURS = ("px4", "ardupilot")


@dataclass(frozen=True)
class WorldSpec:
    """The scenario flown and the vehicles' noise."""

    scenario: str = "random"
    dim: int = 2
    n: int = 20
    mfp_m: float = 25.0
    r_target_m: float = 10.0
    seed: int = 0
    duration_s: Optional[float] = None        # scenario seconds (None: 10·L at v0)
    start_s: Optional[float] = None           # vehicle time of the scenario start (None: derived)
    home_lat_deg_lon_deg_alt_m: tuple[float, float, float] = DEFAULT_HOME
    gps_xy_m2_s2: float = VehicleParams.sigma_gps_xy_m2_s2
    wind_xy_m2_s3: float = VehicleParams.sigma_outer_xy_m2_s3

    def __post_init__(self) -> None:
        if self.dim not in (2, 3):
            raise ValueError(f"world.dim must be 2 or 3, got {self.dim}")
        _at_least("world.n", self.n, 2)
        _positive("world.mfp_m", self.mfp_m)
        _positive("world.r_target_m", self.r_target_m)
        _positive("world.duration_s", self.duration_s, optional=True)
        _at_least("world.start_s", self.start_s, 0.0, optional=True)
        lat, lon, alt = self.home_lat_deg_lon_deg_alt_m
        if abs(lat) > MAX_HOME_LAT_DEG or not -180.0 <= lon < 180.0 or not math.isfinite(alt):
            raise ValueError(f"world.home_lat_deg_lon_deg_alt_m: latitude within "
                             f"±{MAX_HOME_LAT_DEG:g}°, longitude in [-180, 180), got "
                             f"{list(self.home_lat_deg_lon_deg_alt_m)}")
        _at_least("world.gps_xy_m2_s2", self.gps_xy_m2_s2, 0.0)
        _at_least("world.wind_xy_m2_s3", self.wind_xy_m2_s3, 0.0)


@dataclass(frozen=True)
class RadioSpec:
    """The radio model's conditions (defaults: the paper's) and how the SITL sends relays."""

    t_del_s: float = RadioParams.t_del_s
    r_c_m: float = RadioParams.r_c_m
    loss_ratio: float = RadioParams.loss_ratio
    loss_distance_m: float = RadioParams.loss_distance_m
    batch: bool = True                        # relays packed with telemetry into datagrams

    def __post_init__(self) -> None:
        _at_least("radio.t_del_s", self.t_del_s, 0.0)
        _positive("radio.r_c_m", self.r_c_m)
        _at_least("radio.loss_ratio", self.loss_ratio, 0.0)
        _positive("radio.loss_distance_m", self.loss_distance_m)


@dataclass(frozen=True)
class FleetSpec:
    """The autopilots and companions: flavour, processes, injected faults, signing."""

    flavour: str = "px4"
    companion_procs: int = 1
    faults_agent_t_s: tuple[tuple[int, float], ...] = ()   # (agent, vehicle time it stops)
    signing_key_hex: Optional[str] = None     # MAVLink 2 signing key on every link

    def __post_init__(self) -> None:
        if self.flavour not in FLAVOURS:
            raise ValueError(f"fleet.flavour must be one of {', '.join(FLAVOURS)}, got {self.flavour!r}")
        _at_least("fleet.companion_procs", self.companion_procs, 1)

    def faults(self) -> dict[int, float]:
        return {a: t for a, t in self.faults_agent_t_s}


@dataclass(frozen=True)
class ClockSpec:
    """Vehicle time: lockstep (``speed`` None) or ``speed`` × wall time; wall-clock waits."""

    speed: Optional[float] = None
    lockstep_timeout_s: float = 2.0           # a lockstep tick waits this long for the silent
    ready_timeout_s: float = 60.0             # for the processes to bind their ports

    def __post_init__(self) -> None:
        _positive("clock.speed", self.speed, optional=True)
        _positive("clock.lockstep_timeout_s", self.lockstep_timeout_s)
        _positive("clock.ready_timeout_s", self.ready_timeout_s)

    @property
    def lockstep(self) -> bool:
        return self.speed is None


@dataclass(frozen=True)
class PortSpec:
    """The SITL's UDP base port (the layout rule is :func:`sitl.config.fleet_remote_base`),
    the optional Foxglove live view, and the SITL's shards: ``shards`` processes, shard k
    on ``shard_hosts[k]`` (default all on 127.0.0.1) with its TCP link on
    ``shard_port + k`` (default: the base port's number, over TCP)."""

    base_port: int = 14580
    live_port: Optional[int] = None
    live_host: str = "127.0.0.1"
    shards: int = 1
    shard_hosts: tuple[str, ...] = ()
    shard_port: Optional[int] = None

    def __post_init__(self) -> None:
        for key, port in (("ports.base_port", self.base_port), ("ports.live_port", self.live_port),
                          ("ports.shard_port", self.shard_port)):
            if port is not None and not 0 < port < 65536:
                raise ValueError(f"{key} must be a port 1 … 65535, got {port}")
        _at_least("ports.shards", self.shards, 1)
        if self.shard_hosts and len(self.shard_hosts) != self.shards:
            raise ValueError(f"ports.shard_hosts names {len(self.shard_hosts)} hosts for "
                             f"{self.shards} shards")

    def remote_base(self, n: int) -> int:
        """The companions' port of vehicle 0."""
        return fleet_remote_base(self.base_port, n)


@dataclass(frozen=True)
class RunSpec:
    """Everything one `uavtraffic run` flies with (see the module docstring)."""

    world: WorldSpec = field(default_factory=WorldSpec)
    radio: RadioSpec = field(default_factory=RadioSpec)
    fleet: FleetSpec = field(default_factory=FleetSpec)
    clock: ClockSpec = field(default_factory=ClockSpec)
    ports: PortSpec = field(default_factory=PortSpec)
    algorithm: Optional[str] = None           # a name or module:name (None: the set's, else cv)
    paramset: Optional[str] = None            # a set's name, file or directory (None: default)
    log_path: Optional[str] = None            # the MCAP run log (None: runs/<time>-<scenario>)

    def to_dict(self) -> dict[str, Any]:
        return _plain(dataclasses.asdict(self))

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2) + "\n"

    @classmethod
    def from_dict(cls, data: Any, where: str = "") -> "RunSpec":
        return _build(cls, data, where)

    @classmethod
    def from_json(cls, text: str, where: str = "config") -> "RunSpec":
        try:
            data = json.loads(text)
        except ValueError as exc:
            raise UsageError(f"{where}: not JSON ({exc})") from None
        return cls.from_dict(data, where)

    @classmethod
    def read(cls, path: str) -> "RunSpec":
        """The spec in a JSON file (UsageError naming the file if it cannot be read)."""
        try:
            with open(path) as fh:
                text = fh.read()
        except OSError as exc:
            raise UsageError(f"cannot read {path}: {exc.strerror}") from None
        return cls.from_json(text, path)

    def write(self, path: str) -> None:
        with open(path, "w") as fh:
            fh.write(self.to_json())


def _plain(value: Any) -> Any:
    """Tuples as JSON lists, recursively."""
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


def _build(cls: type, data: Any, where: str, prefix: str = "") -> Any:
    """A dataclass from a JSON object, strictly: unknown keys and wrong types name the key."""
    if not isinstance(data, dict):
        raise UsageError(f"{where}: {prefix.rstrip('.') or 'the file'} must be a JSON object")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise UsageError(f"{where}: unknown key {prefix}{unknown[0]} (known: {', '.join(sorted(names))})")
    kw = {k: _value(hints[k], v, where, prefix + k) for k, v in data.items()}
    try:
        return cls(**kw)
    except ValueError as exc:
        raise UsageError(f"{where}: {exc}") from None


def _value(hint: Any, v: Any, where: str, key: str) -> Any:
    if dataclasses.is_dataclass(hint):
        return _build(hint, v, where, key + ".")
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin is typing.Union:                         # Optional[X]
        if v is None:
            return None
        return _value(next(a for a in args if a is not type(None)), v, where, key)
    if origin is tuple:
        if not isinstance(v, list):
            raise UsageError(f"{where}: {key} must be a list, got {json.dumps(v)}")
        items = args if args[-1] is not Ellipsis else (args[0],) * len(v)
        if len(items) != len(v):
            raise UsageError(f"{where}: {key} must have {len(items)} items, got {len(v)}")
        return tuple(_value(a, x, where, f"{key}[{i}]") for i, (a, x) in enumerate(zip(items, v)))
    if hint is bool:
        ok = isinstance(v, bool)
    elif hint is int:
        ok = isinstance(v, int) and not isinstance(v, bool)
    elif hint is float:
        ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
        v = float(v) if ok else v
    else:
        ok = isinstance(v, hint)
    if not ok:
        raise UsageError(f"{where}: {key} must be {_TYPE_NAMES.get(hint, hint.__name__)}, "
                         f"got {json.dumps(v)}")
    return v


_TYPE_NAMES = {bool: "true or false", int: "an integer", float: "a finite number", str: "a string"}


def _positive(key: str, v: float | None, optional: bool = False) -> None:
    if v is None and optional:
        return
    if v is None or not math.isfinite(v) or v <= 0:
        raise ValueError(f"{key} must be a positive number, got {v!r}")


def _at_least(key: str, v: float | None, lo: float, optional: bool = False) -> None:
    if v is None and optional:
        return
    if v is None or not math.isfinite(v) or v < lo:
        raise ValueError(f"{key} must be at least {lo:g}, got {v!r}")

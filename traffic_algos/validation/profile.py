"""Flight profiles of pre-flight validation: the planned fleet, its conditions and the
acceptance thresholds, read from TOML (``tomllib``).

A profile has the sections ``[fleet]``, ``[radio]``, ``[noise]``, ``[acceptance]`` and
``[runs]`` (and an optional ``[profile]`` with ``name``/``description``).  A user's file
may leave fields out — they take the built-in ``default`` profile's values — but every
field it gives must be known, of the right type and in range; the error names the field
(``acceptance.min_separation_m``).  The built-in profiles are ``profiles/*.toml``.
"""
from __future__ import annotations

import difflib
import math
import tomllib
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from logs.identity import MAX_VEHICLES
from traffic_algos import PACKAGE_DIR
from traffic_algos.algorithms.registry import PluginError, get_algorithm
from traffic_algos.sim.scenarios import SCENARIOS

PROFILES_DIR = PACKAGE_DIR / "profiles"
BUILT_IN = ("default", "strict")


def _f(section: str, lo: float, hi: float, unit: str, text: str, kind: type = float,
       low_open: bool = False, optional: bool = False) -> Any:
    return field(default=None, metadata={"section": section, "range": (lo, hi), "unit": unit,
                                         "text": text, "kind": kind, "low_open": low_open,
                                         "optional": optional})


@dataclass(frozen=True)
class Profile:
    """One flight profile; fields are ``section.name`` in the TOML file."""

    name: str = "default"
    description: str = ""
    # [fleet]
    algo: str = _f("fleet", 0, 0, "", "algorithm the parameter set must be for: cv, fifo, mvp, a plugin or any", str)
    scenarios: tuple = _f("fleet", 0, 0, "", "scenario(s) flown; each case runs once per scenario", list)
    dim: int = _f("fleet", 2, 3, "", "2 or 3 dimensions", int)
    n: int = _f("fleet", 2, MAX_VEHICLES, "", "vehicles flying the traffic algorithm", int)
    mfp_m: float = _f("fleet", 0, 1000, "m", "density as mean free path (or give arena_m)", low_open=True, optional=True)
    arena_m: float = _f("fleet", 0, 100000, "m", "density as arena side L (instead of mfp_m)", low_open=True, optional=True)
    v0_m_s: float = _f("fleet", 0.1, 20, "m/s", "cruise speed (default: the parameter set's v0)", optional=True)
    flight_s: float = _f("fleet", 0, 7200, "s", "length of one flight (statistics skip its first 30 s)", low_open=True)
    r_target_m: float = _f("fleet", 0, 1000, "m", "capture radius of targets (a target within it is reached)", low_open=True)
    # [radio]
    t_del_s: float = _f("radio", 0, 10, "s", "communication delay (a multiple of 1/f_s)")
    f_s_hz: float = _f("radio", 0, 100, "Hz", "broadcast and control rate", low_open=True)
    r_c_m: float = _f("radio", 0, 10000, "m", "communication range", low_open=True)
    loss_ratio: float = _f("radio", 0, 1, "", "distance loss p = loss_ratio·d²/loss_distance_m²")
    loss_distance_m: float = _f("radio", 0, 10000, "m", "distance scale of the loss model", low_open=True)
    # [noise]
    gps_xy_m2_s2: float = _f("noise", 0, 1, "m²/s²", "GPS noise strength Σ (0.005: ≈0.7 m error)")
    wind_xy_m2_s3: float = _f("noise", 0, 10, "m²/s³", "outer (wind) noise strength on velocity")
    # [acceptance]
    max_collisions_per_flight_hour: float = _f("acceptance", 0, 1e6, "1/h", "upper confidence bound of the collision rate (pairs entering r_coll = 3 m per vehicle flight-hour) must not exceed this", low_open=True)
    min_separation_m: float = _f("acceptance", 0, 1000, "m", "a flight whose minimum separation falls below this is a close pass")
    max_share_below_min_separation: float = _f("acceptance", 0, 1, "", "upper confidence bound of the share of flights with a close pass must not exceed this")
    min_v_eff_m_s: float = _f("acceptance", 0, 20, "m/s", "lower confidence bound of the mean v_eff must reach this")
    max_jammed_share: float = _f("acceptance", 0, 1, "", "upper confidence bound of the share of vehicles that reach no target")
    confidence: float = _f("acceptance", 0.5, 0.9999, "", "one-sided confidence level of every bound")
    # [runs]
    seeds: int = _f("runs", 1, 100000, "", "fast-path flights per case (K; --seeds overrides)", int)
    first_seed: int = _f("runs", 0, 2**31, "", "seeds are first_seed … first_seed + K − 1", int)
    loop_seeds: int = _f("runs", 1, 1000, "", "of those, how many the in-the-loop nominal case flies", int)
    companion_lost_at_s: float = _f("runs", 0, 7200, "s", "flight time at which one companion dies")
    lost_vehicle_visible: bool = _f("runs", 0, 0, "", "a lost companion's vehicle is still heard (Remote ID); false: silent", bool)
    non_cooperative: int = _f("runs", 1, 100, "", "non-cooperative vehicles added in that case", int)

    def __post_init__(self) -> None:
        for f in fields(self):
            if "section" in f.metadata:
                value = getattr(self, f.name)
                self._check(f, value)
                if value is not None and f.metadata["kind"] in (int, float):
                    object.__setattr__(self, f.name, f.metadata["kind"](value))
        for key in ("name", "description"):
            if not isinstance(getattr(self, key), str):
                raise ValueError(f"profile.{key} must be a string, got {getattr(self, key)!r}")
        if self.algo != "any":              # any registered algorithm (or a plugin)

            try:
                get_algorithm(self.algo)
            except PluginError as exc:
                raise ValueError(f"fleet.algo must be an algorithm or any: {exc}") from None
        bad = [s for s in self.scenarios if s not in SCENARIOS]
        if not self.scenarios or bad or len(set(self.scenarios)) != len(self.scenarios):
            raise ValueError(f"fleet.scenarios must be distinct names from {', '.join(SCENARIOS)}, "
                             f"got {list(self.scenarios)!r}")
        if (self.mfp_m is None) == (self.arena_m is None):
            raise ValueError("fleet: give exactly one of mfp_m and arena_m")
        steps = 1.0 / (self.f_s_hz * 0.01)
        if abs(steps - round(steps)) > 1e-6:
            raise ValueError(f"radio.f_s_hz: 1/f_s must be a multiple of the 0.01 s step, got {self.f_s_hz:g} Hz")
        if abs(self.t_del_s * self.f_s_hz - round(self.t_del_s * self.f_s_hz)) > 1e-6:
            raise ValueError(f"radio.t_del_s must be a multiple of 1/f_s = {1 / self.f_s_hz:g} s, "
                             f"got {self.t_del_s:g}")
        if self.flight_s <= 30.0:
            raise ValueError(f"fleet.flight_s must exceed the 30 s transient, got {self.flight_s:g}")
        if not self.companion_lost_at_s < self.flight_s:
            raise ValueError(f"runs.companion_lost_at_s ({self.companion_lost_at_s:g}) must be "
                             f"within the flight (fleet.flight_s = {self.flight_s:g})")
        if self.loop_seeds > self.seeds:
            object.__setattr__(self, "loop_seeds", self.seeds)

    @staticmethod
    def _check(f, value: Any) -> None:
        m = f.metadata
        key = f"{m['section']}.{f.name}"
        if value is None:
            if m["optional"]:
                return
            raise ValueError(f"{key} is missing")
        kind = m["kind"]
        if kind is bool:
            if not isinstance(value, bool):
                raise ValueError(f"{key} must be true or false, got {value!r}")
            return
        if kind is str:
            if not isinstance(value, str):
                raise ValueError(f"{key} must be a string, got {value!r}")
            return
        if kind is list:
            if not isinstance(value, (list, tuple)) or not all(isinstance(v, str) for v in value):
                raise ValueError(f"{key} must be a list of names, got {value!r}")
            return
        if isinstance(value, bool) or not isinstance(value, (int, float)) or \
                (kind is int and not float(value).is_integer()):
            raise ValueError(f"{key} must be {'an integer' if kind is int else 'a number'}, got {value!r}")
        lo, hi = m["range"]
        low_ok = value > lo if m["low_open"] else value >= lo
        if not math.isfinite(value) or not low_ok or value > hi:
            bracket = "(" if m["low_open"] else "["
            raise ValueError(f"{key} = {value!r} is out of range {bracket}{lo:g}, {hi:g}]"
                             f"{' ' + m['unit'] if m['unit'] else ''}")

    def mfp_for(self, dim: int | None = None) -> float:
        """The nominal MFP (from arena_m if that was given)."""
        if self.mfp_m is not None:
            return float(self.mfp_m)
        return float(self.arena_m) / self.n ** (1.0 / (dim or self.dim))

    def to_toml_dict(self) -> dict[str, dict[str, Any]]:
        """The profile by section (what report.md and summary.json echo)."""
        out: dict[str, dict[str, Any]] = {"profile": {"name": self.name, "description": self.description}}
        for f in fields(self):
            if "section" in f.metadata and getattr(self, f.name) is not None:
                v = getattr(self, f.name)
                out.setdefault(f.metadata["section"], {})[f.name] = list(v) if isinstance(v, tuple) else v
        return out


def field_table() -> list[tuple[str, str, str]]:
    """(section.field, unit, meaning) of every profile field (README's table)."""
    return [(f"{f.metadata['section']}.{f.name}", f.metadata["unit"], f.metadata["text"])
            for f in fields(Profile) if "section" in f.metadata]


def _flatten(data: dict, source: str) -> dict[str, Any]:
    known = {f.name: f.metadata["section"] for f in fields(Profile) if "section" in f.metadata}
    by_section: dict[str, set[str]] = {}
    for name, sec in known.items():
        by_section.setdefault(sec, set()).add(name)
    sections = set(by_section) | {"profile"}
    flat: dict[str, Any] = {}
    for sec, body in data.items():
        if sec not in sections or not isinstance(body, dict):
            hint = difflib.get_close_matches(sec, sorted(sections), 1)
            raise ValueError(f"{source}: unknown profile section {sec!r}"
                             + (f" (did you mean [{hint[0]}]?)" if hint else
                                f"; sections: {', '.join(sorted(sections))}"))
        allowed = {"name", "description"} if sec == "profile" else by_section[sec]
        for key, value in body.items():
            if key not in allowed:
                hint = difflib.get_close_matches(key, sorted(allowed), 1)
                raise ValueError(f"{source}: unknown profile field {sec}.{key}"
                                 + (f" (did you mean {sec}.{hint[0]}?)" if hint else ""))
            flat[key] = value
    return flat


def _read_toml(path: Path, source: str) -> dict:
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except OSError as exc:
        raise ValueError(f"cannot read profile {source!r}: {exc.strerror}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"profile {source!r} is not valid TOML: {exc}") from None


def load_profile(spec: str | Path = "default") -> Profile:
    """A built-in profile by name, or a TOML file (missing fields from ``default``)."""
    base = _flatten(_read_toml(PROFILES_DIR / "default.toml", "default"), "default")
    name = str(spec)
    if name in BUILT_IN:
        data = _flatten(_read_toml(PROFILES_DIR / f"{name}.toml", name), name)
    else:
        path = Path(spec)
        if not path.is_file():
            raise ValueError(f"no profile file or built-in profile named {name!r}; built-in: "
                             f"{', '.join(BUILT_IN)}")
        data = _flatten(_read_toml(path, name), name)
        data.setdefault("name", path.stem)
        data.setdefault("description", "")
    merged = {**base, **data}
    if "arena_m" in data and "mfp_m" not in data:
        merged.pop("mfp_m", None)            # the file chose the arena form of density
    if isinstance(merged.get("scenarios"), str):
        merged["scenarios"] = [merged["scenarios"]]
    if isinstance(merged.get("scenarios"), list):
        merged["scenarios"] = tuple(merged["scenarios"])
    try:
        return Profile(**merged)
    except ValueError as exc:
        raise ValueError(f"profile {name!r}: {exc}") from None

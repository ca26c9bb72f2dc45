"""Typed parameter sets of CV and FIFO, and loading any algorithm's sets from JSON.

The machinery (fields with units, defaults and declared ranges) is
:class:`traffic_algos.algorithms.paramset.ParamSet`, shared with every other algorithm.  Every
evolvable field declares its (low, high) range: that box is what CMA-ES searches, and
values outside it are refused on load.  CV and FIFO receive the set as a flat float vector
(:meth:`AlgoParams.to_vector`) whose layout is fixed by the ``IDX_*`` constants.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from traffic_algos import PACKAGE_DIR
from traffic_algos.algorithms.paramset import ParamSet, param
from traffic_algos.algorithms.registry import BUILTINS, PluginError, get_algorithm

(IDX_V0, IDX_V_REP, IDX_R0, IDX_GAMMA_REP, IDX_V_REP_MAX, IDX_C_FRICT, IDX_D_FRICT,
 IDX_GAMMA_FRICT, IDX_ALPHA_FRICT, IDX_V_FRICT_MAX, IDX_V_REF, IDX_R_FIFO, IDX_TAU_FIFO,
 IDX_ALPHA_FIFO, IDX_A_PREF, IDX_P_BRAKE) = range(16)
VECTOR_LEN = 16
GAMMA_MIN_M = 0.1       # shortest decay length of a sigmoid


_p = param


@dataclass(frozen=True)
class AlgoParams(ParamSet):
    """Parameters shared by CV and FIFO (paper eqs. 1–4 and the target term).

    Defaults are hand-tuned (fast path, N = 100, 2D RANDOM, MFP = 25 m, t_del = 1 s) to
    fly the paper's conditions with a few collisions per run, until evolved sets ship."""

    algo: ClassVar[str] = ""
    v0_m_s: float = _p(4.0, 0.1, 20.0, "m/s", evolve=False)
    # The box CMA-ES searches.  Speeds stop at the vehicle's v_max (8 m/s: more is clamped
    # away), ranges at the radio range r_c (80 m: nobody is heard beyond), the repulsion
    # range starts at r_coll (3 m); decay lengths longer than their range are cut to it
    # (see _constrained): the box holds no region that does nothing.
    v_rep_m_s: float = _p(8.0, 0.0, 8.0, "m/s")
    r0_m: float = _p(30.0, 3.0, 80.0, "m")
    gamma_rep_m: float = _p(30.0, 0.1, 80.0, "m")
    v_rep_max_m_s: float = _p(8.0, 0.0, 8.0, "m/s")
    c_frict: float = _p(0.3, 0.0, 1.0, "1")
    d_frict_m: float = _p(-10.0, -40.0, 40.0, "m")
    gamma_frict_m: float = _p(10.0, 0.1, 80.0, "m")
    alpha_frict: float = _p(0.0, 0.0, 2.0, "1")
    v_frict_max_m_s: float = _p(2.0, 0.0, 8.0, "m/s")
    v_ref_m_s: float = _p(1.0, 0.1, 10.0, "m/s", evolve=False)

    def check(self) -> None:
        if self.r0_m + self.d_frict_m < 0:
            raise ValueError(f"{self.algo} parameters: friction range r0_m + d_frict_m must be >= 0")
        if self.gamma_rep_m > self.r0_m:
            raise ValueError(f"{self.algo} parameters: gamma_rep_m ({self.gamma_rep_m:g}) must not "
                             f"exceed the repulsion range r0_m ({self.r0_m:g})")
        if self.gamma_frict_m > max(self.r0_m + self.d_frict_m, GAMMA_MIN_M):
            raise ValueError(f"{self.algo} parameters: gamma_frict_m ({self.gamma_frict_m:g}) must "
                             f"not exceed the friction range r0_m + d_frict_m "
                             f"({self.r0_m + self.d_frict_m:g})")

    def to_vector(self) -> np.ndarray:
        """The flat float64 vector the numba controllers read."""
        v = np.zeros(VECTOR_LEN)
        v[IDX_V0] = self.v0_m_s
        v[IDX_V_REP] = self.v_rep_m_s
        v[IDX_R0] = self.r0_m
        v[IDX_GAMMA_REP] = self.gamma_rep_m
        v[IDX_V_REP_MAX] = self.v_rep_max_m_s
        v[IDX_C_FRICT] = self.c_frict
        v[IDX_D_FRICT] = self.d_frict_m
        v[IDX_GAMMA_FRICT] = self.gamma_frict_m
        v[IDX_ALPHA_FRICT] = self.alpha_frict
        v[IDX_V_FRICT_MAX] = self.v_frict_max_m_s
        v[IDX_V_REF] = self.v_ref_m_s
        return v

    @classmethod
    def constrain(cls, values: dict[str, float]) -> dict[str, float]:
        return _constrained(values)


@dataclass(frozen=True)
class CVParams(AlgoParams):
    """Constant-velocity algorithm: the shared terms, normalised to v0."""

    algo: ClassVar[str] = "cv"


@dataclass(frozen=True)
class FIFOParams(AlgoParams):
    """First-in-first-out algorithm: shared terms plus braking and the yield rule."""

    algo: ClassVar[str] = "fifo"
    v_rep_m_s: float = _p(6.0, 0.0, 8.0, "m/s")
    c_frict: float = _p(0.1, 0.0, 1.0, "1")
    r_fifo_m: float = _p(10.0, 3.0, 80.0, "m")      # from r_coll up
    tau_fifo_s: float = _p(3.0, 1.0, 30.0, "s")     # from the radio delay up
    alpha_fifo: float = _p(0.8, 0.0, 1.0, "1")
    a_pref_m_s2: float = _p(2.0, 0.1, 6.0, "m/s²")  # up to the vehicle's a_max
    p_brake_1_s: float = _p(0.5, 0.01, 5.0, "1/s", evolve=False)

    def to_vector(self) -> np.ndarray:
        v = super().to_vector()
        v[IDX_R_FIFO] = self.r_fifo_m
        v[IDX_TAU_FIFO] = self.tau_fifo_s
        v[IDX_ALPHA_FIFO] = self.alpha_fifo
        v[IDX_A_PREF] = self.a_pref_m_s2
        v[IDX_P_BRAKE] = self.p_brake_1_s
        return v


def default_params(algo: str) -> ParamSet:
    """The hand-tuned default set of ``algo`` (a name or ``module:name``)."""
    return param_class(algo)()


def param_class(algo: str) -> type[ParamSet]:
    """The parameter class of ``algo``, through the algorithm registry."""

    return get_algorithm(algo).params


def _names_class(spec: Any, cls: type[ParamSet]) -> bool:
    """``spec`` (e.g. a plugin's module:name) loads the algorithm of ``cls``."""

    try:
        return isinstance(spec, str) and ":" in spec and param_class(spec) is cls
    except PluginError:
        return False


def params_from_dict(data: Any, algo: str | None = None) -> ParamSet:
    """Build a parameter set from a mapping; every field is required, none may be unknown."""
    if not isinstance(data, dict):
        raise ValueError("parameter file must hold a JSON object")
    data = dict(data)
    data.pop("evolved_with", None)       # metadata of an evolved set (its capture rule, ...)
    file_algo = data.pop("algo", None)
    cls = param_class(algo if algo is not None else (file_algo or ""))
    if file_algo is not None and file_algo != cls.algo and not _names_class(file_algo, cls):
        raise ValueError(f"parameter file is for algorithm {file_algo!r}, not {cls.algo!r}")
    names = [f.name for f in fields(cls)]
    unknown = sorted(set(data) - set(names))
    if unknown:
        raise ValueError(f"unknown {cls.algo} parameter {unknown[0]!r}")
    missing = [n for n in names if n not in data]
    if missing:
        raise ValueError(f"missing {cls.algo} parameter {missing[0]!r}")
    return cls(**data)


PARAMSETS_DIR = PACKAGE_DIR / "paramsets"
SET_FILE = "params.json"   # the set inside an evolution's output or a shipped set's folder


def shipped_sets() -> list[str]:
    """Names of the evolved sets shipped with the package (``cv-2d-star``, …)."""
    return sorted(d.name for d in PARAMSETS_DIR.iterdir() if (d / SET_FILE).is_file())


def set_name(algo: str, scenario: str, dim: int) -> str:
    """The shipped name of the evolved set for one algorithm, scenario and dimension."""
    return f"{algo}-{dim}d-{scenario}"


def resolve_params(spec: str | Path, algo: str | None = None) -> ParamSet:
    """A parameter set from a JSON file, an ``evolve --out`` directory, a shipped name, or
    an algorithm (``mvp``, ``mvp_default``, a plugin's ``package.module:name``) for its
    hand-tuned defaults."""
    defaults = _algorithm_defaults(str(spec))
    if defaults is not None:
        if algo is not None and param_class(algo) is not type(defaults):
            raise ValueError(f"parameter set {str(spec)!r} is the defaults of algorithm "
                             f"{defaults.algo!r}, not {param_class(algo).algo!r}")
        return defaults
    path = Path(spec)
    if path.is_dir():
        path = path / SET_FILE
        if not path.is_file():
            raise ValueError(f"directory {str(spec)!r} holds no {SET_FILE} (not an evolve output)")
    elif not path.exists() and (PARAMSETS_DIR / str(spec) / SET_FILE).is_file():
        path = PARAMSETS_DIR / str(spec) / SET_FILE
    elif not path.exists() and "/" not in str(spec) and not str(spec).endswith(".json"):
        raise ValueError(f"no parameter file, shipped set or algorithm named {str(spec)!r}; "
                         f"shipped sets: {', '.join(shipped_sets()) or 'none'}")
    return load_params(path, algo)


def _algorithm_defaults(spec: str) -> ParamSet | None:
    """The defaults of the algorithm ``spec`` names (``NAME``, ``NAME_default`` or
    ``module:name``) if it is not a file or a shipped set; None otherwise.  A module:name
    that fails to load is an error; a plain word that is no algorithm is None."""

    if Path(spec).exists() or (PARAMSETS_DIR / spec / SET_FILE).is_file():
        return None
    if ":" in spec and "/" not in spec:
        return get_algorithm(spec).defaults()          # PluginError: its one line
    name = spec[:-len("_default")] if spec.endswith("_default") else spec
    if not name.isidentifier():
        return None
    try:
        return get_algorithm(name).defaults()
    except PluginError:
        if name in BUILTINS:
            raise
        return None


def flown_params(paramset: str | None, algo: str | None, scenario: str, dim: int) -> ParamSet:
    """The set a flight flies: ``paramset`` resolved (for ``algo``), else the scenario's
    default for ``algo`` (cv when None)."""
    return resolve_params(paramset, algo) if paramset else scenario_default(algo or "cv", scenario, dim)


def scenario_default(algo: str, scenario: str, dim: int) -> ParamSet:
    """The default set for a scenario: its shipped evolved set if there is one, else the
    hand-tuned default of ``algo``."""
    cls = param_class(algo)
    path = PARAMSETS_DIR / set_name(cls.algo, scenario, dim) / SET_FILE
    return load_params(path, algo) if path.is_file() else cls()


def load_params(path: str | Path, algo: str | None = None) -> ParamSet:
    """Load a parameter set from JSON, with one clear error for any bad content."""
    try:
        text = Path(path).read_text()
    except OSError as exc:
        raise ValueError(f"cannot read parameter file {str(path)!r}: {exc.strerror}") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ValueError(f"parameter file {str(path)!r} is not valid JSON: {exc.msg} (line {exc.lineno})") from None
    return params_from_dict(data, algo)


def params_from_vector(algo: str, x: np.ndarray, base: ParamSet | None = None) -> ParamSet:
    """A set with the evolvable fields taken from ``x`` (clipped to their ranges)."""
    cls = param_class(algo)
    base = base or cls()
    lo, hi = cls.bounds()
    x = np.clip(np.asarray(x, dtype=float), lo, hi)
    values = base.to_dict()
    values.pop("algo")
    values.update(dict(zip(cls.evolvable(), x.tolist())))
    return cls(**cls.constrain(values))


def _constrained(values: dict[str, float]) -> dict[str, float]:
    """Cut a point of the box to the valid set: friction range r0 + d ≥ 0 and each decay
    length no longer than its range (a longer one only weakens the term at contact, which
    the strength parameter already does)."""
    if values["r0_m"] + values["d_frict_m"] < 0:
        values["d_frict_m"] = -values["r0_m"]
    values["gamma_rep_m"] = min(values["gamma_rep_m"], values["r0_m"])
    values["gamma_frict_m"] = min(values["gamma_frict_m"],
                                  max(values["r0_m"] + values["d_frict_m"], GAMMA_MIN_M))
    return values

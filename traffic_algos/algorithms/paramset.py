"""The parameter machinery every algorithm shares: typed fields with units, defaults and
declared ranges, a flat float vector for the controller, JSON I/O.

An algorithm's parameter class is a frozen dataclass deriving from :class:`ParamSet`
whose fields are all made with :func:`param`::

    @dataclass(frozen=True)
    class SeekParams(ParamSet):
        v0_m_s: float = param(4.0, 0.1, 8.0, "m/s", evolve=False)
        r_avoid_m: float = param(15.0, 3.0, 80.0, "m")

The controller receives :meth:`ParamSet.to_vector` — the fields in declaration order
(``SeekParams.index("r_avoid_m")`` gives a field's slot).  Every field declares a range;
those marked ``evolve`` (the default) span the box CMA-ES searches; values outside the
range are refused when a set is built or loaded.  ``v0_m_s`` (the preferred travel speed)
is required as the first field (``prm[0]``): the scenario length, the metrics and the
fault roles of pre-flight validation use it.
"""
from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field, fields, is_dataclass
from pathlib import Path
from typing import Any, Callable, ClassVar

import numpy as np

REQUIRED_FIELDS = ("v0_m_s",)


def _plain_name(params: "ParamSet") -> str:
    return params.algo


# How a saved set names its algorithm.  traffic_algos.algorithms.registry installs its rule when it is
# imported (a plugin known only by module:name is saved under that; a plugin's set exists
# only once the registry loaded it), so this module stays below the registry.
_algo_spec: Callable[["ParamSet"], str] = _plain_name


def set_algo_spec(rule: Callable[["ParamSet"], str]) -> None:
    """Install the rule :meth:`ParamSet.save` names the algorithm by (the registry's)."""
    global _algo_spec
    _algo_spec = rule


def param(default: float, lo: float, hi: float, unit: str, evolve: bool = True) -> Any:
    """A parameter field: ``default`` in ``unit``, allowed range [lo, hi], evolvable or not."""
    return field(default=default, metadata={"range": (lo, hi), "unit": unit, "evolve": evolve})


@dataclass(frozen=True)
class ParamSet:
    """Base of every algorithm's parameter class (see the module docstring)."""

    algo: ClassVar[str] = ""     # the algorithm's name; set by its Algorithm if left empty

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ValueError(f"{self.algo} parameter {f.name!r} must be a number, got {value!r}")
            lo, hi = f.metadata["range"]
            if not math.isfinite(value) or not lo <= value <= hi:
                raise ValueError(f"{self.algo} parameter {f.name!r} = {value!r} is outside its range [{lo}, {hi}]")
            object.__setattr__(self, f.name, float(value))
        self.check()

    def check(self) -> None:
        """Cross-field rules (ValueError); none by default."""

    @classmethod
    def constrain(cls, values: dict[str, float]) -> dict[str, float]:
        """Map a point of the evolvable box onto the valid set (for :meth:`check`'s rules);
        the identity by default."""
        return values

    def to_vector(self) -> np.ndarray:
        """The flat float64 vector the controller reads: fields in declaration order."""
        return np.array([getattr(self, f.name) for f in fields(self)], dtype=np.float64)

    @classmethod
    def index(cls, name: str) -> int:
        """Slot of field ``name`` in :meth:`to_vector` (for module constants of a kernel)."""
        names = [f.name for f in fields(cls)]
        if name not in names:
            raise ValueError(f"{cls.__name__} has no parameter {name!r}")
        return names.index(name)

    @classmethod
    def evolvable(cls) -> list[str]:
        """Names of the fields CMA-ES searches, in a fixed order."""
        return [f.name for f in fields(cls) if f.metadata["evolve"]]

    @classmethod
    def bounds(cls) -> tuple[np.ndarray, np.ndarray]:
        """(low, high) arrays of the evolvable fields' declared ranges."""
        rng = [f.metadata["range"] for f in fields(cls) if f.metadata["evolve"]]
        return np.array([r[0] for r in rng]), np.array([r[1] for r in rng])

    @classmethod
    def describe(cls) -> list[dict[str, Any]]:
        """Name, unit, default, range and evolvability of every field."""
        return [{"name": f.name, "unit": f.metadata["unit"], "default": f.default,
                 "range": list(f.metadata["range"]), "evolve": f.metadata["evolve"]}
                for f in fields(cls)]

    def to_dict(self) -> dict[str, Any]:
        return {"algo": self.algo, **asdict(self)}

    def save(self, path: str | Path) -> None:
        """JSON with the algorithm named so that the file loads in a fresh process (a
        plugin known only by module:name is saved under that)."""
        Path(path).write_text(json.dumps({**self.to_dict(), "algo": _algo_spec(self)},
                                         indent=2) + "\n")


def contract_problem(cls: Any) -> str | None:
    """What makes ``cls`` unusable as a parameter class, or None."""
    if not isinstance(cls, type) or not issubclass(cls, ParamSet):
        return f"parameter class {cls!r} does not derive from traffic_algos.paramset.ParamSet"
    if not is_dataclass(cls) or not cls.__dataclass_params__.frozen:
        return f"parameter class {cls.__name__} must be a @dataclass(frozen=True)"
    names = [f.name for f in fields(cls)]
    if not names or names[0] != REQUIRED_FIELDS[0]:
        return (f"parameter class {cls.__name__} must declare {REQUIRED_FIELDS[0]!r} (the "
                "preferred speed) as its first field")
    for f in fields(cls):
        meta = f.metadata
        if "range" not in meta or "unit" not in meta or "evolve" not in meta:
            return (f"parameter {f.name!r} of {cls.__name__} declares no range "
                    f"(make it with param(default, low, high, unit))")
        lo, hi = meta["range"]
        if not (isinstance(lo, (int, float)) and isinstance(hi, (int, float))
                and math.isfinite(lo) and math.isfinite(hi) and lo < hi):
            return f"parameter {f.name!r} of {cls.__name__} has a bad range {meta['range']!r} (need finite low < high)"
    if not cls.evolvable():
        return f"parameter class {cls.__name__} has no evolvable parameter"
    try:
        vec = cls().to_vector()
    except ValueError as exc:
        return f"the defaults of {cls.__name__} are invalid: {exc}"
    if not isinstance(vec, np.ndarray) or vec.dtype != np.float64 or vec.ndim != 1:
        return f"{cls.__name__}.to_vector() must return a 1-D float64 array"
    return None

"""The algorithm registry: every traffic algorithm — CV, FIFO, MVP and a user's own — is an
:class:`Algorithm` found by one lookup, :func:`get_algorithm`.

An algorithm is a parameter class (a :class:`~traffic_algos.paramset.ParamSet`) plus a
controller with the one shared signature
``controller(prm, pos, vel, target, nb_pos, nb_vel, n_nb, out)``.  It is named on the
command line as

- a built-in name (``cv``, ``fifo``, ``mvp``),
- the name of an entry point in the group ``uavtraffic.algorithms`` (an installed
  package declares ``theirs = "their_pkg.module:ALGORITHM"``), or
- ``package.module:name`` directly (importable from the current environment).

The built-ins are named by the same ``module:name`` strings a plugin's entry point holds;
nothing else about them is special.  Loading checks the contract up front (a parameter
class with declared ranges, a controller taking the eight arguments and answering a trial
call with a finite velocity) and reports any breach as one :class:`PluginError` line.
"""
from __future__ import annotations

import importlib
import inspect
import math
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from logs.errors import UsageError
from traffic_algos.algorithms.paramset import ParamSet, contract_problem, set_algo_spec

ENTRY_POINT_GROUP = "uavtraffic.algorithms"
BUILTINS = {"cv": "traffic_algos.algorithms.builtin:CV", "fifo": "traffic_algos.algorithms.builtin:FIFO",
            "mvp": "traffic_algos.algorithms.mvp:MVP"}
SIGNATURE = ("prm", "pos", "vel", "target", "nb_pos", "nb_vel", "n_nb", "out")


class PluginError(UsageError):
    """An algorithm that cannot be used: one line naming the plugin and what is wrong (the
    user named or installed it, so the CLI reports it as bad input, exit 2)."""


@dataclass(eq=False)
class Algorithm:
    """A traffic algorithm: its name, parameter class and controller."""

    name: str
    params: type[ParamSet]
    controller: Callable
    description: str = ""
    source: str = field(default="", compare=False)   # filled by the registry
    spec: str = field(default="", compare=False)     # module:name it was loaded by, if so

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name.isidentifier():
            raise PluginError(f"algorithm name {self.name!r} must be an identifier")
        problem = contract_problem(self.params)
        if problem:
            raise PluginError(f"algorithm {self.name!r}: {problem}")
        if not self.params.algo:
            self.params.algo = self.name      # the class's sets save and load under this name
        elif self.params.algo != self.name:
            raise PluginError(f"algorithm {self.name!r}: parameter class {self.params.__name__} "
                              f"already belongs to algorithm {self.params.algo!r}")
        _BY_CLASS[self.params] = self

    @property
    def is_numba(self) -> bool:
        """True if the controller is a numba function (full speed in the fast path)."""
        return _is_dispatcher(self.controller)

    def defaults(self) -> ParamSet:
        return self.params()


_BY_CLASS: dict[type, Algorithm] = {}
_LOADED: dict[str, Algorithm] = {}        # by spec and by name
_CHECKED: set[int] = set()


def _is_dispatcher(fn: Any) -> bool:
    try:
        from numba.core.dispatcher import Dispatcher
    except ImportError:   # pragma: no cover - numba is a dependency
        return False
    return isinstance(fn, Dispatcher)


def _entry_points() -> dict[str, Any]:
    from importlib.metadata import entry_points

    return {ep.name: ep for ep in entry_points(group=ENTRY_POINT_GROUP)}


def _import_object(spec: str, what: str) -> Any:
    module, _, attr = spec.partition(":")
    if not module or not attr:
        raise PluginError(f"{what}: {spec!r} is not of the form package.module:name")
    try:
        obj = importlib.import_module(module)
    except Exception as exc:   # any failure of a plugin's import is the plugin's
        raise PluginError(f"{what}: cannot import {module!r}: {type(exc).__name__}: {exc}") from None
    for part in attr.split("."):
        try:
            obj = getattr(obj, part)
        except AttributeError:
            raise PluginError(f"{what}: module {module!r} has no {attr!r}") from None
    return obj


def _as_algorithm(obj: Any, what: str) -> Algorithm:
    if isinstance(obj, PluginError):
        raise obj
    if not isinstance(obj, Algorithm):
        raise PluginError(f"{what}: {obj!r} is not a traffic_algos.registry.Algorithm")
    return obj


def get_algorithm(spec: str, check: bool = False) -> Algorithm:
    """The algorithm named by ``spec`` (built-in name, entry point name or module:name);
    with ``check``, also the controller's trial call (see :func:`check_controller`).
    PluginError (a ValueError) with one line if it cannot be used."""
    if not isinstance(spec, str) or not spec:
        raise PluginError(f"unknown algorithm {spec!r}; {_choices()}")
    alg = _LOADED.get(spec)
    if alg is None:
        alg = _load(spec)
    if check and id(alg) not in _CHECKED:
        check_controller(alg)
        _CHECKED.add(id(alg))
    return alg


def _load(spec: str) -> Algorithm:
    if spec in BUILTINS:
        alg = _as_algorithm(_import_object(BUILTINS[spec], f"built-in algorithm {spec!r}"), spec)
        alg.source = f"built-in ({BUILTINS[spec]})"
    elif ":" in spec:
        what = f"algorithm plugin {spec!r}"
        alg = _as_algorithm(_import_object(spec, what), what)
        alg.source = alg.source or f"module {spec}"
        alg.spec = alg.spec or spec
    else:
        ep = _entry_points().get(spec)
        if ep is None:
            for known in _LOADED.values():    # loaded earlier by module:name
                if known.name == spec:
                    return known
            raise PluginError(f"unknown algorithm {spec!r}; {_choices()}")
        what = f"algorithm plugin {spec!r} (entry point {ep.value})"
        try:
            obj = ep.load()
        except Exception as exc:
            raise PluginError(f"{what}: failed to import: {type(exc).__name__}: {exc}") from None
        alg = _as_algorithm(obj, what)
        if alg.name != spec:
            raise PluginError(f"{what}: the entry point is named {spec!r} but the algorithm "
                              f"calls itself {alg.name!r}")
        dist = getattr(ep, "dist", None)
        alg.source = f"entry point ({ep.value}{', ' + dist.name if dist else ''})"
    if alg.name in BUILTINS and spec not in (alg.name, BUILTINS[alg.name]):
        raise PluginError(f"algorithm plugin {spec!r}: the name {alg.name!r} is taken by the built-in")
    other = _LOADED.get(alg.name)
    if other is not None and other is not alg:
        raise PluginError(f"algorithm plugin {spec!r}: another algorithm is already named {alg.name!r}")
    _LOADED[spec] = _LOADED[alg.name] = alg
    return alg


def loading_spec(params: ParamSet) -> str:
    """What a saved set names as its algorithm: the plain name if the registry finds it
    by name (built-in, entry point), else the module:name it was loaded by, so that the
    file loads again in a process that has not seen the plugin yet."""
    alg = _BY_CLASS.get(type(params))
    if alg is None or alg.name in BUILTINS or alg.name in _entry_points() or not alg.spec:
        return params.algo
    return alg.spec


set_algo_spec(loading_spec)        # ParamSet.save names a module:name plugin by its spec


def algorithm_of(params: ParamSet) -> Algorithm:
    """The algorithm a parameter set belongs to."""
    alg = _BY_CLASS.get(type(params))
    if alg is None:
        alg = get_algorithm(params.algo) if params.algo else None
    if alg is None or alg.params is not type(params):
        raise PluginError(f"no algorithm owns parameter class {type(params).__name__}: define "
                          "its Algorithm in the same module or register an entry point")
    return alg


def _choices() -> str:
    names = list(BUILTINS) + [n for n in sorted(_entry_points()) if n not in BUILTINS]
    return f"choose one of {', '.join(names)} or give package.module:name"


def check_controller(alg: Algorithm) -> None:
    """The controller takes the eight arguments of the contract and answers a trial call
    (no neighbour, then one) with a finite velocity; PluginError otherwise."""
    fn = alg.controller
    what = f"algorithm {alg.name!r}"
    if not callable(fn):
        raise PluginError(f"{what}: controller {fn!r} is not callable")
    py = getattr(fn, "py_func", fn)
    try:
        sig = inspect.signature(py)
    except (TypeError, ValueError):
        sig = None
    if sig is not None:
        positional = (inspect.Parameter.POSITIONAL_ONLY, inspect.Parameter.POSITIONAL_OR_KEYWORD)
        args = list(sig.parameters.values())
        if len(args) != len(SIGNATURE) or any(a.kind not in positional for a in args):
            raise PluginError(f"{what}: controller {getattr(py, '__name__', fn)}{sig} has the wrong "
                              f"signature; it must be controller({', '.join(SIGNATURE)})")
    prm = alg.defaults().to_vector()
    pos, vel, tgt = np.array([0.0, 0.0, -20.0]), np.array([1.0, 0.0, 0.0]), np.array([50.0, 10.0, -20.0])
    nb_pos = np.array([[20.0, 1.0, -20.0]])
    nb_vel = np.array([[-1.0, 0.0, 0.0]])
    for n_nb in (0, 1):
        out = np.zeros(3)
        try:
            fn(prm, pos, vel, tgt, nb_pos, nb_vel, n_nb, out)
        except Exception as exc:
            msg = str(exc).strip().splitlines()
            raise PluginError(f"{what}: controller failed on a trial call ({n_nb} neighbours): "
                              f"{type(exc).__name__}: {msg[0] if msg else ''}") from None
        if not all(math.isfinite(x) for x in out):
            raise PluginError(f"{what}: controller returned a non-finite velocity {out.tolist()} "
                              f"on a trial call ({n_nb} neighbours)")


def list_algorithms() -> tuple[list[Algorithm], list[str]]:
    """Every algorithm installed (built-ins, then entry points) and one error line per
    entry point that cannot be loaded."""
    algs, errors = [], []
    eps = _entry_points()
    for name in sorted(set(eps) & set(BUILTINS)):
        errors.append(f"algorithm plugin {name!r} (entry point {eps[name].value}) is ignored: "
                      "the name is taken by the built-in")
    for name in list(BUILTINS) + sorted(n for n in eps if n not in BUILTINS):
        try:
            algs.append(get_algorithm(name, check=True))
        except PluginError as exc:
            errors.append(str(exc))
    return algs, errors

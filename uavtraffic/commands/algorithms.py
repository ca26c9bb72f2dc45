"""``uavtraffic algorithms`` and the ``--algo`` argument every command shares."""
from __future__ import annotations

import argparse
import json
import sys

from traffic_algos.algorithms.registry import Algorithm, PluginError, get_algorithm, list_algorithms

_NOTED: set[str] = set()


def algo_type(fast_path: bool = True):
    """An argparse type for ``--algo``: a built-in name, an installed plugin's name or
    ``package.module:name``, loaded and checked now (bad plugins: one line, exit 2).
    Returns the spec string (what subprocesses and checkpoints are given).  With
    ``fast_path``, a plain-Python controller is announced once."""
    def parse(text: str) -> str:
        try:
            alg = get_algorithm(text, check=True)
        except PluginError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None
        if fast_path:
            note_python_controller(alg)
        return text
    return parse


def note_python_controller(alg: Algorithm, stream=sys.stderr) -> None:
    """Say once per process that ``alg`` runs as Python in the fast path."""
    if alg.is_numba or alg.name in _NOTED:
        return
    _NOTED.add(alg.name)
    stream.write(f"uavtraffic: note: algorithm {alg.name!r} has a plain-Python controller; the "
                 "fast path runs it as Python, far slower than a numba one (decorate it with "
                 "@numba.njit for full speed)\n")
    stream.flush()


def add_algo_arg(p: argparse.ArgumentParser, default: str | None = "cv",
                 fast_path: bool = True, default_text: str | None = None) -> None:
    """``--algo NAME|module:name`` with the registry's check (``default_text``: what the
    help says the default is, when it is not a fixed name)."""
    shown = default_text or default
    p.add_argument("--algo", type=algo_type(fast_path), default=default, metavar="ALGO",
                   help="traffic algorithm: cv, fifo, mvp, an installed plugin's name or "
                        "package.module:name (list them: uavtraffic algorithms)"
                        + (f"; default {shown}" if shown else ""))


def describe(alg: Algorithm) -> dict:
    return {"name": alg.name, "source": alg.source, "numba": alg.is_numba,
            "description": alg.description, "params_class": alg.params.__qualname__,
            "parameters": alg.params.describe()}


def cmd_algorithms(args: argparse.Namespace) -> int:
    if args.algo:
        algs, errors = [get_algorithm(args.algo, check=True)], []
    else:
        algs, errors = list_algorithms()
    for e in errors:
        sys.stderr.write(f"uavtraffic algorithms: error: {e}\n")
    if args.json:
        print(json.dumps({"algorithms": [describe(a) for a in algs], "errors": errors}))
        return 2 if errors else 0
    for a in algs:
        kind = "numba" if a.is_numba else "plain Python (slow in the fast path)"
        print(f"{a.name}  —  {a.description}\n  from {a.source}; controller: {kind}; "
              f"parameters: {a.params.__qualname__}")
        print(f"  {'parameter':<18} {'unit':<6} {'default':>9}  {'range':<17} evolved")
        for f in a.params.describe():
            lo, hi = f["range"]
            print(f"  {f['name']:<18} {f['unit']:<6} {f['default']:>9g}  [{lo:g}, {hi:g}]".ljust(56)
                  + (" yes" if f["evolve"] else " no"))
        print()
    return 2 if errors else 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("algorithms", help="list the traffic algorithms (built-in and plugins)",
                       description="List every installed traffic algorithm with its parameters, "
                       "units, defaults and declared ranges; plugins that fail to load are "
                       "reported (exit 2).")
    p.add_argument("algo", nargs="?", default=None,
                   help="show only this one (a name or package.module:name)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=cmd_algorithms)

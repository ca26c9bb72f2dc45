"""The fast path's tick loop, compiled once per controller.

:func:`tick_loop` is written once, as plain Python taking the controller as its first
argument.  For a numba controller it is compiled with that controller built in, so the
call is direct (inlined like any numba callee) and the loop runs at full speed: the
template's source is written to a small generated module that imports the controller by
name, and numba caches that module like any other (numba cannot cache a function that
takes another jitted function as an argument).  The module's file name carries a hash of
the template, the controller's module and our own kernels, so editing any of them gives a
fresh compile instead of a stale cache.  A controller that is not importable by name
(a closure, ``__main__``) gets the same loop compiled in-process, uncached.  A
plain-Python controller runs the template as Python (the numba kernels it calls still run
compiled): the same semantics, much slower.
"""
from __future__ import annotations

import functools
import hashlib
import importlib
import importlib.util
import inspect
import math
import os
import re
import sys
import tempfile
import time
from pathlib import Path
from typing import Callable

import numba
import numpy as np

from sitl.radio import build_rx_lists, gather_neighbours
from sitl.world import draw_outer_kicks, gps_step_inplace, vehicle_kinematics
from traffic_algos.algorithms.controllers import floor_guard
from traffic_algos.sim.faults import fault_setpoint, filter_receptions

NEED_TARGETS, NEED_RADIO, CTRL_RAISED, CTRL_NONFINITE = 1, 2, 3, 4
__all__ = ["np", "math", "build_rx_lists", "gather_neighbours", "gps_step_inplace",
           "draw_outer_kicks", "vehicle_kinematics", "floor_guard", "fault_setpoint", "filter_receptions", "NEED_TARGETS", "NEED_RADIO", "CTRL_RAISED",
           "CTRL_NONFINITE"]


def tick_loop(ctrl, k0, k1, prm, hold_alt, floor_z, pos, vel, gerr_p, gerr_v, vsp, active,
              veh, outer_std, sigma_gps, steps_per_tick, r_target, tgt_table, tgt_idx,
              tgt_fill, snap, ptr, idx, valid, delay, timeout, radio, stamp, nb_pos, nb_vel,
              sample_every, s_t, s_pos, s_vel, s_last, s_next, rng,
              roles, fail_tick, hold_tick, silent_tick, straight, hold_pt, extra_loss):
    """Advance ticks k0..k1−1 in place; returns (next tick, samples written, status, aux,
    n_nb).  A tick that needs more targets or radio room returns before it changes
    anything (aux = radio capacity needed), so Python can make room and resume at the same
    tick.  A controller that raises or writes a non-finite velocity stops the loop at once
    (aux = the agent, n_nb its neighbour count; its inputs are still in place).  With
    ``roles``, the fault roles of :mod:`traffic_algos.faults` apply (silent vehicles, extra
    loss, failed / holding / non-cooperative agents)."""
    n = pos.shape[0]
    v_max, a_max, tau, dt, period = veh[0], veh[1], veh[2], veh[3], veh[4]
    r2 = r_target * r_target
    est_p = np.empty(3)
    est_v = np.empty(3)
    out = np.empty(3)
    kick = np.zeros((n, 3))
    ns = 0
    slots = snap.shape[0]
    for k in range(k0, k1):
        for i in range(n):                      # targets: never run out mid-tick
            if tgt_idx[i] + 1 >= tgt_fill[i]:
                return k, ns, NEED_TARGETS, 0, 0
        s = k % slots
        m = build_rx_lists(pos, radio[0], radio[1], radio[2], rng, ptr[s], idx[s])
        if m < 0:                               # nothing done yet this tick: grow, redo
            return k, ns, NEED_RADIO, -m, 0
        if roles:                               # silent vehicles, extra loss
            filter_receptions(k, silent_tick, extra_loss, rng, ptr[s], idx[s])
        for i in range(n):                      # arrivals, then the broadcast snapshot
            d2 = 0.0
            for c in range(3):
                e = pos[i, c] + gerr_p[i, c] - tgt_table[i, tgt_idx[i], c]
                d2 += e * e
            if d2 < r2:
                tgt_idx[i] += 1
            for c in range(3):
                snap[s, i, c] = pos[i, c] + gerr_p[i, c]
                snap[s, i, 3 + c] = vel[i, c] + gerr_v[i, c]
                snap[s, i, 6 + c] = tgt_table[i, tgt_idx[i], c]
        valid[s] = True
        for i in range(n):                      # controllers on delayed neighbour tables
            if not active[i]:
                continue
            stamp_val = k * n + i + 1
            n_nb = gather_neighbours(i, k, delay, timeout, snap, ptr, idx, valid, stamp,
                                     stamp_val, nb_pos, nb_vel)
            for c in range(3):
                est_p[c] = snap[s, i, c]
                est_v[c] = snap[s, i, 3 + c]
            role = 0
            if roles:
                role = fault_setpoint(i, k, fail_tick, hold_tick, straight, hold_pt, est_p,
                                      est_v, tgt_table[i, tgt_idx[i]], prm[0], tau, out)
                if role == 2:
                    continue
            if role == 0:
                try:
                    ctrl(prm, est_p, est_v, tgt_table[i, tgt_idx[i]], nb_pos, nb_vel, n_nb, out)
                except Exception:
                    return k, ns, CTRL_RAISED, i, n_nb
                if not (math.isfinite(out[0]) and math.isfinite(out[1]) and math.isfinite(out[2])):
                    return k, ns, CTRL_NONFINITE, i, n_nb
            for c in range(3):
                vsp[i, c] = out[c]
            if hold_alt:
                vsp[i, 2] = 0.0
            else:
                floor_guard(vsp[i], est_p, floor_z)
        for st in range(steps_per_tick):
            draw_outer_kicks(kick, active, outer_std, rng)
            vehicle_kinematics(pos, vel, gerr_v, vsp, active, v_max, a_max, tau, dt,
                               outer_std, kick)
            g = k * steps_per_tick + st + 1
            if g % sample_every == 0:
                s_t[ns] = g * dt
                for i in range(n):
                    for c in range(3):
                        s_pos[ns, i, c] = pos[i, c]
                        s_vel[ns, i, c] = vel[i, c]
                        s_last[ns, i, c] = tgt_table[i, tgt_idx[i] - 1, c]
                        s_next[ns, i, c] = tgt_table[i, tgt_idx[i], c]
                ns += 1
        gps_step_inplace(gerr_p, gerr_v, sigma_gps, period, rng)
    return k1, ns, 0, 0, 0


_LOOPS: dict[int, Callable] = {}


def loop_for(ctrl: Callable) -> Callable:
    """The tick loop for ``ctrl``, called as ``loop(k0, k1, prm, …)`` (template order)."""
    loop = _LOOPS.get(id(ctrl))
    if loop is None:
        from numba.core.dispatcher import Dispatcher

        if not isinstance(ctrl, Dispatcher):
            loop = functools.partial(tick_loop, ctrl)
        else:
            name = _importable_name(ctrl)
            loop = (_generated(ctrl, *name) if name
                    else functools.partial(numba.njit(error_model="numpy")(tick_loop), ctrl))
        _LOOPS[id(ctrl)] = loop
    return loop


def _importable_name(ctrl) -> tuple[str, str] | None:
    """(module, attribute) under which ``ctrl`` can be imported again, or None."""
    py = ctrl.py_func
    mod, qual = py.__module__, py.__qualname__
    if mod == "__main__" or "<" in qual or "." in qual:
        return None
    try:
        if getattr(importlib.import_module(mod), qual, None) is ctrl:
            return mod, qual
    except Exception:
        return None
    return None


def kernel_dir() -> Path:
    """Where generated loops live: $UAVTRAFFIC_KERNEL_DIR, else the user cache directory
    (a temporary one if that is not writable)."""
    env = os.environ.get("UAVTRAFFIC_KERNEL_DIR")
    base = Path(env) if env else Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "uavtraffic" / "kernels"
    for d in (base, Path(tempfile.gettempdir()) / f"uavtraffic-kernels-{os.getuid()}"):
        try:
            d.mkdir(parents=True, exist_ok=True)
            if os.access(d, os.W_OK):
                return d
        except OSError:
            continue
    raise OSError("no writable directory for the fast path's compiled kernels")


def _source(mod: str, name: str) -> str:
    body = inspect.getsource(tick_loop)
    body = body.replace("def tick_loop(ctrl, ", "def run_ticks(", 1)
    return (f'"""Generated by traffic_algos.tickloop: the fast-path tick loop with controller '
            f'{mod}:{name} built in.  Do not edit."""\n'
            "import numba\n\n"
            "from traffic_algos.tickloop import *  # noqa: F401,F403  (the loop's kernels)\n"
            f"from {mod} import {name} as ctrl\n\n\n"
            "@numba.njit(cache=True, error_model=\"numpy\")\n" + body)


def _fingerprint(src: str, mod: str) -> str:
    """Hash of the generated source, numba/Python versions and every source file the
    compiled loop may inline: the controller's package directory, traffic_algos, sitl."""
    h = hashlib.sha256(src.encode())
    h.update(f"{numba.__version__} {sys.version}".encode())
    dirs = {Path(__file__).parent, Path(inspect.getfile(build_rx_lists.py_func)).parent}
    m = sys.modules.get(mod)
    if m is not None and getattr(m, "__file__", None):
        dirs.add(Path(m.__file__).parent)
    for d in sorted(dirs):
        for f in sorted(d.glob("*.py")):
            h.update(f.name.encode())
            h.update(f.read_bytes())
    return h.hexdigest()[:16]


def _generated(ctrl, mod: str, name: str) -> Callable:
    src = _source(mod, name)
    stem = "ticks_" + re.sub(r"\W", "_", f"{mod}_{name}")
    digest = _fingerprint(src, mod)
    d = kernel_dir()
    path = d / f"{stem}_{digest}.py"
    if not path.exists():          # never rewrite: a new mtime would void numba's cache
        tmp = d / f".{path.name}.{os.getpid()}.tmp"
        tmp.write_text(src)
        os.replace(tmp, path)
        _remove_stale(d, stem, path)
    _mark_used(path)
    modname = f"_uavtraffic_{path.stem}"
    module = sys.modules.get(modname)
    if module is None:
        spec = importlib.util.spec_from_file_location(modname, path)
        module = importlib.util.module_from_spec(spec)
        sys.modules[modname] = module
        spec.loader.exec_module(module)
    return module.run_ticks


STALE_AFTER_S = 30 * 86400   # a generation no process has loaded for this long is removed


def _marker(path: Path) -> Path:
    return path.with_name(f".{path.stem}.used")


def _mark_used(path: Path) -> None:
    """Record that a process loads this generation now (the loop's own file keeps its
    mtime: numba's cache is keyed on it)."""
    try:
        _marker(path).touch()
    except OSError:
        pass


def _last_use(path: Path) -> float:
    for f in (_marker(path), path):
        try:
            return f.stat().st_mtime
        except OSError:
            continue
    return 0.0


def _remove_stale(d: Path, stem: str, keep: Path, now: float | None = None) -> None:
    """Drop generations of one controller's loop (and their numba cache files) that no
    process has loaded for STALE_AFTER_S.  Other versions or checkouts sharing the kernel
    directory keep theirs: their generations are in use, so they are not removed."""
    now = time.time() if now is None else now
    for old in d.glob(f"{stem}_*.py"):
        if old == keep or not re.fullmatch(rf"{re.escape(stem)}_[0-9a-f]{{16}}\.py", old.name):
            continue
        if now - _last_use(old) < STALE_AFTER_S:
            continue
        for f in [old, _marker(old), *(d / "__pycache__").glob(f"{old.stem}.*")]:
            try:
                f.unlink()
            except OSError:
                pass

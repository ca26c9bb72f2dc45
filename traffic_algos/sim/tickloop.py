"""The fast path's tick loop: its state as data, compiled once per controller.

:func:`tick_loop` is written once, as numba code taking the controller, the fleet's state
and the run's constants as a few named tuples (:class:`World`, :class:`Model`,
:class:`Targets`, :class:`Ring`, :class:`SampleBuf`, :class:`Faults`).  ``faults`` is
either a :class:`Faults` or ``None``: numba compiles one specialisation per type, and in the
``None`` one the fault branches are pruned at compile time, so the variant is chosen once,
by the run's configuration, not per tick.

For a numba controller the loop runs with that controller built in, so the call is direct
(inlined like any numba callee).  numba cannot cache a function that takes another jitted
function as an argument, so each controller gets a small generated module of a few fixed
lines (:func:`_source`) whose cached ``run_ticks`` calls :func:`tick_loop` with the
controller imported by name; numba caches that module like any other.  Its file name
carries a hash of the packages the compiled loop may inline, so editing any of them gives
a fresh compile instead of a stale cache.  A controller that is not importable by name (a
closure, ``__main__``) gets the same loop compiled in-process, uncached.  A plain-Python
controller runs the loop as Python (the numba kernels it calls still run compiled): the
same semantics, much slower.

Cost of the named tuples, measured against the former 43 positional arguments (CPU time,
alternating runs, load 7 on 2 cores, N = 100, 625 s, 3 seeds, best of each): a call takes
31 µs instead of 22 µs (≈ 160 calls per run: 0.2 %), and a whole run 0–5 % more (CV
940 against 992×, FIFO 711 against 719×, MVP 898 against 901× in the last pair; the
spread between pairs was larger than that).  Kept: the difference is within the noise of
that machine; re-measure on a quiet one.
"""
from __future__ import annotations

import contextlib
import functools
import hashlib
import importlib
import importlib.util
import os
import re
import sys
import tempfile
import time
import types
from pathlib import Path
from typing import Callable, NamedTuple

import numba
import numpy as np

from logs.grid import grid_layout
from sitl.radio import build_rx_lists, gather_neighbours
from sitl.world import fleet_segment, gps_step_inplace
from traffic_algos.algorithms.controllers import agent_setpoint, altitude_rule
from traffic_algos.sim.faults import fault_setpoint, filter_receptions

NEED_TARGETS, NEED_RADIO, CTRL_NONFINITE = 1, 2, 3


class World(NamedTuple):
    """The fleet's state (true and GPS error), changed in place, and its setpoints."""

    pos: np.ndarray        # (n, 3) m, NED, true
    vel: np.ndarray        # (n, 3) m/s, true
    gerr_p: np.ndarray     # (n, 3) m, GPS error
    gerr_v: np.ndarray     # (n, 3) m/s
    vsp: np.ndarray        # (n, 3) m/s, the setpoints held for a tick
    active: np.ndarray     # (n,) bool
    progress: np.ndarray   # (2,) int: the tick in progress, samples written before it


class Model(NamedTuple):
    """The run's constants."""

    prm: np.ndarray        # the algorithm's parameter vector
    veh: np.ndarray        # v_max m/s, a_max m/s², tau s, dt s, control period s
    outer_std: np.ndarray  # (3,) per-step outer-noise std, m/s
    sigma_gps: np.ndarray  # (3,) GPS noise
    steps_per_tick: int
    sample_every: int      # integration steps between samples
    r_target: float        # m, capture radius (own estimate)
    hold_alt: bool         # 2D: the setpoint's vertical part is 0
    floor_z: float         # m, NED, the 3D arena's floor
    seg_coef: np.ndarray   # (steps_per_tick + 1, 3, 5) segment coefficients (sitl.world)
    seg_margin: np.ndarray  # (steps_per_tick + 1,) m/s


class Targets(NamedTuple):
    """Per agent the drawn targets (row tgt_idx is the current one) and how many."""

    table: np.ndarray      # (n, width, 3) m
    idx: np.ndarray        # (n,) int
    fill: np.ndarray       # (n,) int


class Ring(NamedTuple):
    """The radio's delay line (:class:`sitl.radio.RadioRing`) and the neighbour table."""

    snap: np.ndarray       # (slots, n, 9) broadcast estimate, velocity, target
    ptr: np.ndarray        # (slots, n + 1) CSR receivers
    idx: np.ndarray        # (slots, capacity) senders
    valid: np.ndarray      # (slots,) bool
    delay: int             # ticks
    timeout: int           # ticks
    radio: np.ndarray      # r_c m, loss ratio, loss distance m
    stamp: np.ndarray      # (n,) int, senders taken (gather_neighbours)
    nb_pos: np.ndarray     # (n, 3) one agent's neighbour table
    nb_vel: np.ndarray


class SampleBuf(NamedTuple):
    """Where samples go (true state, last and next target), from row 0."""

    t: np.ndarray
    pos: np.ndarray
    vel: np.ndarray
    last: np.ndarray
    next: np.ndarray


class Faults(NamedTuple):
    """Fault roles per agent (:mod:`traffic_algos.sim.faults`)."""

    fail_tick: np.ndarray
    hold_tick: np.ndarray
    silent_tick: np.ndarray
    straight: np.ndarray
    hold_pt: np.ndarray    # (n, 3) m, written when the autopilot starts holding
    extra_loss: float


@numba.njit(error_model="numpy", inline="always")
def tick_loop(ctrl, k0, k1, w, mdl, tg, ring, smp, faults, noise, rng):
    """Advance ticks k0..k1−1 in place; returns (next tick, samples written, status, aux,
    n_nb).  A tick that needs more targets or radio room returns before it changes
    anything (aux = radio capacity needed), so Python can make room and resume at the same
    tick.  A controller that writes a non-finite velocity stops the loop at once (aux = the
    agent, n_nb its neighbour count; its inputs are still in place); one that raises
    propagates its exception, with ``w.progress`` telling the tick and the samples written
    (a try block around the inlined controller cost 5–8 % of FIFO's and MVP's runs).  With
    ``faults`` (not None), the fault roles of :mod:`traffic_algos.sim.faults` apply (silent
    vehicles, extra loss, failed / holding / non-cooperative agents).  ``noise`` is the
    wind noise's generator state (:mod:`sitl.normal`), ``rng`` numpy's generator for the
    GPS noise and the radio's losses."""
    # Every field in a local first: a named tuple's array read inside a loop is a reference
    # count increment and decrement (atomic) per read.
    pos, vel, gerr_p, gerr_v, vsp, active = w.pos, w.vel, w.gerr_p, w.gerr_v, w.vsp, w.active
    prm, veh, outer_std, sigma_gps = mdl.prm, mdl.veh, mdl.outer_std, mdl.sigma_gps
    steps_per_tick, sample_every, hold_alt, floor_z = (mdl.steps_per_tick, mdl.sample_every,
                                                        mdl.hold_alt, mdl.floor_z)
    tgt_table, tgt_idx, tgt_fill = tg.table, tg.idx, tg.fill
    snap, ptr, idx, valid, delay, timeout = (ring.snap, ring.ptr, ring.idx, ring.valid,
                                             ring.delay, ring.timeout)
    radio, stamp, nb_pos, nb_vel = ring.radio, ring.stamp, ring.nb_pos, ring.nb_vel
    s_t, s_pos, s_vel, s_last, s_next = smp.t, smp.pos, smp.vel, smp.last, smp.next
    if faults is not None:
        fail_tick, hold_tick, silent_tick = faults.fail_tick, faults.hold_tick, faults.silent_tick
        straight, hold_pt, extra_loss = faults.straight, faults.hold_pt, faults.extra_loss
    seg_coef, seg_margin = mdl.seg_coef, mdl.seg_margin
    n = pos.shape[0]
    v_max, a_max, tau, dt, period = veh[0], veh[1], veh[2], veh[3], veh[4]
    r2 = mdl.r_target * mdl.r_target
    est_p = np.empty(3)
    est_v = np.empty(3)
    tgt = np.empty(3)       # a copy, not a view of the table: a view costs reference counts
    out = np.empty(3)
    ns = 0
    slots = snap.shape[0]
    progress = w.progress
    for k in range(k0, k1):
        progress[0] = k                         # where a raising controller stopped us
        progress[1] = ns
        for i in range(n):                      # targets: never run out mid-tick
            if tgt_idx[i] + 1 >= tgt_fill[i]:
                return k, ns, NEED_TARGETS, 0, 0
        s = k % slots
        m = build_rx_lists(pos, radio[0], radio[1], radio[2], rng, ptr[s], idx[s])
        if m < 0:                               # nothing done yet this tick: grow, redo
            return k, ns, NEED_RADIO, -m, 0
        if faults is not None:                  # silent vehicles, extra loss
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
            n_nb = gather_neighbours(i, k, delay, timeout, snap, ptr, idx, valid, stamp,
                                     k * n + i + 1, nb_pos, nb_vel)
            for c in range(3):
                est_p[c] = snap[s, i, c]
                est_v[c] = snap[s, i, 3 + c]
                tgt[c] = snap[s, i, 6 + c]
            role = 0
            if faults is not None:
                role = fault_setpoint(i, k, fail_tick, hold_tick, straight, hold_pt, est_p,
                                      est_v, tgt, prm[0], tau, out)
                if role == 2:
                    continue
                if role == 1:
                    altitude_rule(out, est_p, hold_alt, 0.0, floor_z)
            if role == 0:
                ok = agent_setpoint(ctrl, prm, est_p, est_v, tgt, nb_pos, nb_vel, n_nb, hold_alt,
                                    0.0, floor_z, out)
                if not ok:
                    return k, ns, CTRL_NONFINITE, i, n_nb
            for c in range(3):
                vsp[i, c] = out[c]
        st = 0                                  # segments of steps between samples
        while st < steps_per_tick:
            g = k * steps_per_tick + st
            m = min(steps_per_tick - st, sample_every - g % sample_every)
            fleet_segment(pos, vel, gerr_v, vsp, active, v_max, a_max, tau, dt, outer_std, m,
                          seg_coef, seg_margin, noise)
            st += m
            g += m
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
    """The tick loop for ``ctrl``, called as ``loop(k0, k1, world, model, targets, ring,
    samples, faults, noise, rng)``."""
    loop = _LOOPS.get(id(ctrl))
    if loop is None:
        from numba.core.dispatcher import Dispatcher

        if not isinstance(ctrl, Dispatcher):
            loop = functools.partial(_python_loop(), ctrl)
        else:
            name = _importable_name(ctrl)
            loop = _generated(ctrl, *name) if name else functools.partial(tick_loop, ctrl)
        _LOOPS[id(ctrl)] = loop
    return loop


def _python_loop() -> Callable:
    """:func:`tick_loop` as Python, for a plain-Python controller: the same code with the
    Python versions of the helpers that receive the controller (numba cannot type a Python
    function as an argument); every other kernel it calls stays compiled."""
    py = tick_loop.py_func
    return types.FunctionType(py.__code__, {**py.__globals__, "agent_setpoint": agent_setpoint.py_func},
                              py.__name__, py.__defaults__, py.__closure__)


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
    """The generated module binding ``mod.name`` into the tick loop (fixed text, names
    filled in)."""
    return (f'"""Generated by traffic_algos.sim.tickloop: the fast-path tick loop with controller '
            f'{mod}:{name} built in.  Do not edit."""\n'
            "import numba\n\n"
            f"from {tick_loop.py_func.__module__} import tick_loop\n"
            f"from {mod} import {name} as ctrl\n\n\n"
            "@numba.njit(cache=True, error_model=\"numpy\")\n"
            "def run_ticks(k0, k1, world, model, targets, ring, samples, faults, noise, rng):\n"
            "    return tick_loop(ctrl, k0, k1, world, model, targets, ring, samples, faults, noise,\n"
            "                     rng)\n")


def _fingerprint(src: str, mod: str) -> str:
    """Hash of the generated source, numba/Python versions and every source file the
    compiled loop may inline: the whole packages of the controller, of this module, of
    the SITL's kernels and of the grid they share (numba's cache of the generated module
    checks only that module)."""
    h = hashlib.sha256(src.encode())
    h.update(f"{numba.__version__} {sys.version}".encode())
    files: set[Path] = set()
    for m in {__name__, build_rx_lists.py_func.__module__, grid_layout.py_func.__module__, mod}:
        files |= _package_files(m)
    for f in sorted(files):
        h.update(f.name.encode())
        h.update(f.read_bytes())
    return h.hexdigest()[:16]


def _package_files(modname: str) -> set[Path]:
    """The source files of ``modname``'s top-level package, or the module's own file if it
    is not in a package."""
    top = sys.modules.get(modname.split(".")[0])
    f = getattr(top, "__file__", None)
    if not f:
        return set()
    f = Path(f)
    return set(f.parent.rglob("*.py")) if f.name == "__init__.py" else {f}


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
    return CompileOnce(module.run_ticks, path.with_name(f".{path.stem}.lock"))


class CompileOnce:
    """A generated loop whose first call per variant (with and without faults) holds an
    exclusive lock on the loop's lock file.  Processes that start together on a cold
    cache (an evolution's or a validation's workers, a parallel test run) then compile
    the loop once; the others wait and load numba's cache when the lock frees, instead
    of each spending ~10 s of CPU compiling the same loop."""

    __slots__ = ("fn", "lock", "warm")

    def __init__(self, fn: Callable, lock: Path) -> None:
        self.fn = fn
        self.lock = lock
        self.warm: set[bool] = set()

    def __call__(self, k0, k1, world, model, targets, ring, samples, faults, noise, rng):
        variant = faults is None
        if variant in self.warm:
            return self.fn(k0, k1, world, model, targets, ring, samples, faults, noise, rng)
        with _exclusive(self.lock):
            out = self.fn(k0, k1, world, model, targets, ring, samples, faults, noise, rng)
        self.warm.add(variant)
        return out


@contextlib.contextmanager
def _exclusive(path: Path):
    """An exclusive advisory lock on ``path`` (none where fcntl is missing or the file
    cannot be opened: the lock only saves work, correctness does not depend on it)."""
    try:
        import fcntl
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    except (ImportError, OSError):
        yield
        return
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)      # closing releases the lock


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
        for f in [old, _marker(old), old.with_name(f".{old.stem}.lock"),
                  *(d / "__pycache__").glob(f"{old.stem}.*")]:
            try:
                f.unlink()
            except OSError:
                pass

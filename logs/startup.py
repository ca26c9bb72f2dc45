"""Start-up without the cyclic garbage collector's rescans.

Importing numpy, numba and pymavlink and loading numba's cached kernels allocate about a
million objects that live as long as the process.  The collector would scan them again
and again while they are created (every few hundred allocations) and at every full
collection later: 0.1 s of a 0.8 s ``uavtraffic sim --n 100``.  :func:`quiet_gc` pauses
it while that happens and then freezes what exists (``gc.freeze``: moved out of every
later collection, as long-lived objects should be)."""
from __future__ import annotations

import gc
import os
import time
from contextlib import contextmanager
from typing import Iterator

# A block slower than this compiled something: numba's compiler leaves ~0.5 million
# unreachable objects (IR, LLVM wrappers, > 50 MB), which a freeze would keep for good, so
# they are collected first (≈ 0.2 s, next to a compile's seconds).  A warm start (cached
# kernels, ≈ 0.4 s) leaves a few hundred and skips the collection.
COLLECT_AFTER_S = 1.0
THREAD_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "NUMBA_NUM_THREADS")


@contextmanager
def quiet_gc() -> Iterator[None]:
    """No cyclic collection inside the block; afterwards every object alive is frozen
    (after a collection if the block took longer than COLLECT_AFTER_S).  Nested uses leave
    the collector to the outermost one."""
    was_on = gc.isenabled()
    gc.disable()
    t0 = time.perf_counter()
    try:
        yield
    finally:
        if was_on:
            if time.perf_counter() - t0 > COLLECT_AFTER_S:
                gc.collect()
            gc.freeze()
            gc.enable()


def one_thread_per_library() -> None:
    """Every process of ours computes on one thread (evolutions run processes, not
    threads), so numeric libraries' thread pools would only cost start-up: OpenBLAS's took
    0.2 s of CPU of a 0.8 s `sim --n 100`.  Call before numpy is imported; a value the
    user set wins."""
    for var in THREAD_VARS:
        os.environ.setdefault(var, "1")

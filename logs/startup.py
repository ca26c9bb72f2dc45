"""Start-up without the cyclic garbage collector's rescans.

Importing numpy, numba and pymavlink and loading numba's cached kernels allocate about a
million objects that live as long as the process.  The collector would scan them again
and again while they are created (every few hundred allocations) and at every full
collection later: 0.1 s of a 0.8 s ``uavtraffic sim --n 100``.  :func:`quiet_gc` pauses
it while that happens and then freezes what exists (``gc.freeze``: moved out of every
later collection, as long-lived objects should be)."""
from __future__ import annotations

import gc
from contextlib import contextmanager
from typing import Iterator


@contextmanager
def quiet_gc() -> Iterator[None]:
    """No cyclic collection inside the block; afterwards every object alive is frozen.
    Nested uses leave the collector to the outermost one."""
    was_on = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was_on:
            gc.freeze()
            gc.enable()

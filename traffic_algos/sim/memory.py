"""How much memory a fast-path fleet needs, and how much the machine has, so that a fleet
too large for it is refused before anything is allocated."""
from __future__ import annotations

import os

# Per agent, measured from the arrays a `sim` run holds at once: the samples of one 10 s
# chunk and the metrics' copies of them (≈ 20 KB), the radio ring's reception lists and
# broadcast snapshots (≈ 5 KB), targets, state and scratch (≈ 1 KB); rounded up.
BYTES_PER_AGENT = 32 * 1024
BASE_BYTES = 300 * 1024 * 1024        # the interpreter, numpy, numba and compiled kernels
MEMORY_ENV = "UAVTRAFFIC_MEMORY_BYTES"  # memory the fast path may use (default: available)


def fleet_memory_bytes(n: int) -> int:
    """Estimated peak memory of a fast-path run with ``n`` agents."""
    return BASE_BYTES + BYTES_PER_AGENT * int(n)


def available_memory_bytes() -> int | None:
    """$UAVTRAFFIC_MEMORY_BYTES if set, else the kernel's MemAvailable; None if unknown."""
    env = os.environ.get(MEMORY_ENV)
    if env:
        try:
            return int(float(env))
        except ValueError:
            raise ValueError(f"{MEMORY_ENV} must be a number of bytes, got {env!r}") from None
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def largest_fleet(avail: int) -> int:
    return max(0, (avail - BASE_BYTES) // BYTES_PER_AGENT)


def memory_problem(n: int) -> str | None:
    """Why ``n`` agents do not fit in memory (one line), or None."""
    avail = available_memory_bytes()
    need = fleet_memory_bytes(n)
    if avail is None or need <= avail:
        return None
    return (f"{n} agents need about {need / 2**30:.1f} GiB, {avail / 2**30:.1f} GiB available: "
            f"at most {largest_fleet(avail)} agents fit (≈ {BYTES_PER_AGENT // 1024} KiB each)")

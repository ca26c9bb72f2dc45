"""Standard normal draws for numba loops: xoshiro256++ and a 256-layer ziggurat.

numpy's ``Generator.standard_normal`` costs 10–12 ns per draw on this project's machines,
called from numba or filling an array from Python, and the fast path draws the wind-like
noise of every vehicle every segment.  Here a draw is ≈ 1.5 ns when its state is held in
values (:func:`normal`: the loop keeps the four ``uint64`` words in registers; the common
branch is inlined, the rare ones are a call) and ≈ 10 ns through a state array
(:func:`standard_normal`, written back and read again around every draw).  The state is
seeded explicitly from a ``numpy.random.Generator`` (:func:`normal_state`), so every number
is still reproducible from the run's seed.

xoshiro256++ (Blackman and Vigna, "Scrambled linear pseudorandom number generators",
2021) and the ziggurat of Marsaglia and Tsang ("The ziggurat method for generating random
variables", 2000) in the 256-layer, 52-bit form numpy uses; the tables are built below from
the rounded constants (within ≈ 1e-10 of numpy's own, a negligible difference).
"""
from __future__ import annotations

import math

import numba
import numpy as np

ZIG_LAYERS = 256
ZIG_R = 3.6541528853610088       # start of the tail
ZIG_V = 4.92867323399e-3         # area of each layer


def _tables() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Ziggurat tables (ki: acceptance bounds on the 52-bit draw, wi: scale, fi: density at
    each layer's edge), as in Marsaglia and Tsang's construction."""
    m = float(2 ** 52)
    ki = np.zeros(ZIG_LAYERS, dtype=np.int64)
    wi = np.zeros(ZIG_LAYERS)
    fi = np.zeros(ZIG_LAYERS)
    dn = tn = ZIG_R
    q = ZIG_V / math.exp(-0.5 * dn * dn)
    ki[0] = int((dn / q) * m)
    ki[1] = 0
    wi[0] = q / m
    wi[-1] = dn / m
    fi[0] = 1.0
    fi[-1] = math.exp(-0.5 * dn * dn)
    for i in range(ZIG_LAYERS - 2, 0, -1):
        dn = math.sqrt(-2.0 * math.log(ZIG_V / dn + math.exp(-0.5 * dn * dn)))
        ki[i + 1] = int((dn / tn) * m)
        tn = dn
        fi[i] = math.exp(-0.5 * dn * dn)
        wi[i] = dn / m
    return ki, wi, fi


ZIG_KI, ZIG_WI, ZIG_FI = _tables()
_MASK52 = (1 << 52) - 1


def normal_state(rng: np.random.Generator) -> np.ndarray:
    """A fresh generator state (four uint64 words, not all zero) drawn from ``rng``."""
    while True:
        state = rng.integers(0, 2 ** 64, size=4, dtype=np.uint64)
        if state.any():
            return state


@numba.njit(cache=True, error_model="numpy", inline="always")
def _rotl(x, k):
    return (x << np.uint64(k)) | (x >> np.uint64(64 - k))


@numba.njit(cache=True, error_model="numpy", inline="always")
def xoshiro(s0, s1, s2, s3):
    """xoshiro256++ on a state held in values: (the next 64-bit word, the new state).
    Kept in values, not in an array, the state stays in registers through a loop of
    draws: a state array is written back and read again around every call (≈ 10 ns a
    normal draw instead of ≈ 1.5)."""
    result = _rotl(s0 + s3, 23) + s0
    t = s1 << np.uint64(17)
    s2 ^= s0
    s3 ^= s1
    s1 ^= s2
    s0 ^= s3
    s2 ^= t
    s3 = _rotl(s3, 45)
    return result, s0, s1, s2, s3


@numba.njit(cache=True, error_model="numpy", inline="always")
def _double(s0, s1, s2, s3):
    """A uniform double in [0, 1) (53 bits), and the new state."""
    r, s0, s1, s2, s3 = xoshiro(s0, s1, s2, s3)
    return float(r >> np.uint64(11)) * (1.0 / 9007199254740992.0), s0, s1, s2, s3


@numba.njit(cache=True, error_model="numpy", inline="always")
def _layer(s0, s1, s2, s3):
    """One ziggurat try: (x, accepted without further test, layer, sign, new state)."""
    w, s0, s1, s2, s3 = xoshiro(s0, s1, s2, s3)
    r = np.int64(w >> np.uint64(1))                    # 63 bits: signed arithmetic below
    idx = r & 0xFF
    rabs = (r >> 9) & _MASK52
    sign = 1.0 - 2.0 * float((r >> 8) & 1)
    return float(rabs) * ZIG_WI[idx] * sign, rabs < ZIG_KI[idx], idx, sign, s0, s1, s2, s3


@numba.njit(cache=True, error_model="numpy")
def _normal_rare(x, idx, sign, s0, s1, s2, s3):
    """The ziggurat's rare branches (≈ 1 % of draws), until a draw is accepted: the tail
    beyond ZIG_R (layer 0), a wedge test, or a fresh try after a rejection."""
    while True:
        if idx == 0:
            while True:
                u, s0, s1, s2, s3 = _double(s0, s1, s2, s3)
                xx = -math.log1p(-u) / ZIG_R
                u, s0, s1, s2, s3 = _double(s0, s1, s2, s3)
                yy = -math.log1p(-u)
                if yy + yy > xx * xx:
                    return sign * (ZIG_R + xx), s0, s1, s2, s3
        u, s0, s1, s2, s3 = _double(s0, s1, s2, s3)
        if (ZIG_FI[idx - 1] - ZIG_FI[idx]) * u + ZIG_FI[idx] < math.exp(-0.5 * x * x):
            return x, s0, s1, s2, s3
        x, ok, idx, sign, s0, s1, s2, s3 = _layer(s0, s1, s2, s3)
        if ok:
            return x, s0, s1, s2, s3


@numba.njit(cache=True, error_model="numpy", inline="always")
def normal(s0, s1, s2, s3):
    """One standard normal draw (ziggurat) on a state held in values: (x, new state).
    ≈ 99 % of draws take one word and no call.  The sign is applied by a multiplication:
    a branch on a random bit mispredicts half the time and cost more than the rest."""
    x, ok, idx, sign, s0, s1, s2, s3 = _layer(s0, s1, s2, s3)
    if ok:
        return x, s0, s1, s2, s3
    return _normal_rare(x, idx, sign, s0, s1, s2, s3)


@numba.njit(cache=True, error_model="numpy")
def standard_normal(state):
    """One standard normal draw from the state array ``state`` (advanced in place): the
    same numbers as :func:`normal`."""
    x, state[0], state[1], state[2], state[3] = normal(state[0], state[1], state[2], state[3])
    return x

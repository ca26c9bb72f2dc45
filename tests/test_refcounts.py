"""The helpers the tick loop inlines per agent leave no reference counting in a loop that
calls them.  numba keeps an atomic incref/decref pair per array argument of an inlined
function whose own loop has a ``break`` or ``continue``; in the tick loop that was one
pair per array, agent and tick (12 % of a CV run for the neighbour table alone).  Each
helper is compiled here inside a loop, as the tick loop calls it, and the machine code
must call neither NRT_incref nor NRT_decref inside that loop: numba names them in the
assembly, so a count of call sites is a count of what runs per iteration."""
import numba
import numpy as np
import pytest

from sitl.radio import gather_neighbours
from traffic_algos.algorithms.controllers import cv_control, fifo_control
from traffic_algos.algorithms.mvp import mvp_control
from traffic_algos.algorithms.params import default_params
from traffic_algos.algorithms.terms import repulsion_friction


@numba.njit(error_model="numpy")
def _gather_loop(n, ticks, snap, ptr, idx, valid, stamp, nb_pos, nb_vel):
    tot = 0
    for k in range(ticks):
        for i in range(n):
            tot += gather_neighbours(i, k, 1, 3, snap, ptr, idx, valid, stamp, k * n + i + 1,
                                     nb_pos, nb_vel)
    return tot


@numba.njit(error_model="numpy")
def _terms_loop(n, pos, vel, nb_pos, nb_vel):
    acc = 0.0
    for i in range(n):
        x, y, z = repulsion_friction(pos, vel, nb_pos, nb_vel, n, 3.0, 25.0, 10.0, 6.0, 0.1,
                                     30.0, 10.0, 0.5, 1.0, 2.0)
        acc += x + y + z
    return acc


def _ctrl_loop(ctrl):
    @numba.njit(error_model="numpy")
    def loop(n, prm, pos, vel, tgt, nb_pos, nb_vel, out):
        acc = 0.0
        for i in range(n):
            ctrl(prm, pos, vel, tgt, nb_pos, nb_vel, n, out)
            acc += out[0]
        return acc
    return loop


def _refcount_sites(fn) -> int:
    """Calls of NRT_incref/NRT_decref in the compiled loop function; numba's CPython
    wrapper (its arguments' references, once per call from Python) comes after it in the
    assembly and is left out."""
    asm = fn.inspect_asm(fn.signatures[0])
    end = asm.find("_ZN7cpython")
    loop = asm if end < 0 else asm[:end]
    return loop.count("NRT_incref") + loop.count("NRT_decref")


def test_the_neighbour_table_loop_counts_no_references():
    n = 40
    rng = np.random.default_rng(1)
    snap = rng.normal(size=(5, n, 9))
    ptr = np.zeros((5, n + 1), np.int64)
    ptr[:, 1:] = np.arange(1, n + 1) * 2
    idx = rng.integers(0, n, (5, 2 * n))
    args = (n, 4, snap, ptr, idx, np.ones(5, np.bool_), np.zeros(n, np.int64),
            np.zeros((n, 3)), np.zeros((n, 3)))
    assert _gather_loop(*args) > 0
    assert _refcount_sites(_gather_loop) == 0


def test_the_interaction_terms_loop_counts_no_references():
    n = 30
    rng = np.random.default_rng(2)
    pos, vel = np.zeros(3), np.ones(3)
    _terms_loop(n, pos, vel, rng.normal(0, 20, (n, 3)), rng.normal(size=(n, 3)))
    assert _refcount_sites(_terms_loop) == 0


@pytest.mark.parametrize("ctrl,algo", [(cv_control, "cv"), (fifo_control, "fifo"),
                                       (mvp_control, "mvp")])
def test_a_controller_called_per_agent_counts_no_references(ctrl, algo):
    n = 30
    rng = np.random.default_rng(3)
    loop = _ctrl_loop(ctrl)
    loop(n, default_params(algo).to_vector(), np.zeros(3), np.array([4.0, 0.0, 0.0]),
         np.array([100.0, 0.0, 0.0]), rng.normal(0, 20, (n, 3)), rng.normal(0, 4, (n, 3)),
         np.zeros(3))
    assert _refcount_sites(loop) == 0

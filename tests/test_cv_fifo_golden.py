"""CV and FIFO stay bit-for-bit what they were: evolved sets ship from that code.

``tests/data/cv_fifo_golden.json`` was written by ``tests/data/make_cv_fifo_golden.py`` on
the code before algorithms became plugins; the same runs (fast path, whole scenario and
the full state after 150 ticks), the same controller calls and one evolution generation
must give exactly the same numbers.  (Exact equality holds on one machine and numba
build; a different CPU or libm may legitimately differ in the last bits — regenerate
there from the reference commit.)
"""
import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

from traffic_algos.algorithms.controllers import desired_velocity
from traffic_algos.algorithms.params import default_params

DATA = Path(__file__).parent / "data"
GOLDEN = json.loads((DATA / "cv_fifo_golden.json").read_text())
_spec = importlib.util.spec_from_file_location("make_golden", DATA / "make_cv_fifo_golden.py")
gen = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(gen)


@pytest.mark.parametrize("ref", GOLDEN["runs"], ids=lambda r: "-".join(map(str, r["spec"][:4])))
def test_fast_path_runs_are_unchanged(ref):
    got = gen.run_figures(tuple(ref["spec"]))
    assert got["metrics"] == ref["metrics"]
    assert got["state_after_150_ticks"] == ref["state_after_150_ticks"]


@pytest.mark.parametrize("algo", ["cv", "fifo"])
def test_controller_outputs_are_unchanged(algo):
    for *args, want in GOLDEN["controllers"][algo]:
        arrays = [np.array(a, dtype=float).reshape(-1, 3) if k >= 3 else np.array(a)
                  for k, a in enumerate(args)]
        v = desired_velocity(default_params(algo), *arrays)
        assert v.tolist() == want


def test_one_evolution_generation_is_unchanged():
    assert gen.evolve_row() == GOLDEN["evolve_fifo_generation"]

"""The fast path's physics is what it was before the speed-ups (issue "Fast path ×2").

``tests/data/physics_baseline.json`` holds per-seed v_eff, ψ and collision counts of CV,
FIFO and MVP in 2D RANDOM and STAR (20 seeds each), written by
``tests/data/make_physics_baseline.py`` on the code before the speed-ups (its commit is in
the file).  The current code flies the same cases on 20 *other* seeds, so the comparison is
between two independent samples whether or not the random streams changed: each metric's
distribution must agree at 99 % (Welch's t-test on the means and Mann–Whitney U on the
ranks; both must reject for a failure, i.e. p < 0.01 in both).  Eighteen comparisons at 1 %
each: a false alarm on correct code is rare but possible; a changed model (e.g. a sign in
the friction term, a halved radio delay) fails by orders of magnitude.
"""
import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

DATA = Path(__file__).parent / "data"
BASE = json.loads((DATA / "physics_baseline.json").read_text())
_spec = importlib.util.spec_from_file_location("make_baseline", DATA / "make_physics_baseline.py")
gen = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(gen)
SEEDS = [s + 500 for s in BASE["seeds"]]      # independent of the baseline's seeds
ALPHA = 0.01


def differs(a, b) -> tuple[bool, float, float]:
    """True if both tests reject equality at ALPHA; also their p-values."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    if np.ptp(np.concatenate([a, b])) == 0.0:
        return False, 1.0, 1.0
    p_t = stats.ttest_ind(a, b, equal_var=False).pvalue if a.std() + b.std() > 0 else 0.0
    p_u = stats.mannwhitneyu(a, b, alternative="two-sided").pvalue
    return bool(p_t < ALPHA and p_u < ALPHA), float(p_t), float(p_u)


def test_the_check_notices_a_changed_model():
    """A shifted v_eff (the size of a model change) is caught; the baseline against its own
    halves is not."""
    ref = BASE["cases"]["cv-random"]["v_eff"]
    assert differs(ref, np.asarray(ref) * 0.9)[0]
    assert not differs(ref[:10], ref[10:])[0]


@pytest.mark.slow
@pytest.mark.parametrize("case", list(BASE["cases"]))
def test_metrics_agree_with_the_baseline(case):
    assert_flies_like_the_baseline(case, "now")


def assert_flies_like_the_baseline(case: str, label: str) -> None:
    """The case flown on SEEDS: every metric's distribution agrees with the baseline's."""
    algo, scenario = case.split("-")
    rows = [gen.case_metrics(algo, scenario, s) for s in SEEDS]
    ref = BASE["cases"][case]
    for key in ("v_eff", "psi", "collisions"):
        now = [r[key] for r in rows]
        bad, p_t, p_u = differs(ref[key], now)
        assert not bad, (f"{case} {key}: baseline mean {np.mean(ref[key]):.4g}, {label} "
                         f"{np.mean(now):.4g} (p = {p_t:.2g} t-test, {p_u:.2g} Mann-Whitney)")


@pytest.mark.parametrize("case", ["cv-random", "fifo-star"])
def test_renumbering_large_fleets_changes_no_statistic(case, monkeypatch):
    """Large fleets are renumbered in spatial order (memory locality); agents are
    exchangeable, so forced on at N = 100 the same cases must agree with the baseline."""
    import traffic_algos.sim.scenarios as scenarios

    monkeypatch.setattr(scenarios, "LOCALITY_MIN_AGENTS", 2)
    assert_flies_like_the_baseline(case, "renumbered")

"""The statistics of pre-flight validation checked, not assumed: over many synthetic
samples from known distributions every bound covers the true value at least at its
nominal rate, the equivalence test of the paths' agreement keeps its error rates, and
the verdicts judge the tail of the minimum separation, not its mean.

Each coverage check draws N samples with a seeded generator; the observed coverage may
fall short of the nominal rate only by sampling noise (3 binomial standard errors).
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from traffic_algos.validation import verdict as vd

N = 1500
CONF = (0.9, 0.95)


def _at_least(hits: int, conf: float) -> None:
    slack = 3.0 * math.sqrt(conf * (1 - conf) / N)
    assert hits / N >= conf - slack, f"coverage {hits / N:.4f} < nominal {conf}"


@pytest.mark.parametrize("conf", CONF)
@pytest.mark.parametrize("mu", [0.3, 2.0, 7.5, 40.0])
def test_poisson_bounds_cover_the_true_mean(mu, conf):
    rng = np.random.default_rng([1, int(mu * 10), int(conf * 100)])
    ks = rng.poisson(mu, N)
    up = sum(vd.poisson_bounds(int(k), conf)[1] >= mu for k in ks)
    lo = sum(vd.poisson_bounds(int(k), conf)[0] <= mu for k in ks)
    _at_least(up, conf)
    _at_least(lo, conf)


@pytest.mark.parametrize("conf", CONF)
@pytest.mark.parametrize("n, p", [(10, 0.02), (40, 0.1), (200, 0.01), (25, 0.5)])
def test_clopper_pearson_bounds_cover_the_true_share(n, p, conf):
    rng = np.random.default_rng([2, n, int(p * 1000), int(conf * 100)])
    js = rng.binomial(n, p, N)
    _at_least(sum(vd._cp(int(j), n, conf)[1] >= p for j in js), conf)
    _at_least(sum(vd._cp(int(j), n, conf)[0] <= p for j in js), conf)


@pytest.mark.parametrize("conf", CONF)
@pytest.mark.parametrize("k", [2, 5, 32])
def test_t_bound_covers_the_true_mean(k, conf):
    """mean_at_least's lower bound is at or below the true mean at the nominal rate:
    a threshold at the true mean is PASSED (bound ≥ threshold) at most 1 − conf of the time."""
    rng = np.random.default_rng([3, k, int(conf * 100)])
    mu, sd = 1.4, 0.15
    passed = 0
    for _ in range(N):
        c = vd.mean_at_least(rng.normal(mu, sd, k), mu, conf, "v_eff", "m/s")
        passed += c.verdict == vd.PASS
    _at_least(N - passed, conf)


@pytest.mark.parametrize("conf", CONF)
@pytest.mark.parametrize("k", [2, 4, 8])
def test_agreement_test_keeps_its_error_rates(k, conf):
    """At a true difference exactly on the margin the paths are called equivalent (PASS)
    at most 1 − conf of the time; at a true difference of 0 they are called different
    (FAIL) at most 1 − conf of the time."""
    rng = np.random.default_rng([4, k, int(conf * 100)])
    margin, sd = 0.3, 0.2
    wrong_pass = sum(vd.equivalence(rng.normal(margin, sd, k), margin, conf, "v", "m/s").verdict
                     == vd.PASS for _ in range(N))
    wrong_fail = sum(vd.equivalence(rng.normal(0.0, sd, k), margin, conf, "v", "m/s").verdict
                     == vd.FAIL for _ in range(N))
    _at_least(N - wrong_pass, conf)
    _at_least(N - wrong_fail, conf)


@pytest.mark.parametrize("conf", CONF)
def test_one_seed_agreement_fails_a_true_margin_difference_rarely(conf):
    """From one seed with the spread given (σ known): a true difference on the margin is
    FAILED at most 1 − conf of the time, and one seed never PASSES."""
    rng = np.random.default_rng([5, int(conf * 100)])
    margin, sd = 0.3, 0.21
    v = [vd.equivalence(np.array([rng.normal(margin, sd)]), margin, conf, "v", "m/s", sd_one=sd).verdict
         for _ in range(N)]
    _at_least(N - v.count(vd.FAIL), conf)
    assert vd.PASS not in v


@pytest.mark.parametrize("conf", CONF)
def test_rate_equivalence_keeps_its_error_rates(conf):
    """Collision rates of two paths: equal rates are called different at most 1 − conf of
    the time (overdispersion 2 also covers plain Poisson counts)."""
    rng = np.random.default_rng([6, int(conf * 100)])
    exposure, rate, margin = 4.0, 3.0, 2.0
    a, b = rng.poisson(rate * exposure, N), rng.poisson(rate * exposure, N)
    fails = sum(vd.rate_equivalence(int(x), int(y), exposure, 8, margin, conf).verdict == vd.FAIL
                for x, y in zip(a, b))
    _at_least(N - fails, conf)


# ------------------------------------------------------------------ the agreement verdict
def test_one_loop_seed_is_inconclusive_not_fail():
    """The README's tiny profile measured +0.322 m/s from one loop seed against a 0.3 m/s
    tolerance, with a per-flight spread of 0.15 m/s: that is not evidence of disagreement."""
    sd_one = math.sqrt(2) * 0.15
    c = vd.equivalence(np.array([0.322]), 0.3, 0.95, "paths agree: v_eff", "m/s", sd_one=sd_one)
    assert c.verdict == vd.INCONCLUSIVE and c.seeds_needed and c.seeds_needed > 1
    assert vd.equivalence(np.array([-0.5]), 0.3, 0.95, "v", "m/s", sd_one=sd_one).verdict == vd.INCONCLUSIVE
    # far outside what one flight's spread allows: FAIL even from one seed
    far = vd.equivalence(np.array([1.2]), 0.3, 0.95, "v", "m/s", sd_one=sd_one)
    assert far.verdict == vd.FAIL and far.bound > 0.3
    # no spread known at all: cannot judge
    assert vd.equivalence(np.array([5.0]), 0.3, 0.95, "v", "m/s").verdict == vd.INCONCLUSIVE


def test_agreement_from_several_seeds_passes_and_fails():
    ok = vd.equivalence(np.array([0.05, -0.04, 0.02, 0.0, 0.06, -0.03, 0.01, 0.03]), 0.3, 0.95, "v", "m/s")
    assert ok.verdict == vd.PASS and 0 < ok.bound < 0.3 and ok.margin > 0
    off = vd.equivalence(np.array([0.61, 0.55, 0.58, 0.66]), 0.3, 0.95, "v", "m/s")
    assert off.verdict == vd.FAIL
    mid = vd.equivalence(np.array([0.25, 0.1, 0.4, 0.2]), 0.3, 0.95, "v", "m/s")
    assert mid.verdict == vd.INCONCLUSIVE and mid.seeds_needed > 4
    # the seeds it names decide at the observed mean and spread
    k = mid.seeds_needed
    x = 0.2375 + 0.1250 * np.resize([-1.0, 1.0], k) * math.sqrt((k - 1) / k)
    assert vd.equivalence(x, 0.3, 0.95, "v", "m/s").verdict == vd.PASS


def test_collision_agreement_needs_evidence():
    assert vd.rate_equivalence(0, 0, 20.0, 8, 5.0, 0.95).verdict == vd.PASS
    assert vd.rate_equivalence(0, 0, 0.05, 1, 5.0, 0.95).verdict == vd.INCONCLUSIVE
    assert vd.rate_equivalence(2, 200, 10.0, 8, 5.0, 0.95).verdict == vd.FAIL


# ------------------------------------------------------------------ separation on its tail
def test_separation_is_judged_on_its_tail_not_its_mean():
    """Flights averaging 7 m while one in ten passes at 0.5 m: the mean would pass a 1 m
    threshold comfortably; the share of close passes does not."""
    x = np.array([7.7] * 9 + [0.5] * 1)
    x = np.tile(x, 6)                                  # 60 flights, 6 close passes
    assert vd.mean_at_least(x, 1.0, 0.95, "minimum separation", "m").verdict == vd.PASS
    c = vd.separation_tail(x, 1.0, 0.05, 0.95)
    assert c.verdict == vd.INCONCLUSIVE and c.observed == pytest.approx(0.1) and c.worst == 0.5
    assert "6 of 60 flights below 1 m" in c.detail and "worst flight 0.50 m" in c.detail
    assert vd.separation_tail(x, 1.0, 0.02, 0.95).verdict == vd.FAIL
    clean = vd.separation_tail(np.array([6.0] * 40 + [np.inf] * 20), 1.0, 0.1, 0.95)
    assert clean.verdict == vd.PASS and clean.observed == 0.0
    few = vd.separation_tail(np.array([6.0] * 4), 1.0, 0.1, 0.95)
    assert few.verdict == vd.INCONCLUSIVE and few.seeds_needed == 29   # 1 − 0.05^(1/29) ≤ 0.1


def test_quantiles_are_scipy_stats_ppf():
    """verdict computes its quantiles from scipy.special (scipy.stats costs 0.7 s to import):
    the numbers of scipy.stats' ppf over the confidences and sizes validation uses (bit for
    bit on scipy 1.17; a last-digit tolerance for other versions' beta quantile)."""
    from scipy import stats
    qs = (0.005, 0.05, 0.1, 0.5, 0.8, 0.9, 0.95, 0.99, 0.995)
    for q in qs:
        assert vd.norm_ppf(q) == pytest.approx(stats.norm.ppf(q), rel=1e-14)
        for n in (1, 2, 3, 7, 30, 99, 1000, 10_001):
            assert vd.t_ppf(q, n) == pytest.approx(stats.t.ppf(q, n), rel=1e-14)
            assert vd.chi2_ppf(q, n) == pytest.approx(stats.chi2.ppf(q, n), rel=1e-14)
            for a in (1, 2, 5, 40, 999):
                assert vd.beta_ppf(q, a, n) == pytest.approx(stats.beta.ppf(q, a, n), rel=1e-14)

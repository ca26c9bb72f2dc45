"""Statistical verdicts of pre-flight validation: one-sided confidence bounds, not means.

Each criterion is PASS when its one-sided bound at the profile's confidence clears the
threshold, FAIL when the opposite bound is already on the wrong side (the data show the
threshold is broken), and INCONCLUSIVE otherwise — with the number of seeds that would
decide it if the observed rate or mean held.

* collision rate: events ~ Poisson(λ·exposure); exact bounds from the χ² distribution
  (Garwood): upper = χ²(c; 2k+2)/2, lower = χ²(1−c; 2k)/2, per vehicle flight-hour;
* mean v_eff over flights: Student's t bound on the mean of the per-flight values;
* share of jammed vehicles: Clopper–Pearson bounds on a binomial proportion;
* minimum separation, judged on its tail: the share of flights whose minimum separation
  falls below the threshold, Clopper–Pearson bounds (the worst flight beside it);
* the paths' agreement (fast path vs MAVLink loop, same seeds): an equivalence test — two
  one-sided tests at the profile's confidence — on the per-seed v_eff differences, and on
  the difference of the collision rates (overdispersed Poisson).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from scipy import special

PASS, FAIL, INCONCLUSIVE = "PASS", "FAIL", "INCONCLUSIVE"
MAX_SEEDS = 1_000_000


# Quantiles (0 < q < 1) from scipy.special alone, the functions scipy.stats' ppf methods call
# (bit for bit the same numbers on scipy 1.17; beta's goes through Boost either way): importing
# scipy.stats takes 0.7 s, paid by every validation process.
def t_ppf(q: float, df: float) -> float:
    """Student's t quantile."""
    return float(special.stdtrit(df, q))


def chi2_ppf(q: float, df: float) -> float:
    """χ² quantile."""
    return float(2 * special.gammaincinv(df / 2, q))


def beta_ppf(q: float, a: float, b: float) -> float:
    """Beta quantile."""
    return float(special.betaincinv(a, b, q))


def norm_ppf(q: float) -> float:
    """Standard normal quantile."""
    return float(special.ndtri(q))


@dataclass(frozen=True)
class Criterion:
    """One criterion of one case: the verdict, the observed value, the bound it was
    judged by, the threshold, the margin (bound vs threshold, positive = on the safe
    side) and the seeds that would decide an INCONCLUSIVE one (None: cannot tell)."""

    name: str
    verdict: str
    observed: float
    bound: float
    threshold: float
    margin: float
    unit: str
    detail: str
    seeds_needed: int | None = None
    worst: float | None = None          # minimum separation: the worst flight's (m)

    def to_dict(self) -> dict:
        d = dict(self.__dict__)
        for k in ("observed", "bound", "margin", "worst"):
            if d[k] is not None and not math.isfinite(d[k]):
                d[k] = None
        return d


def poisson_bounds(k: int, conf: float) -> tuple[float, float]:
    """Exact one-sided (lower, upper) bounds of a Poisson mean from k events."""
    lower = 0.0 if k == 0 else chi2_ppf(1.0 - conf, 2 * k) / 2.0
    return lower, chi2_ppf(conf, 2 * k + 2) / 2.0


def _search(decides) -> int | None:
    """Smallest K ≤ MAX_SEEDS with ``decides(K)`` (monotone), by doubling and bisection."""
    hi = 1
    while not decides(hi):
        hi *= 2
        if hi > MAX_SEEDS:
            return None
    lo = hi // 2
    while hi - lo > 1:
        mid = (lo + hi) // 2
        lo, hi = (lo, mid) if decides(mid) else (mid, hi)
    return hi


def collision_rate(events: int, exposure_h: float, seeds: int, threshold: float, conf: float) -> Criterion:
    """Collision events per vehicle flight-hour against an upper threshold."""
    lo, up = poisson_bounds(events, conf)
    rate_lo, rate_up = lo / exposure_h, up / exposure_h
    rate = events / exposure_h
    detail = f"{events} events in {exposure_h:.2f} vehicle flight-hours"
    if rate_up <= threshold:
        verdict, bound, needed = PASS, rate_up, None
    elif rate_lo > threshold:
        verdict, bound, needed = FAIL, rate_lo, None
    else:
        verdict, bound = INCONCLUSIVE, rate_up
        per_seed = exposure_h / seeds
        if rate < threshold:       # the observed rate held: when would the upper bound clear?
            needed = _search(lambda k: poisson_bounds(round(rate * per_seed * k), conf)[1]
                             / (per_seed * k) <= threshold)
        elif rate > threshold:
            needed = _search(lambda k: poisson_bounds(round(rate * per_seed * k), conf)[0]
                             / (per_seed * k) > threshold)
        else:
            needed = None
    return Criterion("collision rate", verdict, rate, bound, threshold, threshold - bound, "1/h",
                     detail, needed)


def mean_at_least(values: np.ndarray, threshold: float, conf: float, name: str, unit: str) -> Criterion:
    """The mean of per-flight values against a lower threshold (Student's t bounds)."""
    x = np.asarray(values, dtype=float)
    k = x.size
    m = float(x.mean())
    sd = float(x.std(ddof=1)) if k > 1 else math.nan
    detail = f"mean {m:.3f} ± sd {sd:.3f} {unit} over {k} flights" if k > 1 else f"{m:.3f} {unit} from 1 flight"
    if k < 2:
        return Criterion(name, INCONCLUSIVE, m, math.nan, threshold, math.nan, unit,
                         detail + " (a spread needs at least 2)", 2)
    if sd == 0.0:
        lo = up = m
    else:
        half = t_ppf(conf, k - 1) * sd / math.sqrt(k)
        lo, up = m - half, m + half
    if lo >= threshold:
        verdict, bound, needed = PASS, lo, None
    elif up < threshold:
        verdict, bound, needed = FAIL, up, None
    else:
        verdict, bound = INCONCLUSIVE, lo
        gap = abs(m - threshold)
        needed = None if gap == 0 else _search(
            lambda n: n >= 2 and t_ppf(conf, n - 1) * sd / math.sqrt(n) < gap)
    return Criterion(name, verdict, m, bound, threshold, bound - threshold, unit, detail, needed)


def _cp(j: int, m: int, conf: float) -> tuple[float, float]:
    """Clopper–Pearson one-sided (lower, upper) bounds of a proportion j/m."""
    lower = 0.0 if j == 0 else beta_ppf(1.0 - conf, j, m - j + 1)
    upper = 1.0 if j == m else beta_ppf(conf, j + 1, m - j)
    return lower, upper


def share_at_most(j: int, m: int, seeds: int, threshold: float, conf: float, name: str) -> Criterion:
    """A share of vehicles (j of m, over all flights) against an upper threshold."""
    lo, up = _cp(j, m, conf)
    p = j / m
    detail = f"{j} of {m} vehicle-flights"
    if up <= threshold:
        verdict, bound, needed = PASS, up, None
    elif lo > threshold:
        verdict, bound, needed = FAIL, lo, None
    else:
        verdict, bound = INCONCLUSIVE, up
        per = m / seeds
        if p < threshold:
            needed = _search(lambda k: _cp(round(p * per * k), round(per * k), conf)[1] <= threshold)
        elif p > threshold:
            needed = _search(lambda k: _cp(round(p * per * k), round(per * k), conf)[0] > threshold)
        else:
            needed = None
    return Criterion(name, verdict, p, bound, threshold, threshold - bound, "", detail, needed)


def separation_tail(values: np.ndarray, threshold_m: float, max_share: float, conf: float) -> Criterion:
    """The share of flights whose minimum separation falls below ``threshold_m`` against an
    upper threshold (Clopper–Pearson): rare close passes cannot hide behind a comfortable
    mean.  A flight whose pairs never came near (inf) is not below."""
    x = np.asarray(values, dtype=float)
    below = int(np.sum(x < threshold_m))
    c = share_at_most(below, x.size, x.size, max_share, conf, "minimum separation")
    worst = float(x.min()) if x.size else math.nan
    worst_txt = f"{worst:.2f} m" if math.isfinite(worst) else "no pair ever within 12 m"
    detail = f"{below} of {x.size} flights below {threshold_m:g} m; worst flight {worst_txt}"
    return replace(c, detail=detail, unit="", worst=worst)


def equivalence(diffs: np.ndarray, margin: float, conf: float, name: str, unit: str,
                sd_one: float | None = None) -> Criterion:
    """Two one-sided tests on per-seed differences: PASS when the ``conf`` bounds of the
    mean difference lie within ±``margin`` (equivalent), FAIL when one of them is already
    outside (the paths differ by more than the margin), INCONCLUSIVE otherwise.

    From one seed the differences have no spread of their own: ``sd_one`` (the spread of
    one difference, e.g. √2 × the fast path's per-flight sd) stands in, and one seed can
    FAIL only when the difference is that far outside the margin; it never PASSES."""
    d = np.asarray(diffs, dtype=float)
    k = d.size
    m = float(d.mean())
    if k >= 2:
        sd = float(d.std(ddof=1))
        quant = lambda n: t_ppf(conf, n - 1) if n >= 2 else math.inf   # noqa: E731
        detail = f"mean difference {m:+.3f} ± sd {sd:.3f} {unit} over {k} seeds"
    else:
        sd = math.nan if sd_one is None else float(sd_one)
        quant = lambda n: t_ppf(conf, n - 1) if n >= 2 else norm_ppf(conf)  # noqa: E731
        detail = (f"difference {m:+.3f} {unit} from 1 seed (one flight's spread "
                  f"{sd:.3f} {unit}, from the fast path)")
    if not math.isfinite(sd):
        return Criterion(name, INCONCLUSIVE, m, math.nan, margin, math.nan, unit,
                         detail + "; no spread to judge by", 2)
    half = quant(k) * sd / math.sqrt(k)
    lo, up = m - half, m + half
    # worst case bound on |difference| (PASS side) and best case (FAIL side)
    far = max(abs(lo), abs(up))
    near = 0.0 if lo <= 0.0 <= up else min(abs(lo), abs(up))
    if k >= 2 and far < margin:
        verdict, bound, needed = PASS, far, None
    elif near > margin:
        verdict, bound, needed = FAIL, near, None
    else:
        verdict, bound = INCONCLUSIVE, far
        gap = abs(abs(m) - margin)
        needed = None if gap == 0 or sd == 0 else _search(
            lambda n: n >= 2 and t_ppf(conf, n - 1) * sd / math.sqrt(n) < gap)
    return Criterion(name, verdict, m, bound, margin, margin - bound, unit,
                     detail + f"; equivalence margin ±{margin:g} {unit}", needed)


def rate_equivalence(a: int, b: int, exposure_h: float, seeds: int, margin_per_h: float,
                     conf: float, phi: float = 2.0) -> Criterion:
    """The collision rates of two paths over the same seeds (``a``, ``b`` events in
    ``exposure_h`` vehicle flight-hours each) equivalent within ±``margin_per_h``: the
    difference's bounds from an overdispersed Poisson (variance φ·(a + b), with the exact
    upper bound of a + b standing in when it is small)."""
    total = a + b
    diff = (b - a) / exposure_h
    var_events = phi * poisson_bounds(total, conf)[1] if total < 20 else phi * total
    z = norm_ppf(conf)
    half = z * math.sqrt(var_events) / exposure_h
    lo, up = diff - half, diff + half
    far = max(abs(lo), abs(up))
    near = 0.0 if lo <= 0.0 <= up else min(abs(lo), abs(up))
    detail = (f"{a} collisions on the fast path, {b} in the loop, {exposure_h:.2f} vehicle "
              f"flight-hours each; equivalence margin ±{margin_per_h:g} /h")
    if far < margin_per_h:
        verdict, bound, needed = PASS, far, None
    elif near > margin_per_h:
        verdict, bound, needed = FAIL, near, None
    else:
        verdict, bound = INCONCLUSIVE, far
        per = exposure_h / seeds
        r_a, r_b = a / exposure_h, b / exposure_h

        def decides(k: int) -> bool:
            e = per * k
            tot = round((r_a + r_b) * e)
            v = phi * (poisson_bounds(tot, conf)[1] if tot < 20 else tot)
            h = z * math.sqrt(v) / e
            return abs(r_b - r_a) + h < margin_per_h or abs(r_b - r_a) - h > margin_per_h
        needed = None if abs(abs(diff) - margin_per_h) < 1e-12 else _search(decides)
    return Criterion("paths agree: collisions", verdict, diff, bound, margin_per_h,
                     margin_per_h - bound, "1/h", detail, needed)


def combine(criteria: list[Criterion], extra_failures: list[str]) -> tuple[str, int | None]:
    """A case's verdict from its criteria (and failures from outside them, e.g. the
    paths disagreeing): FAIL beats INCONCLUSIVE beats PASS; the seeds an INCONCLUSIVE
    case needs are the most any of its criteria needs."""
    verdicts = [c.verdict for c in criteria]
    if extra_failures or FAIL in verdicts:
        return FAIL, None
    if INCONCLUSIVE in verdicts:
        need = [c.seeds_needed for c in criteria if c.verdict == INCONCLUSIVE]
        return INCONCLUSIVE, None if any(n is None for n in need) else max(need)
    return PASS, None

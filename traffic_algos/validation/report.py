"""The outputs of pre-flight validation: report.md, plots, summary.json and JUnit XML.

The report directory is built in a temporary sibling and renamed into place at the end,
so a directory that is already there is replaced whole or not at all.
"""
from __future__ import annotations

import hashlib
import json
import math
import os
import shutil
import tempfile
import warnings
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any

import numpy as np

from traffic_algos.validation.validate import SEP_BINS_M, SERIES_DT_S, CaseResult
from traffic_algos.validation.verdict import FAIL, INCONCLUSIVE, PASS

def params_hash(params_dict: dict) -> str:
    """sha256 of the parameter set's canonical JSON (sorted keys, full precision)."""
    return hashlib.sha256(json.dumps(params_dict, sort_keys=True).encode()).hexdigest()


def overall(results: list[CaseResult]) -> str:
    verdicts = {r.verdict for r in results}
    return FAIL if FAIL in verdicts else INCONCLUSIVE if INCONCLUSIVE in verdicts else PASS


def relative_margin(c) -> float:
    """Margin in units of the threshold (positive: on the safe side), unclipped; −inf
    when there is no bound (one flight: no spread)."""
    if not math.isfinite(c.margin):
        return -math.inf
    scale = abs(c.threshold) if c.threshold else 1.0
    return float(c.margin / scale)


UPPER = ("collision rate", "jammed share", "minimum separation")       # "≤ threshold" criteria
SHARES = ("jammed share", "minimum separation")


def _q(x: float, unit: str) -> str:
    """A value in the criterion's own unit (shares in %)."""
    if x is None or not math.isfinite(x):
        return "n/a"
    if unit == "%":
        return f"{100 * x:.3g} %"
    if unit == "1/h":
        return f"{x:.3g} per flight-hour"
    return f"{x:.3g} {unit}".strip()


def _unit(c) -> str:
    return "%" if c.name in SHARES else c.unit


def margin_text(c) -> str:
    """The margin in the criterion's own unit, signed (positive: safe side)."""
    if not math.isfinite(c.margin):
        return "no bound"
    if c.name in SHARES:
        return f"{100 * c.margin:+.3g} pts"
    return f"{c.margin:+.3g} {'/h' if c.unit == '1/h' else c.unit}"


def _decide(c, k_word: str = "flights") -> str:
    if c.verdict == PASS:
        return "PASS"
    if c.verdict == FAIL:
        return "FAIL"
    return (f"INCONCLUSIVE: about {c.seeds_needed} {k_word} would decide" if c.seeds_needed
            else "INCONCLUSIVE: more flights at this record cannot decide")


def sentence(c, conf: float, flights: int) -> str:
    """One plain sentence per criterion: the bound, what is allowed, what was seen, and
    what would decide."""
    text = _sentence(c, conf, flights)
    return text[0].upper() + text[1:]


def _sentence(c, conf: float, flights: int) -> str:
    pc = f"{100 * conf:g} %"
    u = _unit(c)
    if c.name.startswith("paths agree"):
        side = "smallest" if c.verdict == FAIL else "largest"
        what = "v_eff" if "v_eff" in c.name else "collision rate"
        return (f"{side} loop − fast difference of the {what} within the {pc} bounds: "
                f"±{_q(c.bound, u)}; allowed ±{_q(c.threshold, u)}; {c.detail.split(';')[0]} — "
                f"{_decide(c, 'loop seeds')}.")
    upper = c.name in UPPER
    side = ("lower" if c.verdict == FAIL else "upper") if upper else ("upper" if c.verdict == FAIL else "lower")
    allowed = "allowed" if upper else "required"
    what = {"collision rate": "the collision rate",
            "minimum separation": "the share of flights passing closer than the minimum separation",
            "jammed share": "the share of vehicles that reached no target",
            "v_eff": "the mean v_eff"}.get(c.name, c.name)
    if c.name == "collision rate":
        seen = c.detail.split(" events in ")[0]
        seen = f"{seen} seen in {flights} flights ({c.detail.split(' in ', 1)[1]})"
    else:
        seen = c.detail
    if not math.isfinite(c.bound):
        return f"{what}: no {pc} bound from {flights} flight(s) ({seen}) — {_decide(c)}."
    return (f"{side} {pc} bound of {what}: {_q(c.bound, u)}; {allowed} {_q(c.threshold, u)}; "
            f"{seen} — {_decide(c)}.")


def deciding(r: CaseResult):
    """The criterion that decides the case's verdict: a FAIL one, else the INCONCLUSIVE
    one needing the most seeds, else the PASS with the smallest relative margin."""
    crit = r.all_criteria
    for v in (FAIL, INCONCLUSIVE):
        bad = [c for c in crit if c.verdict == v]
        if bad:
            return max(bad, key=lambda c: (c.seeds_needed is None, c.seeds_needed or 0, -relative_margin(c)))
    return min(crit, key=relative_margin)


def case_dict(r: CaseResult) -> dict[str, Any]:
    return {"key": r.spec.key, "case": r.spec.case, "label": r.spec.label,
            "scenario": r.spec.scenario or None, "verdict": r.verdict,
            "seeds_needed": r.seeds_needed, "failures": r.failures,
            "criteria": [c.to_dict() for c in r.criteria],
            "agreement": [c.to_dict() for c in r.agreement],
            "flights": [{"seed": f.seed, "collisions": f.collisions,
                         "min_separation_m": f.min_separation_m if math.isfinite(f.min_separation_m) else None,
                         "v_eff_m_s": f.v_eff_m_s, "jammed": f.jammed, "vehicle_hours": f.vehicle_hours}
                        for f in r.flights],
            "loop": r.loop}


def summary(results: list[CaseResult], profile_dict: dict, params_dict: dict, meta: dict) -> dict:
    return {"verdict": overall(results), "profile": profile_dict, "params": params_dict,
            "params_sha256": params_hash(params_dict), **meta,
            "cases": [case_dict(r) for r in results]}


def _fmt(x: float, spec: str = ".3g") -> str:
    return "n/a" if x is None or not math.isfinite(x) else format(x, spec)


MARK = {PASS: "✓", FAIL: "✗", INCONCLUSIVE: "?"}


def _cell(c) -> str:
    """The judged bound and the limit, behind the verdict's mark: ``✓ 0.14 (max 5)``."""
    if c.name.startswith("paths agree"):
        return f"{MARK[c.verdict]} ±{_fmt(c.bound)} (max ±{c.threshold:g})"
    lim = "max" if c.name in UPPER else "min"
    if c.name in SHARES:
        return f"{MARK[c.verdict]} {_fmt(100 * c.bound)} % ({lim} {100 * c.threshold:g} %)"
    return f"{MARK[c.verdict]} {_fmt(c.bound)} ({lim} {c.threshold:g})"


def _toml(profile_dict: dict) -> str:
    lines = []
    for sec, body in profile_dict.items():
        lines.append(f"[{sec}]")
        for k, v in body.items():
            lines.append(f"{k} = {json.dumps(v, ensure_ascii=False)}")
        lines.append("")
    return "\n".join(lines).rstrip() + "\n"


def _title(r: CaseResult) -> str:
    return f"{r.spec.label}{' [' + r.spec.scenario + ']' if r.spec.scenario else ''}"


def verdict_table(results: list[CaseResult]) -> list[str]:
    """The verdict table: one row per case, the bound of each criterion against its
    threshold, the deciding criterion with its margin in its own unit."""
    out = ["| case | verdict | collisions per flight-h (upper bound) | flights with a close pass "
           "(upper bound) | v_eff m/s (lower bound) | jammed share (upper bound) | paths agree | "
           "deciding criterion: margin | to decide |",
           "|---|---|---|---|---|---|---|---|---|"]
    for r in results:
        by = {c.name: c for c in r.criteria}
        cells = [_cell(by[n]) if n in by else "—" for n in
                 ("collision rate", "minimum separation", "v_eff", "jammed share")]
        agree = " / ".join(_cell(c) for c in r.agreement) if r.agreement else "—"
        d = deciding(r)
        notes = list(r.failures)
        if r.verdict == INCONCLUSIVE:
            loop = d.name.startswith("paths agree")
            notes.append((f"≈ {r.seeds_needed} {'loop ' if loop else ''}seeds") if r.seeds_needed
                         else "not by more seeds")
        out.append(f"| {_title(r)} | **{r.verdict}** | " + " | ".join(cells)
                   + f" | {agree} | {d.name}: {margin_text(d)} | {'; '.join(notes)} |")
    return out


def report_md(s: dict, results: list[CaseResult]) -> str:
    prof = s["profile"]
    conf = prof["acceptance"]["confidence"]
    from_logs = s.get("logs") is not None
    out = [f"# Pre-flight validation: {s['verdict']}", ""]
    out += verdict_table(results)
    out += ["", "✓ PASS, ✗ FAIL, ? INCONCLUSIVE; each cell is the judged one-sided bound and, in "
            "brackets, the profile's limit; the margin is in the criterion's own unit (positive = "
            "safe side, pts = percentage points).", "", f"Parameter set `{s['params_source']}` ({s['params']['algo']}, sha256 "
            f"`{s['params_sha256'][:16]}…`) against profile **{prof['profile']['name']}**"
            + (f" — {prof['profile']['description']}" if prof['profile'].get('description') else ""),
            ""]
    if from_logs:
        out += [f"Judged from {len(s['logs'])} flown log(s), not flown here; one-sided bounds at "
                f"{100 * conf:g} % confidence. The logs stand for: "
                + "; ".join(f"{k} ({len(v)} logs)" for k, v in s["stands_for"].items())
                + ". " + s.get("not_judged", ""), ""]
    else:
        out += [f"{len(s['seeds'])} fast-path flights per case (seeds {s['seeds'][0]}–{s['seeds'][-1]}), "
                f"one-sided bounds at {100 * conf:g} % confidence; the nominal case once more in "
                f"the loop (`uavtraffic run`, lockstep) over seeds "
                f"{', '.join(map(str, s['loop_seeds']))}, its agreement with the fast path an "
                "equivalence test at the same confidence.", ""]
    for note in s.get("notes", []):
        out.append(f"> note: {note}")
    out += ["", "![margins](plots/margins.png)", "", "## Cases", ""]
    for r in results:
        out.append(f"### {_title(r)}: {r.verdict}")
        out.append("")
        for c in r.all_criteria:
            out.append(f"- {sentence(c, conf, len(r.flights))}")
        for f in r.failures:
            out.append(f"- **{f}**")
        if r.loop:
            out += _loop_lines(r.loop)
        out += ["", f"![{r.spec.key}](plots/{_plot_name(r)})", ""]
    out += ["## Profile", "", "```toml", _toml(prof).rstrip(), "```", "", "## Provenance", "",
            f"- parameter set: `{s['params_source']}`, sha256 `{s['params_sha256']}`",
            f"- commit: `{s['provenance'].get('commit')}`"]
    if from_logs:
        out += [f"- logs: {', '.join('`' + x + '`' for x in s['logs'])}"]
    else:
        out += [f"- seeds: {s['seeds'][0]}–{s['seeds'][-1]} (fast path), {s['loop_seeds']} (loop)",
                f"- evaluator: {s['evaluator']}; wall {s['wall_s']:.1f} s"]
    out += [f"- created {s['provenance']['created_utc']} on {s['provenance']['machine']['platform']}",
            "", "```json", json.dumps(s["params"], indent=2), "```", ""]
    return "\n".join(out)


def _loop_lines(loop: dict) -> list[str]:
    out = []
    for f in loop["flights"]:
        if "error" in f:
            out.append(f"- in the loop, seed {f['seed']}: {f['error']}")
        else:
            out.append(f"- in the loop, seed {f['seed']}: v_eff {f['v_eff']:.3f} m/s, {f['collisions']} "
                       f"collisions, lost companions {f['losses']['companions'] or 'none'}, "
                       f"log `evidence/{f['log_file']}`")
    if "agreement" in loop:
        d = loop["agreement"]["v_eff_diff_per_seed_m_s"]
        out.append("- v_eff loop − fast per seed: " + ", ".join(f"{x:+.3f}" for x in d) + " m/s")
    if "lost" in loop:
        ev = loop["lost"]
        fs = ev["failsafe_events"]
        out.append(f"- companion killed at t = {ev['fault_at_s']:.1f} s; PX4 failsafe in the log: "
                   + (f"“{fs[0]['text']}” at t = {fs[0]['t_s']:.1f} s, vehicle then held within "
                      f"{ev.get('held_drift_m', float('nan')):.1f} m" if fs else "none"))
    return out


def _plot_name(r: CaseResult) -> str:
    return f"{r.spec.key.replace('[', '-').rstrip(']')}.png"


def write_plots(results: list[CaseResult], plots: Path, thresholds: dict) -> None:
    """Per case: the nearest-neighbour distance distribution and v_eff over time; and
    the margins of every case at a glance."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plots.mkdir(parents=True, exist_ok=True)
    colours = {PASS: "tab:green", FAIL: "tab:red", INCONCLUSIVE: "tab:orange"}
    for r in results:
        fig, (a, b) = plt.subplots(1, 2, figsize=(10, 3.6))
        hist = np.sum([f.sep_hist for f in r.flights], axis=0)
        w = SEP_BINS_M[1] - SEP_BINS_M[0]
        a.bar(SEP_BINS_M, hist / max(1, hist.sum()) / w, width=w, align="edge", color="tab:blue", alpha=0.7)
        mins = [min(f.min_separation_m, 12.0) for f in r.flights]
        a.plot(mins, np.zeros(len(mins)), "|", color="k", ms=14, label="per-flight minimum")
        a.axvline(thresholds["min_separation_m"], color="tab:red", ls="--", label="threshold")
        a.axvline(3.0, color="grey", ls=":", label="r_coll")
        a.set(xlabel="distance to nearest vehicle (m)", ylabel="density (1/m)",
              title="separation", xlim=(0, SEP_BINS_M[-1]))
        a.legend(fontsize=7)
        width = max(len(f.v_eff_series) for f in r.flights)      # logs may differ in length
        series = np.array([tuple(f.v_eff_series) + (math.nan,) * (width - len(f.v_eff_series))
                           for f in r.flights])
        t = (np.arange(series.shape[1]) + 0.5) * SERIES_DT_S
        with warnings.catch_warnings():          # columns before the window are all NaN
            warnings.simplefilter("ignore", RuntimeWarning)
            m, sd = np.nanmean(series, axis=0), np.nanstd(series, axis=0)
        b.plot(t, m, color="tab:blue", label="mean over flights")
        b.fill_between(t, m - sd, m + sd, color="tab:blue", alpha=0.25, label="± sd")
        b.axhline(thresholds["min_v_eff_m_s"], color="tab:red", ls="--", label="threshold")
        b.set(xlabel="flight time (s)", ylabel="v_eff (m/s)", title="effective velocity")
        b.legend(fontsize=7)
        fig.suptitle(f"{r.spec.label}{' [' + r.spec.scenario + ']' if r.spec.scenario else ''}: {r.verdict}",
                     color=colours[r.verdict])
        fig.tight_layout()
        fig.savefig(plots / _plot_name(r), dpi=90)
        plt.close(fig)
    names = [c.name for c in results[0].criteria]
    fig, ax = plt.subplots(figsize=(10.5, 0.45 * len(results) + 1.5))
    h = 0.8 / len(names)
    hatches = ("", "//", "..", "xx")
    for j, name in enumerate(names):
        for i, r in enumerate(results):
            c = r.criteria[j]
            rm = relative_margin(c)
            ax.barh(i + (j - (len(names) - 1) / 2) * h, rm if math.isfinite(rm) else -1e3, height=h,
                    color=colours[c.verdict], edgecolor="k", lw=0.3, hatch=hatches[j % 4],
                    label=name if i == 0 else None)
    ax.set_yticks(range(len(results)), [f"{r.spec.key} ({r.verdict})" for r in results], fontsize=8)
    ax.axvline(0, color="k", lw=1)
    ax.set_xscale("symlog", linthresh=0.1)
    ax.set(xlabel="(bound − threshold) / threshold, safe side positive (symmetric log scale)",
           title="margins at a glance (green PASS, red FAIL, orange INCONCLUSIVE)")
    leg = ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    for patch in leg.get_patches():
        patch.set_facecolor("white")
    ax.invert_yaxis()
    fig.tight_layout()
    fig.savefig(plots / "margins.png", dpi=90)
    plt.close(fig)


def junit_xml(results: list[CaseResult], suite: str, times_s: dict[str, float], conf: float) -> bytes:
    """One testcase per case; FAIL and INCONCLUSIVE are failures (with their type)."""
    bad = sum(r.verdict != PASS for r in results)
    root = ET.Element("testsuites", name="uavtraffic validate", tests=str(len(results)),
                      failures=str(bad), errors="0")
    ts = ET.SubElement(root, "testsuite", name=suite, tests=str(len(results)), failures=str(bad),
                       errors="0", skipped="0", time=f"{sum(times_s.values()):.3f}")
    for r in results:
        tc = ET.SubElement(ts, "testcase", classname=suite, name=r.spec.key,
                           time=f"{times_s.get(r.spec.key, 0.0):.3f}")
        lines = [f"{c.name}: {sentence(c, conf, len(r.flights))}" for c in r.all_criteria] + r.failures
        if r.verdict != PASS:
            why = r.failures or [f"{c.name}: {c.verdict}" for c in r.all_criteria if c.verdict != PASS]
            msg = "; ".join(why)
            if r.verdict == INCONCLUSIVE:
                msg += f" (needs ≈ {r.seeds_needed} seeds)" if r.seeds_needed else " (not decidable)"
            ET.SubElement(tc, "failure", type=r.verdict, message=msg).text = "\n".join(lines)
        ET.SubElement(tc, "system-out").text = "\n".join(lines)
    return ET.tostring(root, encoding="utf-8", xml_declaration=True)


def new_report_dir(target: Path) -> Path:
    """A temporary directory beside ``target`` to build the report in."""
    target = Path(target)
    if target.exists() and not target.is_dir():
        raise ValueError(f"--report {str(target)!r} exists and is not a directory")
    target.parent.mkdir(parents=True, exist_ok=True)
    return Path(tempfile.mkdtemp(dir=target.parent, prefix=f".{target.name}.tmp-"))


def commit_report_dir(tmp: Path, target: Path) -> None:
    """Put the finished report in place: the old directory (if any) is moved aside
    first and removed only after the rename."""
    target = Path(target)
    old = None
    if target.exists():
        old = Path(tempfile.mkdtemp(dir=target.parent, prefix=f".{target.name}.old-"))
        os.rmdir(old)
        os.replace(target, old)
    os.replace(tmp, target)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def write_text_atomic(path: Path, data: bytes | str) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    with os.fdopen(fd, "wb") as fh:
        fh.write(data.encode() if isinstance(data, str) else data)
    os.replace(tmp, path)

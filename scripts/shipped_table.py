"""The evolved sets as a Markdown table, from their provenance — this script writes every
table in docs/ and evolutions*/README.md that comes from data (the sets of
docs/experiments.md, the flight-profile fields of docs/validation.md from
traffic_algos.validation.profile, a lineage's progress from its generations.csv), never
copied by hand.

    python scripts/shipped_table.py [DIR]     # print; DIR: another folder of sets (evolutions-spe3)
    python scripts/shipped_table.py --write   # regenerate every marked table
    python scripts/shipped_table.py --check   # exit 1 if a committed table is stale

A generated table sits between ``<!-- shipped-table DIR -->`` and ``<!-- /shipped-table -->``
(DIR relative to the repository), ``<!-- progress-table DIR -->`` and ``<!-- /progress-table -->``
(where a lineage's evolutions stand, in evolutions*/README.md), or ``<!-- profile-table -->``
and ``<!-- /profile-table -->``;
tests/test_docs_tables.py runs the check.
"""
from __future__ import annotations

import csv
import json
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
from traffic_algos.algorithms.labels import UNIMPROVED, label, r_target_of  # noqa: E402

PARAMSETS = ROOT / "traffic_algos" / "paramsets"
DOCS = ROOT / "docs"
SECTION = re.compile(r"(<!-- shipped-table (\S+) -->\n)(.*?)(<!-- /shipped-table -->)", re.S)
PROFILES = re.compile(r"(<!-- profile-table -->\n)(.*?)(<!-- /profile-table -->)", re.S)
PROGRESS = re.compile(r"(<!-- progress-table (\S+) -->\n)(.*?)(<!-- /progress-table -->)", re.S)
RUNS_PER_GENERATION = 20 * 3          # the paper-budget lineage: population 20 × 3 seeds


def table(root: Path) -> str:
    """The table of every finished evolution (one with a final choice) under ``root``."""
    lines = ["| set | what it is | MFP (m) | r_target (m) | budget: generations × popsize (runs) | wall | chosen | F | v_eff (m/s) | collisions per run | best-ever / mean / start F |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for d in sorted(root.iterdir()):
        f = d / "provenance.json"
        if not f.is_file():
            continue
        p = json.loads(f.read_text())
        sel, b, cfg = p["final_selection"], p["budget"], p["config"]
        if sel is None:                # an evolution stopped before its final choice
            continue
        c = sel["scores"][sel["chosen"]]
        alt = " / ".join(f"{sel['scores'][k]['fitness']:.3f}" for k in ("best_ever", "mean", "start")
                         if k in sel["scores"])
        start = f"its start, `{cfg['start']}`" if cfg.get("start") else "the hand-tuned default"
        what = (f"**not improved: {start}**" if label(p) == UNIMPROVED
                else "constrained evolution" if cfg.get("max_collisions") is not None else "evolved")
        lines.append(f"| `{d.name}` | {what} | {cfg['mfp_m'][0]:g} | {r_target_of(p):g} | "
                     f"{b['generations']} × {cfg['popsize']} ({b['runs']}) | "
                     f"{p['wall_s'] / 60:.1f} min | {sel['chosen']} | {c['fitness']:.3f} | {c['v_eff']:.2f} | "
                     f"{c['collisions']:.1f} | {alt} |")
    return "\n".join(lines) + "\n"


def _cell(value) -> str:
    if value is None:
        return "—"
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, (list, tuple)):
        return f"`{', '.join(map(str, value))}`"
    return f"{value:g}" if isinstance(value, (int, float)) else str(value)


def profile_table() -> str:
    """Every flight-profile field with its unit, the two built-in profiles' values and its
    meaning, from traffic_algos.validation.profile (the fields' declarations and profiles/*.toml)."""
    sys.path.insert(0, str(ROOT))
    from traffic_algos.validation.profile import field_table, load_profile

    default, strict = load_profile("default"), load_profile("strict")
    lines = ["| field | unit | default | strict | meaning |", "|---|---|---|---|---|"]
    for key, unit, text in field_table():
        name = key.split(".", 1)[1]
        lines.append(f"| `{key}` | {unit} | {_cell(getattr(default, name))} | "
                     f"{_cell(getattr(strict, name))} | {text} |")
    return "\n".join(lines) + "\n"


def progress_table(root: Path) -> str:
    """Where each evolution of a lineage stands, from its generations.csv (constrained
    evolutions, objective v_eff: the best feasible v_eff so far and its collisions)."""
    lasts = {}
    for d in sorted(p for p in root.iterdir() if (p / "generations.csv").is_file()):
        with open(d / "generations.csv", newline="") as fh:
            lasts[d.name] = list(csv.DictReader(fh))[-1]
    if any(last.get("objective") == "v_eff" for last in lasts.values()):
        from traffic_algos.experiments.study import PAPER_COLUMNS, PAPER_TABLE_II

        v_col, c_col = PAPER_COLUMNS.index("v_eff_1"), PAPER_COLUMNS.index("coll_1")
        lines = ["| set | generations | runs | best-so-far v_eff (m/s, its 3 seeds) | its "
                 "collisions per run | feasible | feasible candidates, last generation | "
                 "paper (t_del 1 s): v_eff at collisions |", "|---|---|---|---|---|---|---|---|"]
        for name, last in lasts.items():
            g = int(last["generation"])
            algo, _, scenario = name.split("-")[:3]
            row = PAPER_TABLE_II.get((algo, scenario))
            paper = f"{row[v_col]:g} at {row[c_col]:g}" if row else ""
            lines.append(f"| {name} | {g} | {g * RUNS_PER_GENERATION} | "
                         f"{float(last['best_so_far_v_eff']):.3f} | "
                         f"{float(last['best_so_far_collisions']):.2f} | "
                         f"{last['best_so_far_feasible'].lower()} | {last['feasible_candidates']} "
                         f"| {paper} |")
        return "\n".join(lines) + "\n"
    from traffic_algos.experiments.convergence import CONVERGENCE_TOLERANCE, convergence, median_history

    lines = ["| set | generations | runs | best-so-far F (one candidate, its 3 seeds) "
             "| median F, last generation | median F, last 10 generations against the 10 before |",
             "|---|---|---|---|---|---|"]
    for name, last in lasts.items():
        g, change = int(last["generation"]), convergence(median_history(root / name))
        trend = "too few generations" if change is None else f"{change:+.1%}" + (
            " (converged)" if abs(change) <= CONVERGENCE_TOLERANCE else "")
        lines.append(f"| {name} | {g} | {g * RUNS_PER_GENERATION} | "
                     f"{float(last['best_so_far']):.3f} | {float(last['median_fitness']):.3f} | "
                     f"{trend} |")
    return "\n".join(lines) + "\n"


def regenerate(text: str) -> str:
    """``text`` with every marked table replaced by the script's output."""
    text = SECTION.sub(lambda m: m.group(1) + table(ROOT / m.group(2)) + m.group(4), text)
    text = PROGRESS.sub(lambda m: m.group(1) + progress_table(ROOT / m.group(2)) + m.group(4),
                        text)
    if PROFILES.search(text):
        text = PROFILES.sub(lambda m: m.group(1) + profile_table() + m.group(3), text)
    return text


def stale_docs() -> list[Path]:
    """The docs/*.md files whose generated tables differ from what the script prints now."""
    docs = sorted(DOCS.glob("*.md")) + sorted(DOCS.parent.glob("evolutions*/README.md"))
    return [p for p in docs if regenerate(p.read_text()) != p.read_text()]


def main(argv: list[str]) -> int:
    if argv[:1] == ["--write"]:
        for p in stale_docs():
            p.write_text(regenerate(p.read_text()))
            print(f"rewrote {p.relative_to(ROOT)}")
        return 0
    if argv[:1] == ["--check"]:
        stale = stale_docs()
        for p in stale:
            print(f"{p.relative_to(ROOT)}: a generated table is stale; run "
                  "python scripts/shipped_table.py --write", file=sys.stderr)
        return 1 if stale else 0
    sys.stdout.write(table(Path(argv[0]) if argv else PARAMSETS))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

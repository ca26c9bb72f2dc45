"""The v_eff–collisions trade-off of one algorithm in one scenario.

Points come from the evolutions' own records: every candidate in an evolution's
``candidates.csv`` (evolutions since the constrained objective exist keep them), else the
best candidate of each generation in its ``generations.csv`` (older evolutions), or, with
caps, the final choice of one constrained evolution per cap.  Each point's figures are the
mean per run over the seeds that candidate flew (1–3 seeds for the evolutions' candidates:
noisy; 10 fresh seeds for a final choice).  The *front* is the set of points no other point
beats in both (higher v_eff and no more collisions, or as fast with fewer).
"""
from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Iterable, Sequence

from traffic_algos.experiments.figures import _pyplot, _save
from traffic_algos.experiments.study import PAPER_COLUMNS, PAPER_TABLE_II
from traffic_algos.sim.scenarios import LEGACY_R_TARGET_M


def parse_caps(text: str) -> list[float]:
    """``C1,C2,…``: collision caps, each ≥ 0, strictly increasing (ValueError otherwise)."""
    parts = [p.strip() for p in text.split(",")]
    if not text.strip() or any(not p for p in parts):
        raise ValueError(f"--caps {text!r}: give a comma-separated list of collision caps, e.g. 0.5,1,2")
    try:
        caps = [float(p) for p in parts]
    except ValueError:
        raise ValueError(f"--caps {text!r}: not a list of numbers") from None
    if any(not c >= 0 or c != c or c == float("inf") for c in caps):
        raise ValueError(f"--caps {text!r}: every cap must be a finite number >= 0")
    if any(b <= a for a, b in zip(caps, caps[1:])):
        raise ValueError(f"--caps {text!r}: caps must be sorted, strictly increasing")
    return caps


def pareto(points: Sequence[dict]) -> list[dict]:
    """The non-dominated points (max v_eff, min collisions), by increasing collisions."""
    pts = sorted(points, key=lambda p: (p["collisions"], -p["v_eff"]))
    front, best_v = [], float("-inf")
    for p in pts:
        if p["v_eff"] > best_v:
            front.append(p)
            best_v = p["v_eff"]
    return front


def _matches(prov: dict, algo: str, scenario: str, dim: int, r_target_m: float) -> bool:
    cfg = prov.get("config") or {}
    return (cfg.get("algo") == algo and list(cfg.get("scenarios", ())) == [scenario]
            and cfg.get("dim") == dim
            and float(cfg.get("r_target_m", LEGACY_R_TARGET_M)) == r_target_m)


def r_targets_available(roots: Iterable[Path], algo: str, scenario: str, dim: int) -> list[float]:
    """The capture rules the evolutions of this algo/scenario/dim under ``roots`` flew."""
    found = set()
    for root in roots:
        for folder in sorted(p for p in Path(root).iterdir() if p.is_dir()) if Path(root).is_dir() else ():
            cfg = (_provenance(folder) or {}).get("config") or {}
            if (cfg.get("algo"), list(cfg.get("scenarios", ())), cfg.get("dim")) == (algo, [scenario], dim):
                found.add(float(cfg.get("r_target_m", LEGACY_R_TARGET_M)))
    return sorted(found)


def _provenance(folder: Path) -> dict | None:
    """An evolution's provenance, or once shipped (``--ship`` moves the file into the
    package), its configuration from the checkpoint; None if it has neither."""
    from dataclasses import asdict

    from traffic_algos.algorithms.labels import read_provenance
    from traffic_algos.experiments.evolve import CHECKPOINT, load_checkpoint

    prov = read_provenance(folder)
    if prov is not None:
        return prov
    if not (folder / CHECKPOINT).is_file():
        return None
    try:
        return {"config": asdict(load_checkpoint(folder).config)}
    except ValueError:
        return None


def _rows(path: Path) -> list[dict]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def evolution_points(roots: Iterable[Path], algo: str, scenario: str, dim: int,
                     r_target_m: float) -> tuple[list[dict], list[str]]:
    """Every candidate (or generation best) of the matching evolutions under ``roots``;
    also the folders used."""
    points, used = [], []
    for root in roots:
        if not root.is_dir():
            continue
        for folder in sorted(p for p in root.iterdir() if p.is_dir()):
            prov = _provenance(folder)
            if prov is None:
                continue
            if not _matches(prov, algo, scenario, dim, r_target_m):
                continue
            seeds = (prov.get("config") or {}).get("seeds_per_eval", 1)
            if (folder / "candidates.csv").is_file():
                for r in _rows(folder / "candidates.csv"):
                    points.append({"v_eff": float(r["v_eff"]), "collisions": float(r["collisions"]),
                                   "fitness": float(r["fitness"]), "source": folder.name,
                                   "kind": "candidate", "generation": int(r["generation"]),
                                   "seeds": seeds})
            elif (folder / "generations.csv").is_file():
                for r in _rows(folder / "generations.csv"):
                    points.append({"v_eff": float(r["best_v_eff"]),
                                   "collisions": float(r["best_collisions"]),
                                   "fitness": float(r["best_fitness"]), "source": folder.name,
                                   "kind": "generation best", "generation": int(r["generation"]),
                                   "seeds": seeds})
            else:
                continue
            used.append(str(folder))
    return points, used


def chosen_point(folder: Path, name: str) -> dict | None:
    """A finished evolution's (or shipped set's) final choice as a point, or None."""
    try:
        prov = json.loads((Path(folder) / "provenance.json").read_text())
        sel = prov["final_selection"]
        s = sel["scores"][sel["chosen"]]
    except (OSError, ValueError, KeyError, TypeError):
        return None
    return {"v_eff": float(s["v_eff"]), "collisions": float(s["collisions"]),
            "fitness": float(s["fitness"]), "source": name, "kind": "final choice",
            "seeds": len(sel.get("seeds") or ()), "cap": (prov.get("config") or {}).get("max_collisions"),
            "r_target_m": float((prov.get("config") or {}).get("r_target_m", LEGACY_R_TARGET_M))}


def paper_point(algo: str, scenario: str) -> dict | None:
    """Table II of the paper at t_del = 1 s for this row, or None."""

    row = PAPER_TABLE_II.get((algo, scenario))
    if row is None:
        return None
    d = dict(zip(PAPER_COLUMNS, row))
    return {"v_eff": d["v_eff_1"], "collisions": d["coll_1"], "source": "paper, Table II",
            "kind": "paper"}


def marks_for(algo: str, scenario: str, dim: int, r_target_m: float) -> dict[str, dict | None]:
    """The points a front is judged by: the paper's Table II row (2D), the shipped F-optimal
    set and the shipped ``tableii`` set, each named with its capture rule if it differs."""
    from traffic_algos.algorithms.params import PARAMSETS_DIR, set_name

    name = set_name(algo, scenario, dim)
    marks = {"paper": paper_point(algo, scenario) if dim == 2 else None,
             "F-optimal set": chosen_point(PARAMSETS_DIR / name, name),
             "tableii set": chosen_point(PARAMSETS_DIR / f"{name}-tableii", f"{name}-tableii")}
    for k in list(marks):
        p = marks[k]
        if p is not None and p.get("r_target_m", r_target_m) != r_target_m:
            marks[f"{k} (at r_target {p['r_target_m']:g} m)"] = marks.pop(k)
    return marks


def draw_front(ax, points: Sequence[dict], front: Sequence[dict], marks: dict[str, dict | None],
               title: str, legend: bool = True) -> None:
    """All points grey, the front as a line, the marked points (paper, our sets) on top."""
    if points:
        ax.plot([p["collisions"] for p in points], [p["v_eff"] for p in points], ".",
                color="0.7", ms=3, label=f"candidates flown ({len(points)})")
    if front:
        ax.step([p["collisions"] for p in front], [p["v_eff"] for p in front], "-o",
                where="post", color="C0", ms=4, lw=1.5, label="front (non-dominated)")
    styles = {"paper": ("*", "C3", 14), "F-optimal set": ("D", "C2", 8), "tableii set": ("s", "C1", 8)}
    for name, p in marks.items():
        if p is None:
            continue
        m, c, s = styles.get(name.split(" (")[0], ("^", "C4", 8))
        ax.plot([p["collisions"]], [p["v_eff"]], m, color=c, ms=s, mec="k", label=name)
    ax.set_xlabel("collisions per run")
    ax.set_ylabel("v_eff (m/s)")
    ax.set_xscale("symlog", linthresh=0.5)
    top = max([p["collisions"] for p in points] + [1.0])
    ax.set_xticks([0] + [10.0 ** k for k in range(5) if 10.0 ** k <= 3 * top])
    ax.grid(alpha=0.3)
    if legend:
        ax.legend(fontsize=8, loc="lower right")
    ax.set_title(title, fontsize=10)


def plot_front(path: Path, points: Sequence[dict], front: Sequence[dict],
               marks: dict[str, dict | None], title: str) -> None:
    """One front in one figure."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 4.5))
    draw_front(ax, points, front, marks, title)
    fig.tight_layout()
    _save(fig, path)


def plot_fronts(path: Path, panels: Sequence[tuple[list, list, dict, str]], columns: int = 5) -> None:
    """Several fronts in one figure, one panel each (points, front, marks, title); one legend."""
    plt = _pyplot()
    rows = -(-len(panels) // columns)
    fig, axes = plt.subplots(rows, columns, figsize=(3.4 * columns, 3.0 * rows), squeeze=False)
    for ax, (points, front, marks, title) in zip(axes.flat, panels):
        other = [k.replace(" (at", " at").rstrip(")") for k in marks if " (at r_target" in k]
        draw_front(ax, points, front, marks, title + "".join(f"\n({o})" for o in other[:1]),
                   legend=False)
    for ax in list(axes.flat)[len(panels):]:
        ax.set_visible(False)
    handles: dict = {}
    for ax in axes.flat:
        for h, lab in zip(*ax.get_legend_handles_labels()):
            handles.setdefault(lab.split(" (")[0], h)      # one entry per kind of mark
    fig.legend(list(handles.values()), list(handles), loc="lower center",
               ncol=len(handles), fontsize=9, frameon=False)
    fig.tight_layout(rect=(0, 0.05, 1, 1))
    _save(fig, path)

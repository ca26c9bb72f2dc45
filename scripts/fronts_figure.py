"""The v_eff–collisions fronts of the ten 2D rows of Table II in one figure (README).

    python scripts/fronts_figure.py [--out docs/fronts-2d.png] [--r-target 10]
        [--dir evolutions-paper --dir evolutions-tableii]

Each panel is what ``uavtraffic front --algo A --scenario S --dir …`` draws for its row:
every candidate the evolutions under the ``--dir`` folders flew at that capture rule, the
non-dominated front, the paper's point (t_del = 1 s), our F-optimal and ``tableii`` sets.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from traffic_algos.experiments import front as fr  # noqa: E402
from traffic_algos.experiments.study import PAPER_TABLE_II  # noqa: E402

DIRS = ("evolutions-paper", "evolutions-tableii")


def panels(roots: list[Path], r_target_m: float) -> list[tuple[list, list, dict, str]]:
    out = []
    for algo, scenario in sorted(PAPER_TABLE_II, key=lambda k: (k[0] != "cv", k)):
        points, used = fr.evolution_points(roots, algo, scenario, 2, r_target_m)
        title = f"{algo.upper()} {scenario.upper()}: {len(points)} candidates"
        out.append((points, fr.pareto(points), fr.marks_for(algo, scenario, 2, r_target_m), title))
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "fronts-2d.png")
    ap.add_argument("--r-target", type=float, default=10.0)
    ap.add_argument("--dir", action="append", type=Path, default=None)
    args = ap.parse_args()
    roots = args.dir or [ROOT / d for d in DIRS]
    fr.plot_fronts(args.out, panels(roots, args.r_target))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

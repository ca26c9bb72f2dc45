"""Print the shipped evolved sets as a Markdown table (README), from their provenance.

    python scripts/shipped_table.py [DIR]     # DIR: another folder of sets (evolutions-spe3)
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from traffic_algos.labels import UNIMPROVED, label, r_target_of  # noqa: E402

PARAMSETS = Path(__file__).resolve().parent.parent / "traffic_algos" / "paramsets"


def main() -> None:
    print("| set | what it is | MFP (m) | r_target (m) | budget: generations × popsize (runs) | wall | chosen | F | v_eff (m/s) | collisions per run | best-ever / mean / start F |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    root = Path(sys.argv[1]) if len(sys.argv) > 1 else PARAMSETS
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
        what = ("**not improved: the hand-tuned default**" if label(p) == UNIMPROVED
                else "constrained evolution" if cfg.get("max_collisions") is not None else "evolved")
        print(f"| `{d.name}` | {what} | {cfg['mfp_m'][0]:g} | {r_target_of(p):g} | "
              f"{b['generations']} × {cfg['popsize']} ({b['runs']}) | "
              f"{p['wall_s'] / 60:.1f} min | {sel['chosen']} | {c['fitness']:.3f} | {c['v_eff']:.2f} | "
              f"{c['collisions']:.1f} | {alt} |")


if __name__ == "__main__":
    main()

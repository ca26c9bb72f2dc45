"""``uavtraffic paramsets``: the shipped parameter sets, each labelled with what it is."""
from __future__ import annotations

import argparse
import json

from traffic_algos.algorithms.labels import describe, label, r_target_of, read_provenance


def rows() -> list[dict]:
    from traffic_algos.algorithms.params import PARAMSETS_DIR, shipped_sets

    out = []
    for name in shipped_sets():
        prov = read_provenance(PARAMSETS_DIR / name)
        sel = (prov or {}).get("final_selection") or {}
        score = (sel.get("scores") or {}).get(sel.get("chosen"), {})
        out.append({"name": name, "label": label(prov), "description": describe(prov),
                    "r_target_m": r_target_of(prov), "fitness": score.get("fitness"),
                    "v_eff": score.get("v_eff"), "collisions": score.get("collisions")})
    return out


def cmd_paramsets(args: argparse.Namespace) -> int:
    table = rows()
    if args.json:
        print(json.dumps({"paramsets": table}))
        return 0
    w = max([4] + [len(r["name"]) for r in table])
    print(f"  {'set':<{w}} {'r_target':>8} {'F':>6} {'v_eff':>6} {'coll.':>6}  what it is")
    for r in table:
        f = "" if r["fitness"] is None else f"{r['fitness']:.3f}"
        v = "" if r["v_eff"] is None else f"{r['v_eff']:.2f}"
        c = "" if r["collisions"] is None else f"{r['collisions']:.1f}"
        print(f"  {r['name']:<{w}} {r['r_target_m']:7g}m {f:>6} {v:>6} {c:>6}  {r['description']}")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("paramsets", help="list the shipped parameter sets and what each one is",
                       description="Every shipped parameter set with the capture rule it was "
                       "evolved under, its final-selection figures and whether evolution "
                       "improved it at all.")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=cmd_paramsets)

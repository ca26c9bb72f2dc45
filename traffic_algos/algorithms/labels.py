"""What a parameter set is, said plainly: evolved, or the hand-tuned default that no
evolution improved (its final selection chose the starting point).

One function decides it from a set's provenance, so the evolution's own provenance, the
``uavtraffic paramsets`` listing and the README table (``scripts/shipped_table.py``) all
say the same thing.
"""
from __future__ import annotations

import json
from pathlib import Path

from traffic_algos.sim.scenarios import LEGACY_R_TARGET_M

EVOLVED = "evolved"
UNIMPROVED = "unimproved"          # the final selection kept the starting point
UNFINISHED = "unfinished"          # no final selection yet
HAND_TUNED = "hand-tuned"          # no provenance: an algorithm's default


def label(prov: dict | None) -> str:
    """``evolved``, ``unimproved`` (final choice == "start"), ``unfinished`` or ``hand-tuned``."""
    if not prov:
        return HAND_TUNED
    sel = prov.get("final_selection")
    if not sel:
        return UNFINISHED
    return UNIMPROVED if sel.get("chosen") == "start" else EVOLVED


def describe(prov: dict | None) -> str:
    """One phrase for listings: what the set is and where it came from (and its note, if
    its provenance carries one, e.g. that the controller changed since)."""
    text = _describe(prov)
    return f"{text}; NOTE: {prov['note']}" if prov and prov.get("note") else text


def _describe(prov: dict | None) -> str:
    lab = label(prov)
    if lab == UNIMPROVED:
        start = prov.get("start") or "the hand-tuned default"
        return (f"NOT improved by evolution: {start} (the start point won the final "
                f"selection over {prov['budget']['generations']} generations)")
    if lab == EVOLVED:
        what = "constrained " if (prov.get("config") or {}).get("max_collisions") is not None else ""
        return (f"{what}evolved ({prov['final_selection']['chosen']}, "
                f"{prov['budget']['generations']} generations, {prov['budget']['runs']} runs)")
    if lab == UNFINISHED:
        return "evolution unfinished (no final selection)"
    return "hand-tuned default"


def label_fields(prov: dict) -> dict:
    """The keys an evolution's provenance carries: ``label``, ``improved_by_evolution``."""
    lab = label(prov)
    return {"label": lab, "improved_by_evolution": None if lab == UNFINISHED else lab == EVOLVED}


def r_target_of(prov: dict | None) -> float:
    """The capture rule a set was evolved under (sets from before it was a parameter: 5 m)."""
    return float(((prov or {}).get("config") or {}).get("r_target_m", LEGACY_R_TARGET_M))


def read_provenance(folder: Path) -> dict | None:
    try:
        return json.loads((Path(folder) / "provenance.json").read_text())
    except (OSError, ValueError):
        return None

"""Evolve (or continue evolving) every shipped parameter set, round-robin, and ship them.

    nice -n 19 python scripts/evolve_shipped.py [--step 5] [--max-generations 60]
        [--until HH:MM] [--popsize 12] [--seeds-per-eval 1] [--workers 2]
        [--only NAME[,NAME...]] [--dir evolutions]
    python scripts/evolve_shipped.py --ship [--dir D]  # copy results into the package
    python scripts/evolve_shipped.py --reselect      # make every final choice again

Each set's evolution lives in ``evolutions/<name>/`` (checkpoint included, so a later
session resumes it with the same command).  A round gives every set ``--step`` more
generations; rounds repeat until ``--max-generations`` or the ``--until`` wall-clock time
(UTC).  ``--dir`` keeps a second lineage of evolutions (e.g. with more seeds per
candidate: ``--dir evolutions-spe3 --popsize 16 --seeds-per-eval 3``); ``--popsize`` and
``--seeds-per-eval`` apply when an evolution starts, a resumed one keeps its own.  The
final-selection seeds depend only on the evolution seed (1), so every lineage's final
choices are scored on the same 10 seeds.  ``--ship`` moves params.json and provenance.json
of every finished evolution to ``traffic_algos/paramsets/<name>/`` (the package ships them;
no file is kept twice), unless the set shipped there scored better on the same
final-selection seeds.  The history stays in ``evolutions/<name>/`` (generations.csv,
fitness.png, checkpoint.pkl, which a later round resumes): the shipped set's history is its
first ``budget.generations`` rows of generations.csv (a resumed evolution only appends).
"""
from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
from datetime import datetime, timezone
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
EVOLUTIONS = ROOT / "evolutions"
PARAMSETS = ROOT / "traffic_algos" / "paramsets"
# (scenario, dim, MFP): the paper's evolution densities
SETS = [("star", 2, 25), ("random", 2, 25), ("edge", 2, 25), ("cross", 2, 55), ("line", 2, 110),
        ("random", 3, 25), ("star", 3, 25)]
SHIPPED_FILES = ("params.json", "provenance.json")      # the wheel carries these only


# MVP, the air-traffic baseline, is evolved for the 2D scenarios of the delay study
ALGOS = {"cv": (2, 3), "fifo": (2, 3), "mvp": (2,)}


def names(only: str | None) -> list[tuple[str, str, str, int, int]]:
    out = [(f"{a}-{d}d-{s}", a, s, d, m) for s, d, m in SETS for a, dims in ALGOS.items()
           if d in dims]
    if only:
        keep = set(only.split(","))
        out = [o for o in out if o[0] in keep]
    return out


def generations_done(out: Path) -> int:
    csv = out / "generations.csv"
    return max(0, len(csv.read_text().splitlines()) - 1) if csv.exists() else 0


def past(until: str | None) -> bool:
    if not until:
        return False
    now = datetime.now(timezone.utc)
    hh, mm = (int(x) for x in until.split(":"))
    return (now.hour, now.minute) >= (hh, mm)


def evolve_round(args: argparse.Namespace, target: int) -> None:
    for name, algo, scenario, dim, mfp in names(args.only):
        if past(args.until):
            return
        out = args.dir / name
        if generations_done(out) >= target:
            continue
        cmd = [sys.executable, "-m", "uavtraffic", "evolve", "--generations", str(target),
               "--workers", str(args.workers)]
        if (out / "checkpoint.pkl").exists():
            cmd += ["--resume", str(out)]
        else:
            cmd += ["--algo", algo, "--scenario", scenario, "--dim", str(dim), "--mfp", str(mfp),
                    "--popsize", str(args.popsize), "--seeds-per-eval", str(args.seeds_per_eval),
                    "--seed", "1", "--out", str(out)]
        print(f"[{datetime.now(timezone.utc):%H:%M:%S}] {name} -> generation {target}", flush=True)
        subprocess.run(cmd, check=False)


def reselect(args: argparse.Namespace) -> None:
    """Make the final choice again (after the selection rule changed), for every set."""
    from traffic_algos.evolve import load_checkpoint, save_checkpoint

    for name, *_ in names(args.only):
        out = args.dir / name
        if not (out / "checkpoint.pkl").exists():
            continue
        state = load_checkpoint(out)
        state.selection = None
        save_checkpoint(out, state)
        subprocess.run([sys.executable, "-m", "uavtraffic", "evolve", "--resume", str(out),
                        "--workers", str(args.workers)], check=False)


def chosen_fitness(folder: Path) -> float | None:
    """F of a finished evolution's final choice on its final-selection seeds (the same
    seeds in every session of one evolution), or None."""
    try:
        prov = json.loads((folder / "provenance.json").read_text())
        sel = prov["final_selection"]
        return float(sel["scores"][sel["chosen"]]["fitness"])
    except (OSError, KeyError, TypeError, ValueError):
        return None


def ship(source: Path) -> None:
    """Copy each finished evolution into the package unless the set shipped now scored
    better on the same final-selection seeds (a longer evolution whose final choice came
    out worse does not replace a better earlier one)."""
    for name, *_ in names(None):
        src = source / name
        new = chosen_fitness(src)
        if not (src / "params.json").exists() or new is None:
            continue
        dst = PARAMSETS / name
        old = chosen_fitness(dst)
        if old is not None and old > new:
            print(f"kept {name}: shipped F {old:.4f} > new F {new:.4f}")
            continue
        dst.mkdir(parents=True, exist_ok=True)
        for f in SHIPPED_FILES:
            shutil.move(src / f, dst / f)       # one copy: the package's
        print(f"shipped {name}: F {new:.4f}" + (f" (was {old:.4f})" if old is not None else ""))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--step", type=int, default=5)
    ap.add_argument("--max-generations", type=int, default=60)
    ap.add_argument("--until", default=None, help="stop starting work after HH:MM UTC")
    ap.add_argument("--popsize", type=int, default=12)
    ap.add_argument("--seeds-per-eval", type=int, default=1)
    ap.add_argument("--dir", type=Path, default=EVOLUTIONS, help="where the evolutions live")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--only", default=None)
    ap.add_argument("--ship", action="store_true")
    ap.add_argument("--reselect", action="store_true", help="make every final choice again")
    args = ap.parse_args()
    if args.reselect:
        reselect(args)
        return
    if args.ship:
        ship(args.dir)
        return
    target = args.step
    while target <= args.max_generations and not past(args.until):
        evolve_round(args, target)
        target += args.step


if __name__ == "__main__":
    main()

"""Evolve (or continue evolving) every shipped parameter set, round-robin, and ship them.

    nice -n 19 python scripts/evolve_shipped.py [--step 5] [--max-generations 60]
        [--until HH:MM] [--popsize 12] [--seeds-per-eval 1] [--workers 2]
        [--only NAME[,NAME...]] [--dir evolutions] [--converge-limit G] [--final-history K]
        [--final-seeds S]
    python scripts/evolve_shipped.py --ship [--dir D] [--only N,...]  # into the package
    python scripts/evolve_shipped.py --reselect      # make every final choice again
    python scripts/evolve_shipped.py --tableii [--seeds-per-eval 3] ...  # the -tableii sets

Each set's evolution lives in ``evolutions/<name>/`` (checkpoint included, so a later
session resumes it with the same command).  A round gives every set ``--step`` more
generations; rounds repeat until ``--max-generations`` or the ``--until`` wall-clock time
(UTC).  With ``--converge-limit G``, a set that has not converged by ``--max-generations``
(median F of its last 10 generations within 3 % of the 10 before) goes on, up to G.
``--dir`` keeps a second lineage of evolutions (e.g. with more seeds per candidate: ``--dir
evolutions-spe3 --popsize 16 --seeds-per-eval 3``); ``--popsize`` and ``--seeds-per-eval``
apply when an evolution starts, a resumed one keeps its own. The final-selection seeds
depend only on the evolution seed (1), so every lineage's final choices are scored on the
same 10 seeds. ``--ship`` moves params.json and provenance.json of every finished evolution
to ``traffic_algos/paramsets/<name>/`` (the package ships them; no file is kept twice),
unless the set shipped there scored better on the same final-selection seeds. The history
stays in ``<dir>/<name>/``, which the shipped provenance names as ``history``
(generations.csv, fitness.png, checkpoint.pkl, which a later round resumes): the shipped
set's history is its first ``budget.generations`` rows of
generations.csv (a resumed evolution only appends).

``--tableii`` works on the ten ``<algo>-2d-<scenario>-tableii`` sets instead: constrained
evolutions (``--objective v_eff --max-collisions C``, C = the paper's collisions per run at
t_del = 1 s in Table II) started from the shipped F-optimal set, at least 3 seeds per
candidate; ``--ship --tableii`` compares by the constrained rule, not by F.
"""
from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
from datetime import datetime, timedelta, timezone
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


def tableii_caps() -> dict[str, float]:
    """``<algo>-2d-<scenario>-tableii`` → the paper's collisions per run at t_del = 1 s."""
    from traffic_algos.experiments.study import PAPER_COLUMNS, PAPER_TABLE_II

    col = PAPER_COLUMNS.index("coll_1")
    return {f"{a}-2d-{s}-tableii": row[col] for (a, s), row in PAPER_TABLE_II.items()}


def names(only: str | None, tableii: bool = False) -> list[tuple[str, str, str, int, int]]:
    if tableii:
        mfp = {s: m for s, d, m in SETS if d == 2}
        out = [(name, name.split("-")[0], name.split("-")[2], 2, mfp[name.split("-")[2]])
               for name in tableii_caps()]
    else:
        out = [(f"{a}-{d}d-{s}", a, s, d, m) for s, d, m in SETS for a, dims in ALGOS.items()
               if d in dims]
    if only:
        keep = set(only.split(","))
        out = [o for o in out if o[0] in keep]
    return out


def generations_done(out: Path) -> int:
    csv = out / "generations.csv"
    return max(0, len(csv.read_text().splitlines()) - 1) if csv.exists() else 0


def deadline(until: str | None, now: datetime | None = None) -> datetime | None:
    """The next time of day ``until`` (HH:MM UTC) after ``now``: 00:15 said at 21:55 means
    tomorrow's 00:15, not a time already past (which made a round over midnight a no-op)."""
    if not until:
        return None
    now = now or datetime.now(timezone.utc)
    try:
        hh, mm = (int(x) for x in until.split(":"))
        at = now.replace(hour=hh, minute=mm, second=0, microsecond=0)
    except ValueError:
        sys.stderr.write(f"evolve_shipped.py: error: --until wants HH:MM (UTC), got {until!r}\n")
        raise SystemExit(2)
    return at if at > now else at + timedelta(days=1)


def past(at: datetime | None) -> bool:
    return at is not None and datetime.now(timezone.utc) >= at


def goal(out: Path, target: int, max_generations: int, converge_limit: int | None) -> int | None:
    """The generation the evolution in ``out`` is to reach in the round aiming at ``target``
    (None: nothing to do): ``target``, capped at ``max_generations``; past that, only while it
    has not converged, capped at ``converge_limit``."""
    from traffic_algos.experiments.convergence import converged, median_history

    done = generations_done(out)
    if done < min(target, max_generations):
        return min(target, max_generations)
    if converge_limit is None or done < max_generations or converged(median_history(out)):
        return None
    return min(target, converge_limit) if done < min(target, converge_limit) else None


def evolve_round(args: argparse.Namespace, target: int) -> bool:
    """Bring every set due to ``target`` there; whether any was due."""
    caps, due = tableii_caps(), False
    for name, algo, scenario, dim, mfp in names(args.only, args.tableii):
        if past(args.until):
            return due
        out = args.dir / name
        to = goal(out, target, args.max_generations, args.converge_limit)
        if to is None:
            continue
        due = True
        cmd = [sys.executable, "-m", "uavtraffic", "evolve", "--workers", str(args.workers)]
        aim = str(to)
        if args.converge_limit is not None and to >= args.max_generations:
            # the budget's last round: evolve itself goes on, one generation at a time, until
            # converged, so the set finishes in one call
            cmd += ["--generations", str(args.max_generations),
                    "--converge-limit", str(args.converge_limit)]
            aim = f"{args.max_generations}, then until converged (at most {args.converge_limit})"
        else:
            cmd += ["--generations", str(to)]
        if (out / "checkpoint.pkl").exists():
            cmd += ["--resume", str(out)]
        else:
            cmd += ["--algo", algo, "--scenario", scenario, "--dim", str(dim), "--mfp", str(mfp),
                    "--popsize", str(args.popsize), "--seeds-per-eval", str(args.seeds_per_eval),
                    "--seed", "1", "--out", str(out)]
            if args.tableii:
                cmd += ["--objective", "v_eff", "--max-collisions", f"{caps[name]:g}",
                        "--start", f"{algo}-2d-{scenario}"]
        cmd += selection_flags(args)
        print(f"[{datetime.now(timezone.utc):%H:%M:%S}] {name} -> generation {aim}", flush=True)
        run_evolve(name, cmd)
    return due


def run_evolve(name: str, cmd: list[str]) -> None:
    """Run one ``evolve`` child; if it fails, say so in one line and stop the driver (exit 2
    for a refused input, else 1): a refused input or a crash fails the same way every time,
    so starting it again (the next round, the next set) would only repeat the failure."""
    code = subprocess.run(cmd, check=False).returncode
    if code != 0:
        print(f"evolve_shipped: {name}: evolve exited with status {code}; stopping",
              file=sys.stderr)
        raise SystemExit(2 if code == 2 else 1)


def selection_flags(args: argparse.Namespace) -> list[str]:
    """``--final-history K`` and ``--final-seeds S`` for evolve, those given here (else each
    evolution keeps its own)."""
    return [flag for name, value in (("--final-history", args.final_history),
                                     ("--final-seeds", args.final_seeds)) if value is not None
            for flag in (name, str(value))]


def reselect(args: argparse.Namespace) -> None:
    """Make the final choice again (after the selection rule changed), for every set."""
    from traffic_algos.experiments.evolve import load_checkpoint, save_checkpoint

    for name, *_ in names(args.only, args.tableii):
        out = args.dir / name
        if not (out / "checkpoint.pkl").exists():
            continue
        state = load_checkpoint(out)
        state.selection = None
        save_checkpoint(out, state)
        run_evolve(name, [sys.executable, "-m", "uavtraffic", "evolve", "--resume", str(out),
                          "--workers", str(args.workers), *selection_flags(args)])


def chosen_fitness(folder: Path) -> float | None:
    """F of a finished evolution's final choice on its final-selection seeds (the same
    seeds in every session of one evolution), or None."""
    try:
        prov = json.loads((folder / "provenance.json").read_text())
        sel = prov["final_selection"]
        return float(sel["scores"][sel["chosen"]]["fitness"])
    except (OSError, KeyError, TypeError, ValueError):
        return None


def chosen_key(folder: Path) -> tuple | None:
    """The constrained rank key of a finished evolution's final choice (larger better), or
    None: (feasible, -excess, v_eff) under that evolution's own --max-collisions."""
    from traffic_algos.experiments import constrained as con

    try:
        prov = json.loads((folder / "provenance.json").read_text())
        sel, cfg = prov["final_selection"], prov["config"]
        bounds = (() if cfg.get("max_collisions") is None
                  else (con.Bound("collisions", float(cfg["max_collisions"])),))
        return con.rank_key(sel["scores"][sel["chosen"]], cfg.get("objective", "fitness"), bounds)
    except (OSError, KeyError, TypeError, ValueError):
        return None


def outdated(shipped: Path, new: Path) -> str | None:
    """Why the set shipped in ``shipped`` cannot be compared with the evolution in ``new``
    (None: it can): another capture rule, a controller that has changed since (its
    provenance carries a ``note``), or a final choice made by another rule."""
    from traffic_algos.algorithms.labels import r_target_of, read_provenance

    old_prov, new_prov = read_provenance(shipped), read_provenance(new)
    if old_prov is None or new_prov is None:
        return None
    if r_target_of(old_prov) != r_target_of(new_prov):
        return f"it was evolved under r_target {r_target_of(old_prov):g} m"
    if old_prov.get("note"):        # the only notes said what changed under a shipped set
        return f"its provenance notes: {old_prov['note']}"
    rule = (new_prov.get("final_selection") or {}).get("feasible_rule")
    if rule and rule != (old_prov.get("final_selection") or {}).get("feasible_rule"):
        return "its final choice was made by another rule"
    return None


def record_history(shipped: Path, history: Path) -> None:
    """Name in the shipped provenance the folder that keeps the set's history (generations,
    candidates, checkpoint), relative to the repository when it lies inside it."""
    path = shipped / "provenance.json"
    prov = json.loads(path.read_text())
    where = history.resolve()
    prov["history"] = str(where.relative_to(ROOT) if where.is_relative_to(ROOT) else where)
    path.write_text(json.dumps(prov, indent=2) + "\n")


def ship(source: Path, tableii: bool = False, only: str | None = None) -> None:
    """Copy each finished evolution into the package unless the set shipped now scored
    better on the same final-selection seeds (a longer evolution whose final choice came
    out worse does not replace a better earlier one); ``tableii``: by the constrained rule.
    A shipped set evolved under another capture rule or controller is replaced.  ``only``:
    these sets alone (comma-separated names)."""
    score = chosen_key if tableii else chosen_fitness
    for name, *_ in names(only, tableii):
        src = source / name
        new = score(src)
        if not (src / "params.json").exists() or new is None:
            continue
        dst = PARAMSETS / name
        old, why = score(dst), outdated(dst, src)
        if why is not None:
            print(f"replacing {name}: {why}")
        elif old is not None and old > new:
            print(f"kept {name}: shipped {old} beats new {new}")
            continue
        dst.mkdir(parents=True, exist_ok=True)
        for f in SHIPPED_FILES:
            shutil.move(src / f, dst / f)       # one copy: the package's
        record_history(dst, src)
        print(f"shipped {name}: {new}" + (f" (was {old})" if old is not None else ""))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--step", type=int, default=5)
    ap.add_argument("--max-generations", type=int, default=60)
    ap.add_argument("--until", default=None,
                    help="stop starting work at the next HH:MM UTC (00:15 said at 21:55: tomorrow)")
    ap.add_argument("--popsize", type=int, default=12)
    ap.add_argument("--seeds-per-eval", type=int, default=1)
    ap.add_argument("--dir", type=Path, default=EVOLUTIONS, help="where the evolutions live")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--only", default=None)
    ap.add_argument("--final-history", type=int, default=None, metavar="K",
                    help="the final choice flies also the K best candidates of the history "
                         "(evolve --final-history)")
    ap.add_argument("--final-seeds", type=int, default=None, metavar="S",
                    help="fresh seeds the final choice is flown on (evolve --final-seeds)")
    ap.add_argument("--converge-limit", type=int, default=None,
                    help="go on past --max-generations with the sets not yet converged, up to "
                         "this many generations")
    ap.add_argument("--ship", action="store_true")
    ap.add_argument("--reselect", action="store_true", help="make every final choice again")
    ap.add_argument("--tableii", action="store_true",
                    help="the <algo>-2d-<scenario>-tableii sets: constrained evolutions")
    args = ap.parse_args()
    if args.tableii and args.seeds_per_eval < 3:
        ap.error("--tableii judges feasibility on >= 3 seeds per candidate: --seeds-per-eval 3")
    if args.reselect:
        reselect(args)
        return
    if args.ship:
        ship(args.dir, args.tableii, args.only)
        return
    args.until = deadline(args.until)
    if args.until is not None:
        print(f"evolve_shipped: starting no work after {args.until:%Y-%m-%d %H:%M} UTC", flush=True)
    if args.converge_limit is not None and args.converge_limit < args.max_generations:
        ap.error("--converge-limit must be at least --max-generations")
    if args.converge_limit is not None and args.tableii:
        ap.error("--converge-limit judges the median F: the --tableii evolutions have a fixed budget")
    last, target = max(args.max_generations, args.converge_limit or 0), args.step
    while not past(args.until):
        if not evolve_round(args, target) and target >= last:
            break
        target += args.step


if __name__ == "__main__":
    main()

"""When an evolution has converged: its median F per generation has stopped moving.

The rule: the median, over the last CONVERGENCE_WINDOW generations, of each generation's
median F is within CONVERGENCE_TOLERANCE of the same median over the window before.
"""
from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

CONVERGENCE_WINDOW = 10                 # generations per window
CONVERGENCE_TOLERANCE = 0.03            # relative change of the windows' median F allowed
CSV_FILE = "generations.csv"            # as written by traffic_algos.experiments.evolve


def convergence(median_f: list[float]) -> float | None:
    """The relative change of the median F per generation, its median over the last
    CONVERGENCE_WINDOW generations against the one over the window before (None: too few)."""
    w = CONVERGENCE_WINDOW
    if len(median_f) < 2 * w:
        return None
    last, before = float(np.median(median_f[-w:])), float(np.median(median_f[-2 * w:-w]))
    if before <= 0.0:
        return None if last <= 0.0 else math.inf
    return (last - before) / before


def converged(median_f: list[float]) -> bool:
    """Whether an evolution has converged: its windows' median F within the tolerance."""
    change = convergence(median_f)
    return change is not None and abs(change) <= CONVERGENCE_TOLERANCE


def median_history(out: Path) -> list[float]:
    """The median F of every generation in ``out``'s generations.csv (empty if none)."""
    path = out / CSV_FILE
    if not path.is_file():
        return []
    with open(path, newline="") as fh:
        return [float(row["median_fitness"]) for row in csv.DictReader(fh)]

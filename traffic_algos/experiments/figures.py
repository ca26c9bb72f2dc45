"""Figures of the experiments: an evolution's fitness, a density scan (the paper's Fig. 5)."""
from __future__ import annotations

from pathlib import Path
from typing import Sequence


def _pyplot():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_fitness(path: Path, rows: Sequence[dict], title: str) -> None:
    """Best, median and best-so-far fitness per generation, with CMA-ES's step size."""
    if not rows:
        return
    plt = _pyplot()
    g = [r["generation"] for r in rows]
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.plot(g, [r["best_fitness"] for r in rows], ".", ms=4, label="generation best")
    ax.plot(g, [r["median_fitness"] for r in rows], "-", lw=1, label="generation median")
    ax.plot(g, [r["best_so_far"] for r in rows], "-", lw=2, label="best so far")
    ax.set_xlabel("generation")
    ax.set_ylabel("fitness F")
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    ax2 = ax.twinx()
    ax2.plot(g, [r["sigma"] for r in rows], ":", color="grey", label="σ (step size)")
    ax2.set_ylabel("σ (normalised)", color="grey")
    h1, l1 = ax.get_legend_handles_labels()
    h2, l2 = ax2.get_legend_handles_labels()
    ax.legend(h1 + h2, l1 + l2, fontsize=8, loc="lower right")
    fig.tight_layout()
    _save(fig, path)


def plot_scan(path: Path, rows: Sequence[dict], title: str) -> None:
    """v_eff, collision risk ψ and flux Φ against MFP, one line per parameter set."""
    plt = _pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(14, 4))
    sets = list(dict.fromkeys(r["set"] for r in rows))
    for name in sets:
        mine = sorted((r for r in rows if r["set"] == name), key=lambda r: r["mfp_m"])
        x = [r["mfp_m"] for r in mine]
        for ax, key, err in zip(axes, ("v_eff", "collision_risk", "flux"),
                                ("v_eff_sem", "collision_risk_sem", "flux_sem")):
            ax.errorbar(x, [r[key] for r in mine], yerr=[r[err] for r in mine], marker="o",
                        ms=3, capsize=2, label=name)
    for ax, label in zip(axes, ("v_eff (m/s)", "collision risk ψ", "flux Φ (1/s)")):
        ax.set_xlabel("mean free path (m)")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[1].set_yscale("symlog", linthresh=1e-7)
    axes[0].legend(fontsize=8)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    _save(fig, path)


def _save(fig, path: Path) -> None:
    import os

    tmp = Path(path).with_suffix(".tmp.png")
    fig.savefig(tmp, dpi=110)
    os.replace(tmp, path)
    import matplotlib.pyplot as plt

    plt.close(fig)

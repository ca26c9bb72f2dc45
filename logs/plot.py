"""Plots of a run log: trajectories with targets, ψ / v_eff / min separation over time, GIF."""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from logs.metrics import R_COLL_M, TRANSIENT_S, effective_velocity, separation_series
from logs.reader import RunLog, interrupted_text


def time_series(log: RunLog) -> dict[str, np.ndarray]:
    """Per sample: ψ (close-pair fraction), mean v_eff (eq. 14), minimum separation."""
    psi, dmin = separation_series(log.pos_ned_m, float(log.config.get("r_coll_m", R_COLL_M)))
    veff = effective_velocity(log.pos_ned_m, log.vel_ned_m_s, log.tgt_last_ned_m,
                              log.tgt_next_ned_m).mean(axis=1)
    return {"t": log.times_s, "psi": psi, "v_eff": veff, "min_sep": dmin}


def _axes_pairs(dim: int) -> list[tuple[int, int, str, str]]:
    if dim == 3:
        return [(1, 0, "east (m)", "north (m)"), (1, 2, "east (m)", "down (m)"),
                (0, 2, "north (m)", "down (m)")]
    return [(1, 0, "east (m)", "north (m)")]


def infer_dim(pos_ned_m: np.ndarray) -> int:
    """3 if the fleet spreads over more than 5 m of altitude for most of the run, else 2
    (take-off and landing do not make a 2D run 3D)."""
    spread = np.ptp(pos_ned_m[..., 2], axis=1)
    return 3 if np.median(spread) > 5.0 else 2


def plot_title(cfg: dict, dim: int, n: int, source: str) -> str:
    """What the log says about the run; unknown parts are left out rather than shown as ?."""
    head = " ".join(str(cfg[k]).upper() for k in ("algo", "scenario") if cfg.get(k))
    parts = [f"{head} {dim}D".strip() if head else f"{source} log, {dim}D".strip(), f"N={n}"]
    if "mfp_m" in cfg:
        parts.append(f"MFP={cfg['mfp_m']:g} m")
    if cfg.get("seed") is not None:
        parts.append(f"seed={cfg['seed']}")
    return ", ".join(parts)


def run_dim(log: RunLog) -> int:
    return int(log.config["dim"]) if "dim" in log.config else infer_dim(log.pos_ned_m)


def run_title(log: RunLog) -> str:
    """The plots' heading: what the log flew, and whether it stopped early."""
    title = plot_title(log.config, run_dim(log), log.n_vehicles,
                       str(log.metadata.get("source", "")))
    if log.interrupted_at_s is not None:
        title += f"\n{interrupted_text(log.interrupted_at_s, log.config)}"
    elif log.truncated:
        title += f"\ntruncated at t = {float(log.times_s[-1]):.1f} s (log cut short)"
    return title


def plot_run(log: RunLog, out_dir: str | os.PathLike, *, animate: bool = False,
             max_frames: int = 100) -> list[Path]:
    """Write trajectories.png, timeseries.png (and run.gif); return the paths."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    cfg = log.config
    dim = run_dim(log)
    title = run_title(log)
    n = log.n_vehicles
    colors = plt.cm.hsv(np.linspace(0, 1, n, endpoint=False))
    paths = []

    fig = trajectory_figure(log, dim, title, colors)
    paths.append(out / "trajectories.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    ts = time_series(log)
    t0 = float(cfg.get("t0_s", 0.0)) + float(cfg.get("transient_s", TRANSIENT_S))
    fig, axs = plt.subplots(3, 1, figsize=(9, 8), sharex=True)
    axs[0].plot(ts["t"], ts["psi"], lw=0.8)
    w = ts["t"] >= t0
    mean_psi = float(ts["psi"][w].mean()) if w.any() else float("nan")
    axs[0].axhline(mean_psi, color="gray", ls="--", lw=0.8, label=f"<ψ> = {mean_psi:.2e}")
    axs[0].legend(fontsize=8)
    axs[0].set_ylabel("collision risk ψ")
    axs[1].plot(ts["t"], ts["v_eff"], lw=0.8)
    if w.any():
        axs[1].axhline(float(np.nanmean(ts["v_eff"][w])), color="C1", ls=":", lw=0.8,
                       label="<v_eff>")
    if "v0_m_s" in cfg:
        axs[1].axhline(float(cfg["v0_m_s"]), color="gray", ls="--", lw=0.8, label="v0")
        axs[1].legend(fontsize=8)
    axs[1].set_ylabel("v_eff (m/s)")
    axs[2].plot(ts["t"], ts["min_sep"], lw=0.8)
    axs[2].axhline(float(cfg.get("r_coll_m", R_COLL_M)), color="r", ls="--", lw=0.8, label="r_coll")
    axs[2].legend(fontsize=8)
    axs[2].set_ylabel("min separation (m)")
    axs[2].set_xlabel("time (s)")
    for ax in axs:
        ax.axvspan(ts["t"][0], t0, color="gray", alpha=0.12)
        ax.grid(alpha=0.3)
    fig.suptitle(f"{title}\n(shaded: transient, excluded from statistics)")
    fig.tight_layout()
    paths.append(out / "timeseries.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    if animate:
        paths.append(_animate(log, out / "run.gif", colors, title, max_frames))
    return paths


START_MARKER, END_MARKER = "^", "o"


def trajectory_figure(log: RunLog, dim: int, title: str, colors: np.ndarray):
    """Tracks (one colour per vehicle) from a start triangle to an end dot, with the targets;
    the legend shows exactly these four kinds of mark, in neutral colours."""
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    n = log.n_vehicles
    views = _axes_pairs(dim)
    fig, axes = plt.subplots(1, len(views), figsize=(6.5 * len(views), 6.2), squeeze=False)
    step = max(1, len(log.times_s) // 2000)
    p = log.pos_ned_m
    for ax, (a, b, xl, yl) in zip(axes[0], views):
        for i in range(n):
            ax.plot(p[::step, i, a], p[::step, i, b], lw=0.5, color=colors[i], alpha=0.6)
        tg = log.tgt_next_ned_m.reshape(-1, 3)
        tg = np.unique(tg[np.isfinite(tg).all(axis=1)], axis=0)
        ax.scatter(tg[:, a], tg[:, b], marker="x", s=14, c="k", lw=0.8, gid="targets")
        ax.scatter(p[0, :, a], p[0, :, b], marker=START_MARKER, s=22, facecolors="none",
                   edgecolors=colors, linewidths=0.9, zorder=3, gid="start")
        ax.scatter(p[-1, :, a], p[-1, :, b], marker=END_MARKER, s=10, c=colors,
                   edgecolors="k", linewidths=0.3, zorder=3, gid="end")
        ax.set_xlabel(xl)
        ax.set_ylabel(yl)
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(alpha=0.3)
    t0, t1 = float(log.times_s[0]), float(log.times_s[-1])
    handles = [Line2D([], [], color="gray", lw=1.0, label="track (one colour per vehicle)"),
               Line2D([], [], ls="none", marker=START_MARKER, mfc="none", mec="gray",
                      label=f"start (t = {t0:.0f} s)"),
               Line2D([], [], ls="none", marker=END_MARKER, mfc="gray", mec="k", ms=5,
                      label=f"end (t = {t1:.0f} s)"),
               Line2D([], [], ls="none", marker="x", color="k", ms=4, label="targets")]
    axes[0][0].legend(handles=handles, loc="upper right", fontsize=8, framealpha=0.95)
    fig.suptitle(f"Trajectories — {title}", fontsize=11)
    fig.tight_layout()
    return fig


def _animate(log: RunLog, path: Path, colors: np.ndarray, title: str, max_frames: int) -> Path:
    import matplotlib.pyplot as plt
    from matplotlib.animation import FuncAnimation, PillowWriter

    t_n = len(log.times_s)
    idx = np.unique(np.linspace(0, t_n - 1, min(max_frames, t_n)).astype(int))
    fig, ax = plt.subplots(figsize=(5, 5), dpi=72)
    p = log.pos_ned_m
    ax.set_xlim(np.nanmin(p[..., 1]) - 5, np.nanmax(p[..., 1]) + 5)
    ax.set_ylim(np.nanmin(p[..., 0]) - 5, np.nanmax(p[..., 0]) + 5)
    ax.set_aspect("equal")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    dots = ax.scatter(p[0, :, 1], p[0, :, 0], s=12, c=colors, edgecolors="k", linewidths=0.3)
    tg = ax.scatter(log.tgt_next_ned_m[0, :, 1], log.tgt_next_ned_m[0, :, 0], marker="x",
                    s=14, c=colors, lw=0.8)
    label = ax.set_title(title, fontsize=9)

    def frame(k: int):
        dots.set_offsets(np.c_[p[k, :, 1], p[k, :, 0]])
        tg.set_offsets(np.c_[log.tgt_next_ned_m[k, :, 1], log.tgt_next_ned_m[k, :, 0]])
        label.set_text(f"{title}\nt = {log.times_s[k]:.1f} s")
        return dots, tg, label

    anim = FuncAnimation(fig, frame, frames=idx, blit=False)
    anim.save(path, writer=PillowWriter(fps=10), dpi=72)
    plt.close(fig)
    return path

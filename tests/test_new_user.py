"""What a new user ran into, each fixed: `plot` of a missing log, `sim --params` without
`--algo`, a real-time factor below 1, Ctrl-C on `sim`, argparse errors naming the
subcommand, an evolution with no signal, and the start of each track in trajectories.png."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

from logs.metrics import factor_text
from logs.reader import logged_until_s, read_run
from logs.synth import synth_config, synth_fleet, write_synth_log
from traffic_algos.algorithms.params import default_params

PY = [sys.executable, "-m", "uavtraffic"]


def uav(*args: str, cwd=None, env=None, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run(PY + list(args), capture_output=True, text=True, timeout=timeout,
                          cwd=cwd, env=env)


def one_line(p: subprocess.CompletedProcess) -> str:
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in p.stderr, p.stderr
    return lines[0]


def test_plot_of_a_missing_log_creates_nothing(tmp_path):
    """It used to create missing-plots/ (or the --out directory) before finding no log."""
    p = uav("plot", "missing.mcap", cwd=tmp_path)
    assert p.returncode == 2 and "missing.mcap" in one_line(p)
    p = uav("plot", "missing.mcap", "--out", "deep/plots", cwd=tmp_path)
    assert p.returncode == 2 and "missing.mcap" in one_line(p)
    assert list(tmp_path.iterdir()) == []


def test_sim_params_file_without_algo_flies_the_files_algorithm(tmp_path):
    """It used to refuse: "parameter file is for algorithm 'fifo', not 'cv'"."""
    f = tmp_path / "fifo.json"
    f.write_text(json.dumps(default_params("fifo").to_dict()))
    p = uav("sim", "--params", str(f), "--n", "6", "--duration", "31", "--json")
    assert p.returncode == 0, p.stderr
    assert json.loads(p.stdout)["algo"] == "fifo"
    p = uav("sim", "--params", str(f), "--n", "6", "--duration", "31")
    assert p.returncode == 0 and p.stdout.startswith("uavtraffic sim: FIFO RANDOM 2D"), p.stdout
    p = uav("sim", "--algo", "cv", "--params", str(f), "--n", "6")     # a stated clash still is one
    assert p.returncode == 2 and "'fifo', not 'cv'" in one_line(p)


def test_real_time_factor_below_one_is_printed_as_such():
    assert factor_text(0.43) == "0.43×" and factor_text(0.0042) == "0.0042×"
    assert factor_text(3.21) == "3.2×" and factor_text(1234.4) == "1234×"
    assert factor_text(float("inf")) == "∞×"


def _default_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_DFL)    # as at a terminal, also under `cmd &`


def test_sim_ctrl_c_says_the_log_is_kept_and_where(tmp_path):
    log = tmp_path / "runs" / "big.mcap"
    proc = subprocess.Popen(PY + ["sim", "--n", "400", "--duration", "3000", "--log", str(log)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=_default_sigint)
    try:
        deadline = time.monotonic() + 120
        while (logged_until_s(log) or 0.0) < 5.0:
            assert time.monotonic() < deadline and proc.poll() is None, proc.stderr.read()
            time.sleep(0.1)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130
    lines = [ln for ln in err.splitlines() if ln.strip() and "\r" not in ln]
    assert len(lines) == 1 and "Traceback" not in err, err
    assert "interrupted at t = " in lines[0] and f"log kept: {log}" in lines[0]
    run = read_run(log)
    assert not run.truncated and run.interrupted_at_s is not None
    assert run.summary == {"interrupted": True}


@pytest.mark.parametrize("argv, prog", [
    (["sim", "--n", "many"], "uavtraffic sim"),
    (["log", "info"], "uavtraffic log info"),
    (["replay", "x.mcap", "--speed", "0"], "uavtraffic replay"),
    (["nosuchcommand"], "uavtraffic"),
])
def test_argparse_errors_name_the_subcommand(argv, prog):
    p = uav(*argv, timeout=60)
    assert p.returncode == 2
    assert one_line(p).startswith(f"{prog}: error: "), p.stderr


AWAY = """
from dataclasses import dataclass
import math
from traffic_algos.algorithms.paramset import ParamSet, param
from traffic_algos.algorithms.registry import Algorithm


@dataclass(frozen=True)
class P(ParamSet):
    v0_m_s: float = param(4.0, 0.1, 20.0, "m/s", evolve=False)
    gain: float = param(1.0, 0.5, 2.0, "1")


def ctl(prm, pos, vel, target, nb_pos, nb_vel, n_nb, out):   # flies away from its target
    d = math.sqrt(sum((target[c] - pos[c]) ** 2 for c in range(3)))
    for c in range(3):
        out[c] = -prm[0] * (target[c] - pos[c]) / d if d > 0 else 0.0


ALGORITHM = Algorithm("away", P, ctl)
"""


def test_evolve_warns_when_a_generation_has_no_signal(tmp_path):
    """Every candidate flies away from its targets (v_eff < 0): F = 0 throughout; the
    evolution used to go on silently, printing best F 0.0000."""
    (tmp_path / "plug_away.py").write_text(textwrap.dedent(AWAY))
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(tmp_path), os.environ.get("PYTHONPATH", "")])}
    p = uav("evolve", "--algo", "plug_away:ALGORITHM", "--scenario", "random", "--n", "4",
            "--mfp", "20", "--duration", "32", "--popsize", "2", "--generations", "2",
            "--final-seeds", "1", "--workers", "1", "--seed", "1", "--out", str(tmp_path / "ev"),
            env=env)
    assert p.returncode == 0, p.stderr
    warnings = [ln for ln in p.stderr.splitlines() if "warning" in ln]
    assert [("generation 1" in w, "generation 2" in w) for w in warnings] == [(True, False),
                                                                              (False, True)]
    assert all("scored F = 0" in w and "no signal" in w for w in warnings), warnings


def test_trajectories_mark_each_start_and_the_legend_matches(tmp_path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from logs.plot import END_MARKER, START_MARKER, run_title, trajectory_figure

    path = str(tmp_path / "s.mcap")
    write_synth_log(path, synth_fleet(synth_config(5, 40.0, seed=2)))
    log = read_run(path)
    colors = plt.cm.hsv(np.linspace(0, 1, 5, endpoint=False))
    fig = trajectory_figure(log, 2, run_title(log), colors)
    ax = fig.axes[0]
    marks = {c.get_gid(): c for c in ax.collections}
    np.testing.assert_allclose(marks["start"].get_offsets(), log.pos_ned_m[0][:, [1, 0]])
    np.testing.assert_allclose(marks["end"].get_offsets(), log.pos_ned_m[-1][:, [1, 0]])
    legend = ax.get_legend()
    labels = [t.get_text() for t in legend.get_texts()]
    assert labels[0].startswith("track") and labels[1].startswith("start (t = 0 s)")
    assert labels[2].startswith("end (t = 40 s)") and labels[3] == "targets"
    handles = legend.legend_handles
    assert [h.get_marker() for h in handles[1:]] == [START_MARKER, END_MARKER, "x"]
    plt.close(fig)
    out = tmp_path / "plots"
    p = uav("plot", path, "--out", str(out), timeout=120)
    assert p.returncode == 0 and (out / "trajectories.png").stat().st_size > 10_000


def test_metrics_of_a_log_interrupted_in_the_transient_say_so(tmp_path):
    """Closed logs that stop before their configured end: `metrics` names the interruption
    (also when nothing is left after the transient); a whole run stays complete."""
    cfg = synth_config(3, 20.0, seed=4)
    run = synth_fleet(cfg)
    run.config = {**cfg, "duration_s": 100.0}     # configured for 100 s, stopped at 20 s
    path = str(tmp_path / "short.mcap")
    write_synth_log(path, run)
    p = uav("metrics", path, timeout=60)
    assert p.returncode == 2
    assert "interrupted at t = 20.0 s of 100.0 s" in one_line(p)
    p = uav("log", "info", path, "--json", timeout=60)
    info = json.loads(p.stdout)
    assert info["complete"] is False and info["interrupted_at_s"] == pytest.approx(20.0, abs=0.2)
    whole = str(tmp_path / "whole.mcap")
    write_synth_log(whole, synth_fleet(synth_config(3, 40.0, seed=4)))
    info = json.loads(uav("log", "info", whole, "--json", timeout=60).stdout)
    assert info["complete"] is True and info["interrupted_at_s"] is None

"""`uavtraffic plot` writes PNGs (2D and 3D projections) and a GIF."""
from __future__ import annotations

from PIL import Image

from logs.plot import plot_run, time_series
from logs.reader import read_run
from logs.synth import synth_config, synth_fleet, write_synth_log
from uavtraffic.cli import main


def test_plot_cli_png_and_gif(tmp_path, capsys):
    path = str(tmp_path / "p.mcap")
    write_synth_log(path, synth_fleet(synth_config(8, 40.0, seed=1)))
    out = tmp_path / "plots"
    assert main(["plot", path, "--out", str(out), "--animate"]) == 0
    printed = capsys.readouterr().out.split()
    assert [p.rsplit("/", 1)[-1] for p in printed] == ["trajectories.png", "timeseries.png",
                                                      "run.gif"]
    for name in ("trajectories.png", "timeseries.png"):
        with Image.open(out / name) as im:
            assert im.format == "PNG" and im.size[0] > 500
    with Image.open(out / "run.gif") as im:
        assert im.format == "GIF" and im.n_frames > 20


def test_plot_3d_projections_and_series(tmp_path):
    path = str(tmp_path / "p3.mcap")
    write_synth_log(path, synth_fleet(synth_config(6, 35.0, seed=2, dim=3)))
    log = read_run(path)
    ts = time_series(log)
    assert ts["psi"].shape == ts["v_eff"].shape == log.times_s.shape
    paths = plot_run(log, tmp_path / "p3")
    with Image.open(paths[0]) as im:
        assert im.size[0] > 1.8 * im.size[1]       # three projections side by side

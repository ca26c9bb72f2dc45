"""Write docs/foxglove-layout.json with the official foxglove-sdk layout types.

    python docs/make_foxglove_layout.py        # regenerates the shipped layout

3D panel in frame ``world`` (vehicles and targets), Map panel (every /map/v* LocationFix),
plots of ψ, v_eff and the minimum separation from /uavtraffic/metrics, and the Log panel.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import foxglove.layouts as fl

HERE = Path(__file__).resolve().parent
LAYOUT = HERE / "foxglove-layout.json"
METRICS = "/uavtraffic/metrics"
PLOTS = (("psi", "collision risk ψ (close-pair fraction)", "#e5484d"),
         ("v_eff_m_s", "mean effective velocity v_eff (m/s)", "#3e63dd"),
         ("min_separation_m", "minimum separation (m)", "#30a46c"))


def _plot(field: str, label: str, color: str) -> fl.PlotPanel:
    series = fl.PlotSeries(value=f"{METRICS}.{field}", label=label, color=color,
                           timestamp_method="receiveTime", enabled=True)
    return fl.PlotPanel(title=label, config=fl.PlotConfig(paths=[series], show_legend=True,
                                                          y_axis_label=label))


def build() -> fl.Layout:
    three_d = fl.ThreeDeePanel(title="fleet (world frame: x east, y north, z up)", config=fl.ThreeDeeConfig(
        follow_tf="world", fixed_frame="world", follow_mode="follow-none",
        topics={"/scene/vehicles": fl.BaseRendererSceneUpdateTopicSettings(visible=True),
                "/scene/targets": fl.BaseRendererSceneUpdateTopicSettings(visible=True)},
        camera_state=fl.ThreeDeeCameraState(distance=400.0, perspective=True, phi=35.0,
                                            target=(0.0, 0.0, 20.0), theta_offset=0.0,
                                            target_offset=(0.0, 0.0, 0.0),
                                            target_orientation=(0.0, 0.0, 0.0, 1.0),
                                            fovy=45.0, near=0.5, far=20000.0)))
    map_panel = fl.MapPanel(title="map (one LocationFix topic per vehicle)",
                            config=fl.MapConfig(layer="map", zoom_level=16))
    log_panel = fl.LogPanel(title="events", config=fl.LogConfig(topic_to_render="/log"))
    plots = fl.SplitContainer(direction="column",
                              items=[fl.SplitItem(content=_plot(*p)) for p in PLOTS])
    middle = fl.SplitContainer(direction="column", items=[
        fl.SplitItem(proportion=3, content=map_panel), fl.SplitItem(proportion=2, content=log_panel)])
    return fl.Layout(content=fl.SplitContainer(direction="row", items=[
        fl.SplitItem(proportion=5, content=three_d), fl.SplitItem(proportion=3, content=middle),
        fl.SplitItem(proportion=3, content=plots)]))


def layout_json() -> str:
    return json.dumps(json.loads(build().to_json()), indent=2, ensure_ascii=False) + "\n"


if __name__ == "__main__":
    LAYOUT.write_text(layout_json())
    sys.stdout.write(f"wrote {LAYOUT}\n")

"""The Foxglove layout of ``sonarslam live`` (docs/foxglove/live-layout.json), built with the SDK's layout
API so that it names the viewer's topics (``foxglove_viewer.TOPICS``) and nothing else.

    python -m sonarslam.pipeline.live.layout docs/foxglove/live-layout.json     # write it again

A 3D panel seen from above in the ``map`` frame (the map grid, the corrected trajectory, the current pose,
the sonar echoes, the loop closures, the TF tree), the status message, and the lag behind the input.
"""
from __future__ import annotations

import sys
from pathlib import Path

from .foxglove_viewer import TOPICS


def live_layout():
    """The layout as a ``foxglove.layouts.Layout``."""
    import foxglove.layouts as fl
    topics = {
        TOPICS["grid"]: fl.BaseRendererGridTopicSettings(
            visible=True, color_mode="gradient", color_field="occupancy_probability",
            gradient=("#ffffff", "#000000"), min_value=0.0, max_value=1.0, frame_locked=True),
        TOPICS["poses"]: fl.BaseRendererPosesTopicSettings(visible=True, type="line", line_width=0.04,
                                                            gradient=("#1f77b4", "#1f77b4")),
        TOPICS["pose"]: fl.BaseRendererPoseTopicSettings(visible=True, type="arrow", color="#d62728"),
        TOPICS["points"]: fl.BaseRendererPointCloudTopicSettings(visible=True, point_size=4.0),
        TOPICS["scene"]: fl.BaseRendererSceneUpdateTopicSettings(visible=True),
    }
    three_d = fl.ThreeDeePanel(title="live map", config=fl.ThreeDeeConfig(
        follow_tf="map", fixed_frame="map", follow_mode="follow-none", topics=topics,
        camera_state=fl.ThreeDeeCameraState(perspective=False, distance=40.0, phi=0.0, target=(0.0, 0.0, 0.0))))
    status = fl.RawMessagesPanel(title="status", config=fl.RawMessagesConfig(topic_path=TOPICS["status"],
                                                                              default_expanded=True))
    lag = fl.PlotPanel(title="lag behind the input [s]", config=fl.PlotConfig(
        paths=[fl.PlotSeries(value=f"{TOPICS['status']}.lag_s", timestamp_method="receiveTime")]))
    side = fl.SplitContainer(direction="column", items=[fl.SplitItem(proportion=2, content=status),
                                                         fl.SplitItem(proportion=1, content=lag)])
    return fl.Layout(content=fl.SplitContainer(direction="row", items=[
        fl.SplitItem(proportion=3, content=three_d), fl.SplitItem(proportion=1, content=side)]))


def layout_json() -> str:
    """The layout file's text (the SDK's JSON, indented)."""
    import json
    return json.dumps(json.loads(live_layout().to_json()), indent=2) + "\n"


if __name__ == "__main__":  # pragma: no cover - regenerates the docs file
    Path(sys.argv[1]).write_text(layout_json())

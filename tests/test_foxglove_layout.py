"""The shipped layout (docs/foxglove-layout.json) names only channels and fields that
``qfsitl foxglove`` and ``qfsitl record`` provide for the default vehicle."""

from __future__ import annotations

import json
import re
from pathlib import Path

from qfsitl.telemetry import topics
from qfsitl.telemetry.foxglove_scene import KINDS, topic_of

LAYOUT = Path(__file__).resolve().parents[1] / "docs" / "foxglove-layout.json"
DEFAULT_VEHICLE = "quad0"  # qfsitl.runtime.telemetry.vehicle_name of instance 0
PATH_RE = re.compile(r'^"([^"]+)"\.(\w+)\[(\d+)\]$')


def test_every_plot_path_is_an_advertised_topic_field():
    layout = json.loads(LAYOUT.read_text())
    panels = layout["configById"]
    plots = {k: v for k, v in panels.items() if k.startswith("Plot!")}
    assert set(plots) == {"Plot!x", "Plot!y", "Plot!z", "Plot!attitude", "Plot!rotors"}
    for name, cfg in plots.items():
        for p in cfg["paths"]:
            m = PATH_RE.match(p["value"])
            assert m, (name, p["value"])
            vehicle, topic = topics.parse_key(m.group(1))
            assert vehicle == DEFAULT_VEHICLE
            field = {f.name: f for f in topics.TOPICS[topic].fields}[m.group(2)]
            assert int(m.group(3)) < field.length, p["value"]
    xyz = [p["value"] for axis in "xyz" for p in plots[f"Plot!{axis}"]["paths"]]
    assert {topics.parse_key(PATH_RE.match(v).group(1))[1] for v in xyz} == {
        "state", "ideal", "reference"}  # actual vs ideal vs reference on each axis


def test_the_3d_panel_and_log_panel_use_the_scene_channels():
    panels = json.loads(LAYOUT.read_text())["configById"]
    three_d = panels["3D!scene"]
    assert three_d["followTf"] == DEFAULT_VEHICLE
    scene_topics = {topic_of(DEFAULT_VEHICLE, k) for k in KINDS}
    assert set(three_d["topics"]) <= scene_topics
    assert panels["RosOut!events"]["topicToRender"] == topic_of(DEFAULT_VEHICLE, "log")
    # every panel in the configuration is placed in the mosaic, and only those
    placed = set(re.findall(r'"([A-Za-z0-9]+![A-Za-z0-9]+)"',
                            json.dumps(json.loads(LAYOUT.read_text())["layout"])))
    assert placed == set(panels)

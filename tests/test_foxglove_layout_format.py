"""The shipped layout (docs/foxglove-layout.json) in the layout format of Lichtblick, the
open-source fork of Foxglove: every panel type is one of its panels and every configuration
key one its panel reads, with values it knows. No Foxglove or Lichtblick app could be run where
this was built, so the format is checked against the source.

:data:`FORMAT` holds the keys as read in lichtblick-suite/lichtblick at commit
:data:`LICHTBLICK_COMMIT` (``packages/suite-base/src/``):

- layout: ``LayoutData`` in ``context/CurrentLayoutContext/actions.ts``, ``PlaybackConfig`` in
  ``types/panels.ts``, the mosaic nodes of react-mosaic (``direction``, ``first``, ``second``,
  ``splitPercentage``), panel ids ``TYPE!ID`` (``util/layout.ts``, ``getPanelIdForType``);
- panel types: the ``type`` of each built-in panel in ``panels/index.ts``;
- ``3D``: ``RendererConfig`` and ``FollowMode`` in ``panels/ThreeDeeRender/IRenderer.ts``,
  ``CameraState`` in ``panels/ThreeDeeRender/camera.ts``, ``BaseSettings`` and
  ``CustomLayerSettings`` in ``panels/ThreeDeeRender/settings.ts``, ``LayerSettingsGrid`` in
  ``panels/ThreeDeeRender/renderables/Grids.ts``;
- ``Plot``: ``PlotConfig`` and ``PlotPath`` in ``panels/Plot/utils/config.ts``,
  ``TimestampMethod`` in ``util/time.ts``, the panel title key ``PANEL_TITLE_CONFIG_KEY`` in
  ``util/layout.ts`` (``lichtblickPanelTitle``);
- ``RosOut``: ``Config`` in ``panels/Log/types.ts``.

Foxglove's app reads the panel title under its own key, ``foxglovePanelTitle``
(``PANEL_TITLE_CONFIG_KEY`` of ``@foxglove/studio-base``'s ``util/layout``, its last open
source); the layout carries both, each app ignoring the other's. With a Lichtblick checkout at
``$QFSITL_LICHTBLICK``, :func:`test_the_format_table_is_lichtblicks` checks the table against
those files.
"""

from __future__ import annotations

import json
import os
import re
from pathlib import Path
from typing import Any

import pytest

LAYOUT = Path(__file__).resolve().parents[1] / "docs" / "foxglove-layout.json"
LICHTBLICK_COMMIT = "66adecb99"
FOXGLOVE_TITLE_KEY = "foxglovePanelTitle"
LEAF = None  # a key whose value is not looked into
#: a dict of keys: an object with those keys; ("map", spec): any keys, each value a spec;
#: ("list", spec): a list of specs; a set: one of these values
Spec = Any

_CAMERA: Spec = dict.fromkeys(("distance", "perspective", "phi", "target", "targetOffset",
                               "targetOrientation", "thetaOffset", "fovy", "near", "far"))
_BASE_SETTINGS = ("visible", "frameLocked")
_GRID_LAYER: Spec = {**dict.fromkeys((*_BASE_SETTINGS, "instanceId", "label", "order",
                                      "frameId", "size", "divisions", "lineWidth", "color",
                                      "position", "rotation")),
                     "layerId": {"foxglove.Grid"}}  # the layout's layers: grids only
_SCENE: Spec = {
    **dict.fromkeys(("enableStats", "backgroundColor", "labelScaleFactor",
                     "ignoreColladaUpAxis", "meshUpAxis", "mainLightMode",
                     "directionalLightIntensity", "hemisphereLightIntensity", "syncCamera",
                     "topicsVisible")),
    "transforms": dict.fromkeys(("editable", "showLabel", "labelSize", "axisScale",
                                 "lineWidth", "lineColor", "enablePreloading",
                                 "maxPreloadMessages")),
}
_PLOT_PATH: Spec = {**dict.fromkeys(("value", "enabled", "color", "label", "showLine",
                                     "lineSize")),
                    "timestampMethod": {"receiveTime", "headerStamp"}}
_TITLE = ("lichtblickPanelTitle",)

#: panel type -> the keys of its configuration (see the module docstring for the files)
FORMAT: dict[str, Spec] = {
    "3D": {
        "cameraState": _CAMERA, "followTf": LEAF,
        "followMode": {"follow-pose", "follow-position", "follow-none"},
        "scene": _SCENE, "publish": LEAF, "transforms": LEAF, "imageMode": LEAF,
        "topics": ("map", dict.fromkeys(_BASE_SETTINGS)), "layers": ("map", _GRID_LAYER),
        **dict.fromkeys(_TITLE),
    },
    "Plot": {
        "paths": ("list", _PLOT_PATH),
        **dict.fromkeys(("minXValue", "maxXValue", "minYValue", "maxYValue", "showLegend",
                         "legendDisplay", "showPlotValuesInLegend", "showXAxisLabels",
                         "showYAxisLabels", "isSynced", "xAxisPath", "xAxisLabel",
                         "yAxisLabel", "followingViewWidth", "sidebarDimension", *_TITLE)),
        "xAxisVal": {"timestamp", "index", "custom", "currentCustom"},
    },
    "RosOut": dict.fromkeys(("searchTerms", "minLogLevel", "topicToRender", "nameFilter",
                             *_TITLE)),
}
#: the other built-in panel types of panels/index.ts (not used by the layout)
OTHER_PANEL_TYPES = (
    "DiagnosticStatusPanel", "DiagnosticSummary", "Image", "Indicator", "Gauge", "Teleop",
    "map", "Parameters", "PieChart", "Publish", "CallService", "RawMessages",
    "RawMessagesVirtual", "StateTransitions", "Table", "TopicGraph", "SourceInfo",
    "GlobalVariableSliderPanel", "NodePlayground", "PlaybackPerformance")
LAYOUT_KEYS = ("configById", "layout", "globalVariables", "playbackConfig", "userNodes",
               "version")
MOSAIC_KEYS = ("direction", "first", "second", "splitPercentage")


def unknown(value: Any, spec: Spec, where: str) -> list[str]:
    """The keys (and enum values) of ``value`` that ``spec`` does not know, as paths."""
    if spec is LEAF:
        return []
    if isinstance(spec, set):
        return [] if value in spec else [f"{where} = {value!r}"]
    if isinstance(spec, tuple):
        kind, inner = spec
        items = value.items() if kind == "map" else enumerate(value)
        return [u for k, v in items for u in unknown(v, inner, f"{where}[{k!r}]")]
    out = []
    for key, v in value.items():
        if key not in spec:
            out.append(f"{where}.{key}")
        else:
            out += unknown(v, spec[key], f"{where}.{key}")
    return out


def mosaic_unknown(node: Any, panels: set[str]) -> list[str]:
    """Mosaic nodes with keys react-mosaic lacks, or leaves that are no configured panel."""
    if isinstance(node, str):
        return [] if node in panels else [f"layout leaf {node!r}"]
    bad = [f"layout.{k}" for k in node if k not in MOSAIC_KEYS]
    return bad + mosaic_unknown(node["first"], panels) + mosaic_unknown(node["second"], panels)


def test_every_panel_type_and_config_key_is_lichtblicks():
    layout = json.loads(LAYOUT.read_text())
    assert set(layout) <= set(LAYOUT_KEYS), set(layout) - set(LAYOUT_KEYS)
    assert set(layout["playbackConfig"]) <= {"speed"}
    bad = []
    for panel_id, config in layout["configById"].items():
        panel_type, _, _ = panel_id.partition("!")
        assert panel_type in FORMAT, (panel_id, "not a panel type the layout is checked for")
        config = dict(config)
        titles = {config.pop(k, None) for k in (FOXGLOVE_TITLE_KEY, *_TITLE)}
        assert len(titles) == 1, (panel_id, "the two apps' titles differ", titles)
        bad += unknown(config, FORMAT[panel_type], panel_id)
    bad += mosaic_unknown(layout["layout"], set(layout["configById"]))
    assert not bad, bad


def test_the_checker_refuses_what_lichtblick_would_ignore():
    """A key Lichtblick's panel does not read (the layout once titled its plots with
    ``title``), a value it does not know and an unknown mosaic key are all reported."""
    assert unknown({"title": "x", "paths": []}, FORMAT["Plot"], "Plot!x") == ["Plot!x.title"]
    assert unknown({"followMode": "follow"}, FORMAT["3D"], "3D!a") == ["3D!a.followMode = "
                                                                      "'follow'"]
    assert unknown({"paths": [{"value": "a", "timestampMethod": "now"}]}, FORMAT["Plot"],
                   "P") == ["P.paths[0].timestampMethod = 'now'"]
    assert mosaic_unknown({"direction": "row", "first": "a", "second": "b", "size": 1},
                          {"a", "b"}) == ["layout.size"]


def _declared(text: str) -> set[str]:
    """Field names declared in TypeScript types (``name:`` / ``name?:`` at a line's start)."""
    return set(re.findall(r"^\s*(\w+)\??:", text, re.MULTILINE))


def _keys(spec: Spec) -> set[str]:
    if isinstance(spec, dict):
        return set(spec) | {k for v in spec.values() for k in _keys(v)}
    if isinstance(spec, tuple):
        return _keys(spec[1])
    return set()


def test_the_format_table_is_lichtblicks():
    where = os.environ.get("QFSITL_LICHTBLICK")
    if not where:
        pytest.skip("no Lichtblick checkout: set QFSITL_LICHTBLICK to a checkout of "
                    "github.com/lichtblick-suite/lichtblick to check the table against it")
    src = Path(where) / "packages" / "suite-base" / "src"
    if not (src / "panels" / "index.ts").is_file():
        pytest.skip(f"QFSITL_LICHTBLICK={where} holds no packages/suite-base/src/panels")
    types = set(re.findall(r'type: "([^"]+)"', (src / "panels" / "index.ts").read_text()))
    assert set(FORMAT) | set(OTHER_PANEL_TYPES) == types
    files = ("panels/ThreeDeeRender/IRenderer.ts", "panels/ThreeDeeRender/camera.ts",
             "panels/ThreeDeeRender/settings.ts", "panels/ThreeDeeRender/renderables/Grids.ts",
             "panels/Plot/utils/config.ts", "panels/Log/types.ts",
             "context/CurrentLayoutContext/actions.ts")
    declared = set().union(*(_declared((src / f).read_text()) for f in files))
    title_key = re.search(r'PANEL_TITLE_CONFIG_KEY = "(\w+)"',
                          (src / "util" / "layout.ts").read_text()).group(1)
    known = declared | {title_key}
    table = set().union(*(_keys(s) for s in FORMAT.values())) | set(LAYOUT_KEYS)
    assert table - known == set()
    for file, name, values in (
            ("util/time.ts", "TimestampMethod", _PLOT_PATH["timestampMethod"]),
            ("panels/ThreeDeeRender/IRenderer.ts", "FollowMode", FORMAT["3D"]["followMode"]),
            ("panels/Plot/utils/config.ts", "PlotXAxisVal", FORMAT["Plot"]["xAxisVal"])):
        assert _union((src / file).read_text(), name) == values, name


def _union(text: str, name: str) -> set[str]:
    """The string literals of the TypeScript union type ``name`` (comments left out)."""
    body = re.search(rf"type {name} =([^;]+);", re.sub(r"//[^\n]*", "", text)).group(1)
    return set(re.findall(r'"([^"]+)"', body))

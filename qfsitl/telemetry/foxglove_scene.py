"""qfsitl telemetry as Foxglove's well-known schemas: the one conversion used by the live
server (:mod:`qfsitl.telemetry.foxglove_server`) and the recorder.

Per vehicle ``V`` (topics beside the raw ``qfsitl/V/<topic>`` channels):

=========================== ======================== =======================================
``qfsitl/V/foxglove/tf``    ``foxglove.FrameTransform`` ``world`` -> ``V`` from the true state
``qfsitl/V/foxglove/pose``  ``foxglove.PoseInFrame``    the true pose in ``world``
``qfsitl/V/foxglove/scene`` ``foxglove.SceneUpdate``    the vehicle (arms, rotors; in ``V``)
                                                       and the reference, ideal and actual
                                                       paths (lines in ``world``)
``qfsitl/V/foxglove/log``   ``foxglove.Log``            the events
=========================== ======================== =======================================

Frames: Foxglove's ``world`` is the paper's E-frame (NWU, z up) and ``V`` the body (FLU):
Foxglove's right-handed z-up convention (:func:`qfsitl.mavlink.frames.quat_wxyz_to_foxglove_xyzw`).
Times: message timestamps are the samples' publication wall time (``t_wall_s``), as the
recording's log times, so the 3D panel's transforms line up with playback.

Rotor layout (the paper's "+" quadrotor, from U2 = b l (Ω4² - Ω2²), U3 = b l (Ω3² - Ω1²)):
rotor 1 at +x (front), 2 at -y (right), 3 at -x (back), 4 at +y (left), at ``arm_length_m``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

from foxglove.messages import (
    Color,
    CubePrimitive,
    CylinderPrimitive,
    FrameTransform,
    LinePrimitive,
    LinePrimitiveLineType,
    Log,
    LogLevel,
    Point3,
    Pose,
    PoseInFrame,
    Quaternion,
    SceneEntity,
    SceneUpdate,
    Timestamp,
    Vector3,
)

from qfsitl.math.rotations import Quat, Vec3, as_quat, as_vec3
from qfsitl.mavlink.frames import quat_wxyz_to_foxglove_xyzw
from qfsitl.telemetry import topics

WORLD_FRAME = "world"
SCENE_PERIOD_S = 0.5  # simulated time between scene updates (paths grow; the body follows tf)
POSE_PERIOD_S = 0.02  # simulated time between transforms / poses (50 Hz of flight)
PATH_PERIOD_S = 0.05  # simulated time between path points
PATH_POINTS_MAX = 4000  # points kept per path (the oldest go first)
ROTOR_POSITIONS = ((1.0, 0.0), (0.0, -1.0), (-1.0, 0.0), (0.0, 1.0))  # x, y / arm length
PATH_COLORS = {"reference": (0.2, 0.4, 1.0), "ideal": (0.1, 0.8, 0.2), "actual": (1.0, 0.3, 0.1)}
_LEVELS = {"error": LogLevel.Error, "failsafe": LogLevel.Warning, "warning": LogLevel.Warning,
           "refused_input": LogLevel.Warning}

FoxMessage = FrameTransform | PoseInFrame | SceneUpdate | Log


def topic_of(vehicle: str, kind: str) -> str:
    """Foxglove channel name ``qfsitl/<vehicle>/foxglove/<kind>``."""
    return topics.key(vehicle, topics.FOXGLOVE_PREFIX + kind)


KINDS = {"tf": FrameTransform, "pose": PoseInFrame, "scene": SceneUpdate, "log": Log}


def _stamp(payload: Mapping[str, Any]) -> Timestamp:
    t = payload.get("t_wall_s")
    if isinstance(t, int | float) and math.isfinite(t) and 0 <= t < 2**32:
        return Timestamp.from_epoch_secs(float(t))
    return Timestamp.from_epoch_secs(0.0)


def _finite(value: Any, n: int) -> tuple[float, ...] | None:
    """``value`` as n finite floats, or None (wrong type or length, NaN, infinite)."""
    if type(value) is not list or len(value) != n:
        return None
    try:
        total = math.fsum(value)  # TypeError for a non-number
    except (TypeError, OverflowError):
        return None
    return tuple(map(float, value)) if math.isfinite(total) else None


def _vec3(payload: Mapping[str, Any], name: str) -> Vec3 | None:
    v = _finite(payload.get(name), 3)
    return None if v is None else as_vec3(v)


def _quat(payload: Mapping[str, Any]) -> Quat | None:
    q = _finite(payload.get("quat_wxyz"), 4)
    return None if q is None else quat_wxyz_to_foxglove_xyzw(as_quat(q))


def _color(rgb: tuple[float, float, float], a: float = 1.0) -> Color:
    return Color(r=rgb[0], g=rgb[1], b=rgb[2], a=a)


def vehicle_entities(vehicle: str, arm_length_m: float, stamp: Timestamp) -> SceneEntity:
    """The vehicle drawn in its own frame: two crossed arms, a rotor disc at each end."""
    arm = arm_length_m
    thick = max(0.02 * arm / 0.25, 0.005)
    grey = _color((0.35, 0.35, 0.4))
    cubes = [
        CubePrimitive(pose=Pose(position=Vector3(), orientation=Quaternion(w=1.0)),
                      size=Vector3(x=2 * arm, y=thick, z=thick), color=grey),
        CubePrimitive(pose=Pose(position=Vector3(), orientation=Quaternion(w=1.0)),
                      size=Vector3(x=thick, y=2 * arm, z=thick), color=grey),
    ]
    rotor = 0.4 * arm
    cylinders = [
        CylinderPrimitive(
            pose=Pose(position=Vector3(x=px * arm, y=py * arm, z=thick),
                      orientation=Quaternion(w=1.0)),
            size=Vector3(x=2 * rotor, y=2 * rotor, z=thick / 2), bottom_scale=1.0,
            top_scale=1.0,
            color=_color((1.0, 0.2, 0.2) if i == 0 else (0.2, 0.2, 0.2), 0.6))
        for i, (px, py) in enumerate(ROTOR_POSITIONS)
    ]
    return SceneEntity(timestamp=stamp, frame_id=vehicle, id=f"{vehicle}/body",
                       frame_locked=True, cubes=cubes, cylinders=cylinders)


@dataclass
class _Path:
    points: list[tuple[float, float, float]] = field(default_factory=list)
    last_t_s: float = -math.inf
    segments: int = 0  # incremental scenes: segments sent so far

    def add(self, t_s: float, p: tuple[float, float, float]) -> None:
        if t_s - self.last_t_s >= PATH_PERIOD_S or t_s < self.last_t_s:
            self.points.append(p)
            self.last_t_s = t_s
            if len(self.points) > PATH_POINTS_MAX:
                del self.points[: len(self.points) - PATH_POINTS_MAX]


class SceneBuilder:
    """One vehicle's Foxglove messages from its telemetry samples (keeps the paths)."""

    def __init__(self, vehicle: str, arm_length_m: float, scene_wall_period_s: float = 0.0,
                 incremental: bool = False) -> None:
        self.vehicle = vehicle
        self.incremental = incremental
        self.arm_length_m = arm_length_m
        self.scene_wall_period_s = scene_wall_period_s
        self.paths = {name: _Path() for name in PATH_COLORS}
        self._last_pose_t = -math.inf
        self._last_scene_t = -math.inf
        self._last_scene_wall = -math.inf

    def _t(self, payload: Mapping[str, Any]) -> float:
        t = payload.get("t_sim_s")
        return float(t) if isinstance(t, int | float) and math.isfinite(t) else 0.0

    def add(self, topic: str, payload: Mapping[str, Any],
            wanted: Callable[[str], bool] = lambda _channel: True
            ) -> list[tuple[str, FoxMessage]]:
        """The Foxglove messages one sample gives: ``[(channel, message), ...]``, only those
        of channels ``wanted`` (the paths grow all the same)."""
        if topic == "state":
            return self._state(payload, wanted)
        if topic in ("reference", "ideal"):
            p = _vec3(payload, "pos_m")
            if p is not None:
                self.paths[topic].add(self._t(payload), p)
            return []
        if topic == "events" and wanted(topic_of(self.vehicle, "log")):
            kind = str(payload.get("kind", ""))
            log = Log(timestamp=_stamp(payload), level=_LEVELS.get(kind, LogLevel.Info),
                      message=f"[{kind}] {payload.get('text', '')}", name=self.vehicle,
                      file=str(payload.get("source", "")))
            return [(topic_of(self.vehicle, "log"), log)]
        return []

    def _state(self, payload: Mapping[str, Any], wanted: Callable[[str], bool]
               ) -> list[tuple[str, FoxMessage]]:
        t = self._t(payload)
        p = _vec3(payload, "pos_m")
        q = _quat(payload)
        if p is None or q is None:
            return []
        self.paths["actual"].add(t, p)
        out: list[tuple[str, FoxMessage]] = []
        if t - self._last_pose_t >= POSE_PERIOD_S or t < self._last_pose_t:
            self._last_pose_t = t
            stamp = _stamp(payload)
            tf, pose = topic_of(self.vehicle, "tf"), topic_of(self.vehicle, "pose")
            if wanted(tf):
                out.append((tf, FrameTransform(
                    timestamp=stamp, parent_frame_id=WORLD_FRAME, child_frame_id=self.vehicle,
                    translation=Vector3(x=p[0], y=p[1], z=p[2]),
                    rotation=Quaternion(x=q[0], y=q[1], z=q[2], w=q[3]))))
            if wanted(pose):
                out.append((pose, PoseInFrame(
                    timestamp=stamp, frame_id=WORLD_FRAME,
                    pose=Pose(position=Vector3(x=p[0], y=p[1], z=p[2]),
                              orientation=Quaternion(x=q[0], y=q[1], z=q[2], w=q[3])))))
        now = time.monotonic()
        scene = topic_of(self.vehicle, "scene")
        if ((t - self._last_scene_t >= SCENE_PERIOD_S or t < self._last_scene_t)
                and now - self._last_scene_wall >= self.scene_wall_period_s and wanted(scene)):
            self._last_scene_t = t
            self._last_scene_wall = now
            out.append((scene, self.scene(_stamp(payload))))
        return out

    def scene(self, stamp: Timestamp) -> SceneUpdate:
        """The vehicle and its three paths: whole (entity ``V/path/<name>``, replaced by each
        scene), or, ``incremental``, the points since the last scene as a new segment
        (entity ``V/path/<name>/<n>``, kept by Foxglove): linear cost in the flight's length,
        for recordings."""
        entities = [vehicle_entities(self.vehicle, self.arm_length_m, stamp)]
        for name, path in self.paths.items():
            if len(path.points) < 2:
                continue
            entity_id = f"{self.vehicle}/path/{name}"
            if self.incremental:
                entity_id += f"/{path.segments}"
                path.segments += 1
            entities.append(SceneEntity(
                timestamp=stamp, frame_id=WORLD_FRAME, id=entity_id,
                lines=[LinePrimitive(
                    type=LinePrimitiveLineType.LineStrip, thickness=3.0, scale_invariant=True,
                    pose=Pose(position=Vector3(), orientation=Quaternion(w=1.0)),
                    points=[Point3(x=a, y=b, z=c) for a, b, c in path.points],
                    color=_color(PATH_COLORS[name]))]))
            if self.incremental:  # the next segment starts where this one ends
                del path.points[:-1]
        return SceneUpdate(entities=entities)


class Scenes:
    """Scene builders of every vehicle heard, created on first sample.

    :param scene_wall_period_s: wall time between two scenes of a vehicle at least (a live
        viewer of a lockstep flight needs no more than a few a second; 0: by simulated time
        only, as recordings are written).
    :param incremental: paths as segments (recordings) rather than whole (live: a viewer
        that connects late sees the whole path).
    """

    def __init__(self, arm_length_m: float, scene_wall_period_s: float = 0.0,
                 incremental: bool = False) -> None:
        self.arm_length_m = arm_length_m
        self.scene_wall_period_s = scene_wall_period_s
        self.incremental = incremental
        self._builders: dict[str, SceneBuilder] = {}

    def add(self, vehicle: str, topic: str, payload: Mapping[str, Any],
            wanted: Callable[[str], bool] = lambda _channel: True
            ) -> list[tuple[str, FoxMessage]]:
        """The Foxglove messages of one sample of ``vehicle`` (of the channels ``wanted``)."""
        builder = self._builders.get(vehicle)
        if builder is None:
            builder = self._builders[vehicle] = SceneBuilder(
                vehicle, self.arm_length_m, self.scene_wall_period_s, self.incremental)
        return builder.add(topic, payload, wanted)

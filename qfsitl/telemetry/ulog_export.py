"""A recording (MCAP of ``qfsitl record``) as a PX4 ULog file, PX4's topic names and fields.

Topics written (PX4 frames: world NED, body FRD; conversions from :mod:`qfsitl.mavlink.frames`;
timestamps are the simulated time [µs]):

=================================== ===============================================
``vehicle_local_position``          ``state`` (qfsitl has no estimator: the truth)
``vehicle_local_position_groundtruth`` ``state``
``vehicle_attitude`` (+groundtruth) ``state`` quaternion
``vehicle_angular_velocity`` (+gt)  ``state`` body rates; their derivative: finite difference
``sensor_combined``                 ``sensors`` body rates; accelerometer = specific force
                                    from the ``state`` velocity's finite difference
``vehicle_local_position_setpoint`` ``reference`` (position, velocity, acceleration, yaw)
``vehicle_attitude_setpoint``       ``control`` attitude target and thrust
``actuator_motors``                 ``control`` rotor commands / Ω_max
``vehicle_status``                  ``events`` (arm, disarm, mission start/end, failsafe)
logged messages (``L``)             every event, its kind as the level
parameters (``P``)                  the vehicle's physical parameters, PX4-style names, and
                                    ``MAV_TYPE`` (quadrotor: Flight Review names the vehicle)
=================================== ===============================================

A recording cut short is exported as far as it goes (:func:`recording_file.scan`);
:class:`Export` says so.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, BinaryIO

from qfsitl.math.rotations import Quat, Vec3, as_quat, as_vec3, specific_force_body
from qfsitl.mavlink.frames import (
    euler_nwu_flu_to_ned_frd,
    euler_zyx_to_quat,
    quat_nwu_flu_to_ned_frd,
    rates_flu_to_frd,
    vec_flu_to_frd,
    vec_nwu_to_ned,
)
from qfsitl.telemetry import px4_msgs as px4
from qfsitl.telemetry.recorder import samples_by_vehicle
from qfsitl.telemetry.recording_file import Scan, scan
from qfsitl.telemetry.ulog import LEVEL_ERR, LEVEL_INFO, LEVEL_WARNING, ULogWriter

NAN = math.nan
_LEVELS = {"error": LEVEL_ERR, "failsafe": LEVEL_WARNING, "warning": LEVEL_WARNING,
           "refused_input": LEVEL_WARNING}


@dataclass(frozen=True)
class VehicleInfo:
    """What the exporter knows of the vehicle besides its telemetry."""

    parameters: Mapping[str, float]  # PX4-style name -> value, written as ``P`` messages
    gravity_m_s2: float = 9.81
    max_thrust_n: float = math.nan  # U1 at Ω_max: normalises the thrust setpoint
    omega_max_rad_s: float = math.nan  # normalises the rotor commands


@dataclass
class Export:
    """What an export wrote: the vehicle, samples per ULog topic, how the recording ended."""

    vehicle: str
    counts: dict[str, int]
    found: Scan

    def describe(self) -> str:
        """Lines for the user; a recording cut short is named first."""
        lines = []
        if not self.found.complete:
            lines.append(f"warning: the recording is incomplete ({self.found.describe()}); "
                         "exported what it holds")
        lines.append(f"vehicle {self.vehicle}: " + ", ".join(
            f"{t} {n}" for t, n in self.counts.items() if n))
        return "\n".join(lines)


def _us(sample: Mapping[str, Any]) -> int:
    t = sample.get("t_sim_s")
    return max(0, round(t * 1e6)) if isinstance(t, int | float) and math.isfinite(t) else 0


def _vec(sample: Mapping[str, Any], name: str, n: int = 3) -> tuple[float, ...]:
    v = sample.get(name)
    if not isinstance(v, list) or len(v) != n:
        return (NAN,) * n
    return tuple(float(x) if isinstance(x, int | float) else NAN for x in v)


def _vec3(sample: Mapping[str, Any], name: str) -> Vec3:
    return as_vec3(_vec(sample, name, 3))


def _quat(sample: Mapping[str, Any], name: str) -> Quat:
    return as_quat(_vec(sample, name, 4))


def _num(sample: Mapping[str, Any], name: str) -> float:
    v = sample.get(name)
    return float(v) if isinstance(v, int | float) and not isinstance(v, bool) else NAN


def local_position(state: Mapping[str, Any], accel_nwu_m_s2: Vec3) -> dict[str, Any]:
    """``vehicle_local_position`` fields of one ``state`` sample (NWU -> NED)."""
    t = _us(state)
    x, y, z = vec_nwu_to_ned(_vec3(state, "pos_m"))
    vx, vy, vz = vec_nwu_to_ned(_vec3(state, "vel_m_s"))
    ax, ay, az = vec_nwu_to_ned(accel_nwu_m_s2)
    heading = euler_nwu_flu_to_ned_frd(_vec3(state, "euler_rad"))[2]
    return {
        "timestamp": t, "timestamp_sample": t, "xy_valid": True, "z_valid": True,
        "v_xy_valid": True, "v_z_valid": True, "x": x, "y": y, "z": z, "vx": vx, "vy": vy,
        "vz": vz, "z_deriv": vz, "ax": ax, "ay": ay, "az": az, "heading": heading,
        "unaided_heading": heading, "heading_good_for_control": True,
        "dist_bottom": -z, "dist_bottom_valid": True, "eph": 0.0, "epv": 0.0, "evh": 0.0,
        "evv": 0.0, "vxy_max": NAN, "vz_max": NAN, "hagl_min": NAN, "hagl_max_z": NAN,
        "hagl_max_xy": NAN,
        "ref_lat": NAN, "ref_lon": NAN, "ref_alt": NAN,
    }


def attitude(state: Mapping[str, Any]) -> dict[str, Any]:
    """``vehicle_attitude`` fields of one ``state`` sample (FLU->NWU to FRD->NED)."""
    t = _us(state)
    q = quat_nwu_flu_to_ned_frd(_quat(state, "quat_wxyz"))
    return {"timestamp": t, "timestamp_sample": t, "q": list(q), "delta_q_reset": [0] * 4}


def angular_velocity(state: Mapping[str, Any], omega_dot_flu: Vec3) -> dict[str, Any]:
    """``vehicle_angular_velocity`` fields of one ``state`` sample: the true body rates and
    their derivative [rad/s, rad/s^2], FLU -> FRD."""
    t = _us(state)
    return {"timestamp": t, "timestamp_sample": t,
            "xyz": list(rates_flu_to_frd(_vec3(state, "omega_body_rad_s"))),
            "xyz_derivative": list(rates_flu_to_frd(omega_dot_flu))}


def sensor_combined(sensors: Mapping[str, Any], specific_force_flu: Vec3) -> dict[str, Any]:
    """``sensor_combined`` fields: measured rates and the accelerometer, body FRD."""
    return {"timestamp": _us(sensors),
            "gyro_rad": list(rates_flu_to_frd(_vec3(sensors, "omega_body_rad_s"))),
            "accelerometer_m_s2": list(vec_flu_to_frd(specific_force_flu))}


def position_setpoint(ref: Mapping[str, Any]) -> dict[str, Any]:
    """``vehicle_local_position_setpoint`` fields of one ``reference`` sample."""
    x, y, z = vec_nwu_to_ned(_vec3(ref, "pos_m"))
    vx, vy, vz = vec_nwu_to_ned(_vec3(ref, "vel_m_s"))
    yaw = euler_nwu_flu_to_ned_frd((0.0, 0.0, _num(ref, "psi_rad")))[2]
    return {"timestamp": _us(ref), "x": x, "y": y, "z": z, "yaw": yaw,
            "yawspeed": -_num(ref, "psi_rate_rad_s"), "vx": vx, "vy": vy, "vz": vz,
            "acceleration": list(vec_nwu_to_ned(_vec3(ref, "acc_m_s2"))),
            "thrust": [NAN] * 3}


def attitude_setpoint(control: Mapping[str, Any], info: VehicleInfo) -> dict[str, Any]:
    """``vehicle_attitude_setpoint`` fields of one ``control`` sample."""
    euler_ned = euler_nwu_flu_to_ned_frd(_vec3(control, "attitude_target_euler_rad"))
    return {"timestamp": _us(control), "yaw_sp_move_rate": NAN,
            "q_d": list(euler_zyx_to_quat(euler_ned)),
            "thrust_body": [0.0, 0.0, -_num(control, "thrust_n") / info.max_thrust_n]}


def actuator_motors(control: Mapping[str, Any], info: VehicleInfo) -> dict[str, Any]:
    """``actuator_motors`` fields: rotor speed commands over Ω_max, unused outputs NaN."""
    t = _us(control)
    cmd = [w / info.omega_max_rad_s for w in _vec(control, "omega_cmd_rad_s", 4)]
    pad = [NAN] * (px4.ACTUATOR_MOTORS_NUM_CONTROLS - len(cmd))
    return {"timestamp": t, "timestamp_sample": t, "control": cmd + pad}


class _Status:
    """``vehicle_status`` as the events change it."""

    def __init__(self, sysid: int) -> None:
        self.values: dict[str, Any] = {
            "arming_state": px4.ARMING_STATE_DISARMED,
            "nav_state": px4.NAVIGATION_STATE_AUTO_LOITER,
            "nav_state_user_intention": px4.NAVIGATION_STATE_AUTO_LOITER,
            "vehicle_type": px4.VEHICLE_TYPE_ROTARY_WING, "system_type": px4.MAV_TYPE_QUADROTOR,
            "system_id": sysid, "component_id": 1, "hil_state": 0, "pre_flight_checks_pass": True,
            "safety_off": True,
        }

    def event(self, ev: Mapping[str, Any]) -> dict[str, Any] | None:
        """The status after ``ev``, or None if it does not change it."""
        t = _us(ev)
        kind = ev.get("kind")
        v = self.values
        if kind == "arm":
            v.update(arming_state=px4.ARMING_STATE_ARMED, armed_time=t)
        elif kind == "disarm":
            v.update(arming_state=px4.ARMING_STATE_DISARMED, armed_time=0)
        elif kind == "mission_start":
            v.update(nav_state=px4.NAVIGATION_STATE_OFFBOARD,
                     nav_state_user_intention=px4.NAVIGATION_STATE_OFFBOARD,
                     nav_state_timestamp=t)
        elif kind == "mission_end":
            v.update(nav_state=px4.NAVIGATION_STATE_AUTO_LOITER,
                     nav_state_user_intention=px4.NAVIGATION_STATE_AUTO_LOITER,
                     nav_state_timestamp=t)
        elif kind == "failsafe":
            v.update(failsafe=True)
        else:
            return None
        return {**v, "timestamp": t}


def _derivatives(states: list[dict[str, Any]], name: str) -> list[Vec3]:
    """Time derivative of the 3-vector ``name`` at each state [its unit/s]: central
    difference (one-sided at the ends; zero where no time passes)."""
    out: list[Vec3] = []
    for i in range(len(states)):
        a, b = states[max(i - 1, 0)], states[min(i + 1, len(states) - 1)]
        dt = (_us(b) - _us(a)) * 1e-6
        va, vb = _vec3(a, name), _vec3(b, name)
        out.append(as_vec3((q - p) / dt for p, q in zip(va, vb, strict=True)) if dt > 0
                   else (0.0, 0.0, 0.0))
    return out


def _records(samples: Mapping[str, list[dict[str, Any]]], info: VehicleInfo, sysid: int
             ) -> list[tuple[int, str, Any]]:
    """(timestamp µs, ULog topic or ``"log"``, fields) of every sample, in time order."""
    out: list[tuple[int, str, Any]] = []
    states = [s for s in samples.get("state", []) if isinstance(s, dict)]
    accel = _derivatives(states, "vel_m_s")
    omega_dot = _derivatives(states, "omega_body_rad_s")
    for state, acc, wdot in zip(states, accel, omega_dot, strict=True):
        pos = local_position(state, acc)
        att = attitude(state)
        rates = angular_velocity(state, wdot)
        t = pos["timestamp"]
        out += [(t, "vehicle_local_position", pos), (t, "vehicle_local_position_groundtruth", pos),
                (t, "vehicle_attitude", att), (t, "vehicle_attitude_groundtruth", att),
                (t, "vehicle_angular_velocity", rates),
                (t, "vehicle_angular_velocity_groundtruth", rates)]
    # specific force of the nearest earlier state, for the accelerometer
    times = [_us(s) for s in states]
    j = 0
    for sens in samples.get("sensors", []):
        t = _us(sens)
        while j + 1 < len(times) and times[j + 1] <= t:
            j += 1
        force = (specific_force_body(_quat(states[j], "quat_wxyz"), accel[j],
                                     info.gravity_m_s2) if states else (NAN, NAN, NAN))
        out.append((t, "sensor_combined", sensor_combined(sens, force)))
    for ref in samples.get("reference", []):
        out.append((_us(ref), "vehicle_local_position_setpoint", position_setpoint(ref)))
    for ctl in samples.get("control", []):
        out.append((_us(ctl), "vehicle_attitude_setpoint", attitude_setpoint(ctl, info)))
        out.append((_us(ctl), "actuator_motors", actuator_motors(ctl, info)))
    status = _Status(sysid)
    first = min((r[0] for r in out), default=0)
    out.append((first, "vehicle_status", {**status.values, "timestamp": first}))
    for ev in samples.get("events", []):
        changed = status.event(ev)
        if changed is not None:
            out.append((changed["timestamp"], "vehicle_status", changed))
        text = f"[{ev.get('kind', '?')}] {ev.get('text', '')}"
        out.append((_us(ev), "log", (_LEVELS.get(str(ev.get("kind")), LEVEL_INFO), text)))
    out.sort(key=lambda r: r[0])  # stable: samples of one time keep their order
    return out


def write_ulog(fh: BinaryIO, samples: Mapping[str, list[dict[str, Any]]], info: VehicleInfo,
               *, vehicle: str = "", sysid: int = 1) -> dict[str, int]:
    """Write one vehicle's samples as ULog; returns the samples written per topic."""
    records = _records(samples, info, sysid)
    writer = ULogWriter(fh, records[0][0] if records else 0)
    writer.info("sys_name", "qfsitl")
    writer.info("ver_hw", "SITL")
    writer.info("ver_sw", "qfsitl")
    writer.info("sys_uuid", vehicle or "qfsitl")
    writer.parameter("MAV_TYPE", px4.MAV_TYPE_QUADROTOR)
    for name, value in info.parameters.items():
        writer.parameter(name, value)
    for topic, message in px4.TOPIC_MESSAGES.items():
        writer.add_format(topic, message)
    counts = dict.fromkeys(px4.TOPIC_MESSAGES, 0)
    counts["logged messages"] = 0
    for t, topic, fields in records:
        if topic == "log":
            writer.log(fields[0], t, fields[1])
            counts["logged messages"] += 1
        else:
            writer.data(topic, fields)
            counts[topic] += 1
    return counts


def export_recording(path: str, out: str, info: VehicleInfo, vehicle: str | None = None
                     ) -> Export:
    """Export one vehicle of the recording ``path`` to the ULog file ``out``.

    RecordingError if ``path`` is not a recording; ValueError if it holds several vehicles
    and ``vehicle`` is None, or not that vehicle.
    """
    found = scan(path)
    per_vehicle = samples_by_vehicle(found)
    if vehicle is None:
        if len(per_vehicle) > 1:
            raise ValueError(f"{path} holds vehicles {sorted(per_vehicle)}: pass --vehicle")
        if not per_vehicle:
            raise ValueError(f"{path} holds no qfsitl telemetry")
        vehicle = next(iter(per_vehicle))
    if vehicle not in per_vehicle:
        raise ValueError(f"{path} holds no vehicle {vehicle!r} (it has {sorted(per_vehicle)})")
    with open(out, "wb") as fh:
        counts = write_ulog(fh, per_vehicle[vehicle], info, vehicle=vehicle)
    return Export(vehicle, counts, found)

"""PX4's uORB message definitions of the topics qfsitl exports to ULog, as PX4 logs them.

The field lists are those of PX4-Autopilot's ``msg/*.msg`` files (type and name, in file
order; constants and comments dropped), read from the PX4 sources: ``VehicleLocalPosition``,
``VehicleAttitude``, ``VehicleAttitudeSetpoint``, ``VehicleAngularVelocity`` and
``VehicleStatus`` (``msg/versioned/``),
``VehicleLocalPositionSetpoint``, ``ActuatorMotors`` and ``SensorCombined`` of PX4 main
``0d4ae424`` (2026-08-11): the build the tests compare an exported file against, field for
field, with the ULog PX4's own logger writes in a bridged flight.

PX4's logger does not write the fields in file order: its message generator
(``Tools/msg/px_generate_uorb_topic_helper.py``) sorts them by the size of their element type,
largest first, with a stable sort (so ``timestamp``, the first uint64, stays first), and the
ULog format message lists them in that order. :func:`ulog_fields` applies the same sort, so an
exported file's format strings are the ones of PX4's own logs. (Padding fields appear only
before nested types, which these messages do not have.)
"""

from __future__ import annotations

from dataclasses import dataclass

#: ``.msg`` element type -> (ULog type name, size in bytes)
MSG_TYPES: dict[str, tuple[str, int]] = {
    "int8": ("int8_t", 1), "uint8": ("uint8_t", 1), "int16": ("int16_t", 2),
    "uint16": ("uint16_t", 2), "int32": ("int32_t", 4), "uint32": ("uint32_t", 4),
    "int64": ("int64_t", 8), "uint64": ("uint64_t", 8), "float32": ("float", 4),
    "float64": ("double", 8), "bool": ("bool", 1), "char": ("char", 1),
}

_DEFINITIONS: dict[str, str] = {
    "VehicleLocalPosition": """
        uint64 timestamp
        uint64 timestamp_sample
        bool xy_valid
        bool z_valid
        bool v_xy_valid
        bool v_z_valid
        float32 x
        float32 y
        float32 z
        float32[2] delta_xy
        uint8 xy_reset_counter
        float32 delta_z
        uint8 z_reset_counter
        float32 vx
        float32 vy
        float32 vz
        float32 z_deriv
        float32[2] delta_vxy
        uint8 vxy_reset_counter
        float32 delta_vz
        uint8 vz_reset_counter
        float32 ax
        float32 ay
        float32 az
        float32 heading
        float32 heading_var
        float32 unaided_heading
        float32 delta_heading
        uint8 heading_reset_counter
        bool heading_good_for_control
        float32 tilt_var
        bool xy_global
        bool z_global
        uint64 ref_timestamp
        float64 ref_lat
        float64 ref_lon
        float32 ref_alt
        bool dist_bottom_valid
        float32 dist_bottom
        float32 dist_bottom_var
        float32 delta_dist_bottom
        uint8 dist_bottom_reset_counter
        uint8 dist_bottom_sensor_bitfield
        float32 eph
        float32 epv
        float32 evh
        float32 evv
        bool dead_reckoning
        float32 vxy_max
        float32 vz_max
        float32 hagl_min
        float32 hagl_max_z
        float32 hagl_max_xy
    """,
    "VehicleAttitude": """
        uint64 timestamp
        uint64 timestamp_sample
        float32[4] q
        float32[4] delta_q_reset
        uint8 quat_reset_counter
    """,
    "VehicleAttitudeSetpoint": """
        uint64 timestamp
        float32 yaw_sp_move_rate
        float32[4] q_d
        float32[3] thrust_body
    """,
    "VehicleLocalPositionSetpoint": """
        uint64 timestamp
        float32 x
        float32 y
        float32 z
        float32 vx
        float32 vy
        float32 vz
        float32[3] acceleration
        float32[3] thrust
        float32 yaw
        float32 yawspeed
    """,
    "ActuatorMotors": """
        uint64 timestamp
        uint64 timestamp_sample
        uint16 reversible_flags
        float32[12] control
    """,
    "SensorCombined": """
        uint64 timestamp
        float32[3] gyro_rad
        uint32 gyro_integral_dt
        int32 accelerometer_timestamp_relative
        float32[3] accelerometer_m_s2
        uint32 accelerometer_integral_dt
        uint8 accelerometer_clipping
        uint8 gyro_clipping
        uint8 accel_calibration_count
        uint8 gyro_calibration_count
    """,
    "VehicleAngularVelocity": """
        uint64 timestamp
        uint64 timestamp_sample
        float32[3] xyz
        float32[3] xyz_derivative
    """,
    "VehicleStatus": """
        uint64 timestamp
        uint64 armed_time
        uint64 takeoff_time
        uint8 arming_state
        uint8 latest_arming_reason
        uint8 latest_disarming_reason
        uint64 nav_state_timestamp
        uint8 nav_state_user_intention
        uint8 nav_state
        uint8 executor_in_charge
        uint8 nav_state_display
        bool accepts_offboard_setpoints
        uint32 valid_nav_states_mask
        uint32 can_set_nav_states_mask
        uint8 hil_state
        uint8 vehicle_type
        bool failsafe
        bool failsafe_and_user_took_over
        uint8 failsafe_defer_state
        bool gcs_connection_lost
        uint8 gcs_connection_lost_counter
        bool high_latency_data_link_lost
        bool is_vtol
        bool is_vtol_tailsitter
        bool in_transition_mode
        bool in_transition_to_fw
        uint8 system_type
        uint8 system_id
        uint8 component_id
        bool safety_button_available
        bool safety_off
        bool power_input_valid
        bool usb_connected
        bool open_drone_id_system_present
        bool open_drone_id_system_healthy
        bool parachute_system_present
        bool parachute_system_healthy
        bool traffic_avoidance_system_present
        bool rc_calibration_in_progress
        bool calibration_enabled
        bool pre_flight_checks_pass
    """,
}

#: ULog topic name -> the ``.msg`` definition it is an instance of (PX4's ``# TOPICS`` lines)
TOPIC_MESSAGES: dict[str, str] = {
    "vehicle_local_position": "VehicleLocalPosition",
    "vehicle_local_position_groundtruth": "VehicleLocalPosition",
    "vehicle_attitude": "VehicleAttitude",
    "vehicle_attitude_groundtruth": "VehicleAttitude",
    "vehicle_attitude_setpoint": "VehicleAttitudeSetpoint",
    "vehicle_local_position_setpoint": "VehicleLocalPositionSetpoint",
    "actuator_motors": "ActuatorMotors",
    "sensor_combined": "SensorCombined",
    "vehicle_status": "VehicleStatus",
    "vehicle_angular_velocity": "VehicleAngularVelocity",
    "vehicle_angular_velocity_groundtruth": "VehicleAngularVelocity",
}

# constants of the .msg files the exporter uses
ARMING_STATE_DISARMED = 1
ARMING_STATE_ARMED = 2
NAVIGATION_STATE_AUTO_LOITER = 4
NAVIGATION_STATE_OFFBOARD = 14
VEHICLE_TYPE_ROTARY_WING = 1
MAV_TYPE_QUADROTOR = 2
ACTUATOR_MOTORS_NUM_CONTROLS = 12


@dataclass(frozen=True)
class MsgField:
    """One field: ``.msg`` element type, name, array length (None: scalar)."""

    msg_type: str
    name: str
    length: int | None = None

    @property
    def ulog_type(self) -> str:
        """The field's type as ULog writes it, e.g. ``float[4]``."""
        base = MSG_TYPES[self.msg_type][0]
        return base if self.length is None else f"{base}[{self.length}]"

    @property
    def element_size(self) -> int:
        """Size of one element [bytes]: PX4's sort key."""
        return MSG_TYPES[self.msg_type][1]


def msg_fields(message: str) -> tuple[MsgField, ...]:
    """The fields of a ``.msg`` definition, in file order."""
    out = []
    for line in _DEFINITIONS[message].split("\n"):
        line = line.strip()
        if not line:
            continue
        type_text, name = line.split()
        length = None
        if "[" in type_text:
            type_text, count = type_text.rstrip("]").split("[")
            length = int(count)
        out.append(MsgField(type_text, name, length))
    return tuple(out)


def ulog_fields(message: str) -> tuple[MsgField, ...]:
    """The fields in the order PX4's logger writes them (stable sort, largest type first)."""
    return tuple(sorted(msg_fields(message), key=lambda f: f.element_size, reverse=True))

"""PX4's flight-mode encoding on MAVLink: custom_mode, base_mode flags and mode names.

Facts from PX4's ``px4_custom_mode.h`` and commander: ``custom_mode`` is the
``px4_custom_mode`` union (bytes 0-1 reserved, byte 2 main mode, byte 3 sub mode), so
OFFBOARD = 393216 and AUTO.LAND = 100925440; ``base_mode`` carries CUSTOM_MODE_ENABLED and the
MANUAL_INPUT/STABILIZE/GUIDED/AUTO flags PX4 sets for each main mode (multicopter). Used by
the simulated vehicle's commander and by every client that asks a PX4 vehicle for a mode.
"""

from __future__ import annotations

from enum import IntEnum

from pymavlink.dialects.v20 import common as mavlink

#: MAV_CMD_COMPONENT_ARM_DISARM param2 magic that forces arming/disarming (PX4, ArduPilot).
FORCE_MAGIC = 21196


class MainMode(IntEnum):
    """PX4_CUSTOM_MAIN_MODE."""

    MANUAL = 1
    ALTCTL = 2
    POSCTL = 3
    AUTO = 4
    ACRO = 5
    OFFBOARD = 6
    STABILIZED = 7
    RATTITUDE = 8


class AutoSubMode(IntEnum):
    """PX4_CUSTOM_SUB_MODE_AUTO."""

    READY = 1
    TAKEOFF = 2
    LOITER = 3
    MISSION = 4
    RTL = 5
    LAND = 6
    RTGS = 7
    FOLLOW_TARGET = 8
    PRECLAND = 9


def encode_custom_mode(main_mode: int, sub_mode: int = 0) -> int:
    """PX4 custom_mode (uint32) from main and sub mode (``px4_custom_mode`` union)."""
    return ((main_mode & 0xFF) << 16) | ((sub_mode & 0xFF) << 24)


def decode_custom_mode(custom_mode: int) -> tuple[int, int]:
    """(main mode, sub mode) from a PX4 custom_mode."""
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


def mode_name(main_mode: int, sub_mode: int = 0) -> str:
    """Human name like PX4's: ``OFFBOARD``, ``AUTO.LAND``; ``MODE(9.0)`` if unknown."""
    try:
        main = MainMode(main_mode)
    except ValueError:
        return f"MODE({main_mode}.{sub_mode})"
    if main is MainMode.AUTO:
        try:
            return f"AUTO.{AutoSubMode(sub_mode).name}"
        except ValueError:
            return f"AUTO.{sub_mode}"
    return main.name


_F = mavlink
MODE_FLAGS: dict[int, int] = {  # base_mode flags PX4 sets per main mode (multicopter)
    MainMode.MANUAL: _F.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | _F.MAV_MODE_FLAG_STABILIZE_ENABLED,
    MainMode.ALTCTL: _F.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | _F.MAV_MODE_FLAG_STABILIZE_ENABLED,
    MainMode.POSCTL: _F.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
    | _F.MAV_MODE_FLAG_STABILIZE_ENABLED
    | _F.MAV_MODE_FLAG_GUIDED_ENABLED,
    MainMode.AUTO: _F.MAV_MODE_FLAG_AUTO_ENABLED
    | _F.MAV_MODE_FLAG_STABILIZE_ENABLED
    | _F.MAV_MODE_FLAG_GUIDED_ENABLED,
    MainMode.ACRO: _F.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED,
    MainMode.OFFBOARD: _F.MAV_MODE_FLAG_AUTO_ENABLED
    | _F.MAV_MODE_FLAG_STABILIZE_ENABLED
    | _F.MAV_MODE_FLAG_GUIDED_ENABLED,
    MainMode.STABILIZED: _F.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | _F.MAV_MODE_FLAG_STABILIZE_ENABLED,
    MainMode.RATTITUDE: _F.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | _F.MAV_MODE_FLAG_STABILIZE_ENABLED,
}

MANUAL_MODES = frozenset(
    {
        MainMode.MANUAL,
        MainMode.ALTCTL,
        MainMode.POSCTL,
        MainMode.ACRO,
        MainMode.STABILIZED,
        MainMode.RATTITUDE,
    }
)

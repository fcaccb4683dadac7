"""A stack's estimate against the vehicle, read from the stack's own log as a user reads it:
ArduCopter's dataflash log with pymavlink (``XKF1`` core 0, EKF3's output, against ``SIM2``,
SITL's state, which is the bridge's), PX4's ULog with pyulog (``vehicle_local_position``
against ``vehicle_local_position_groundtruth``, the bridge's HIL_STATE_QUATERNION). Both in
NED metres from home, on the stack's clock."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np


def ulog_topic(log: Any, name: str) -> dict[str, np.ndarray]:
    """The first instance of topic ``name`` in a pyulog ``ULog`` (a KeyError if none)."""
    for d in log.data_list:
        if d.name == name and d.multi_id == 0:
            return d.data
    raise KeyError(f"no {name} in the ULog")


def _error_m(t_est: np.ndarray, est: np.ndarray, t_true: np.ndarray, true: np.ndarray,
             airborne_m: float) -> tuple[float, float]:
    """Largest horizontal and vertical |estimate − truth| [m] while the truth is more than
    ``airborne_m`` above its start (the truth interpolated to the estimate's stamps)."""
    at = np.column_stack([np.interp(t_est, t_true, true[:, i]) for i in range(3)])
    up = (true[0, 2] - at[:, 2]) > airborne_m
    assert up.any(), f"the vehicle never flew {airborne_m} m above its start"
    err = est[up] - at[up]
    return float(np.hypot(err[:, 0], err[:, 1]).max()), float(np.abs(err[:, 2]).max())


def ardupilot_error_m(bin_path: Path, airborne_m: float = 0.5) -> tuple[float, float]:
    """EKF3's largest horizontal and vertical error [m] in an ArduCopter dataflash log."""
    from pymavlink import DFReader

    log = DFReader.DFReader_binary(str(bin_path))
    est: list[tuple[float, ...]] = []
    true: list[tuple[float, ...]] = []
    while (m := log.recv_match(type=["XKF1", "SIM2"])) is not None:
        if m.get_type() == "SIM2":
            true.append((m.TimeUS * 1e-6, m.PN, m.PE, m.PD))
        elif m.C == 0:
            est.append((m.TimeUS * 1e-6, m.PN, m.PE, m.PD))
    e, t = np.array(est), np.array(true)
    return _error_m(e[:, 0], e[:, 1:], t[:, 0], t[:, 1:], airborne_m)


def ardupilot_arming_and_origin_s(bin_path: Path) -> tuple[float | None, float | None]:
    """When ArduCopter armed ("Arming motors") and when its dataflash log first has the EKF
    origin (``ORGN``; written at the log's start when it is known by then, ArduCopter logging
    from arming on) [s of its clock]; None for what the log does not have."""
    from pymavlink import DFReader

    log = DFReader.DFReader_binary(str(bin_path))
    armed = origin = None
    while (armed is None or origin is None) and (
            m := log.recv_match(type=["MSG", "ORGN"])) is not None:
        if m.get_type() == "ORGN":
            origin = m.TimeUS * 1e-6 if origin is None else origin
        elif armed is None and m.Message.startswith("Arming motors"):
            armed = m.TimeUS * 1e-6
    return armed, origin


def px4_error_m(ulog_path: Path, airborne_m: float = 0.5) -> tuple[float, float]:
    """EKF2's largest horizontal and vertical error [m] in a PX4 ULog."""
    from pyulog import ULog

    u = ULog(str(ulog_path), ["vehicle_local_position", "vehicle_local_position_groundtruth"])

    def xyz(name: str) -> tuple[np.ndarray, np.ndarray]:
        v = ulog_topic(u, name)
        return v["timestamp"] * 1e-6, np.column_stack([v["x"], v["y"], v["z"]])

    (te, e), (tt, t) = xyz("vehicle_local_position"), xyz("vehicle_local_position_groundtruth")
    return _error_m(te, e, tt, t, airborne_m)

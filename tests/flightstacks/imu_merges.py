"""PX4's merged IMU samples and its vertical-velocity error, read from a flight's ULog.

PX4 integrates each HIL_SENSOR into one ``vehicle_imu`` / ``sensor_combined`` sample of one
HIL_SENSOR period (``IMU_INTEG_RATE`` = the HIL_SENSOR rate). When its IMU work queue falls
behind the lockstep, ``VehicleIMU::Run`` integrates everything queued into one sample
(``consume_all_gyro``: its publish latency's mean above the gyro interval's), and EKF2's
``EstimatorInterface::setIMUData`` clamps that sample's ``delta_vel_dt`` to at most
2 × ``EKF2_PREDICT_US`` without scaling its ``delta_vel``: a merge of three 4 ms samples
(12 ms, clamped to 8) gives EKF2 g × 4 ms = 0.039 m/s of vertical velocity it does not have
(docs/flight-stacks.md, PX4's EKF2 and merged IMU samples).

``imu_report(path)`` counts the merged samples (``sensor_combined.accelerometer_integral_dt``
≠ one period) and measures the vertical-velocity error: ``vehicle_local_position.vz`` −
``vehicle_local_position_groundtruth.vz`` (the bridge's HIL_STATE_QUATERNION), its largest
magnitude while landed and in the whole log, and how long it stood above
``EXCURSION_M_S``. ``python -m tests.flightstacks.imu_merges DIR...`` prints one JSON line
per ULog found under each DIR (PX4 writes them to ``<workdir>/log/<date>/``).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import numpy as np
from pyulog import ULog

from sim_vehicle.bridge.rates import PX4_IMU_RATE_HZ
from tests.flightstacks.estimates import ulog_topic

#: a vertical-velocity error above this [m/s] counts as an excursion: the companion's start
#: rule wants the estimate below 2 cm/s (an unmerged flight's error on the ground ≤ 0.017)
EXCURSION_M_S = 0.02
_TOPICS = ("sensor_combined", "vehicle_local_position", "vehicle_local_position_groundtruth",
           "vehicle_land_detected")


def imu_report(path: Path, period_us: int = round(1e6 / PX4_IMU_RATE_HZ)) -> dict[str, Any]:
    """The merged IMU samples and the vertical-velocity error of one PX4 ULog; ``period_us``:
    the HIL_SENSOR period [µs]. Times are PX4's (= the bridge's simulated) s:

    - ``merges``: [[t_s, integral_dt_us], ...] of every ``sensor_combined`` sample whose
      ``accelerometer_integral_dt`` is not one period (the first, PX4's own start-up, is not
      counted);
    - ``vz_err_landed_m_s`` / ``t_vz_err_landed_s``: the largest |vz error| [m/s] while
      ``vehicle_land_detected.landed`` (before the take-off) and when;
    - ``vz_err_max_m_s``: the largest in the whole log; ``excursion_s``: how long [s] it
      stood above ``EXCURSION_M_S``;
    - ``estimate_hz``: EKF2's ``vehicle_local_position`` rate [Hz] (its samples over the log's
      span: one per filter update)."""
    log = ULog(str(path), list(_TOPICS))
    sc = ulog_topic(log, "sensor_combined")
    t_us, dt_us = sc["timestamp"][1:], sc["accelerometer_integral_dt"][1:]
    merged = np.nonzero(dt_us != period_us)[0]
    lp = ulog_topic(log, "vehicle_local_position")
    truth = ulog_topic(log, "vehicle_local_position_groundtruth")
    err = np.abs(lp["vz"] - np.interp(lp["timestamp"], truth["timestamp"], truth["vz"]))
    land = ulog_topic(log, "vehicle_land_detected")
    flying = np.nonzero(land["landed"] == 0)[0]
    t_air_us = land["timestamp"][flying[0]] if len(flying) else lp["timestamp"][-1] + 1
    landed = lp["timestamp"] < t_air_us
    k = int(np.argmax(np.where(landed, err, -1.0)))
    step_s = float(np.median(np.diff(lp["timestamp"]))) * 1e-6
    return {
        "merges": [[round(float(t_us[i]) * 1e-6, 3), int(dt_us[i])] for i in merged],
        "vz_err_landed_m_s": round(float(err[k]), 4) if landed.any() else None,
        "t_vz_err_landed_s": round(float(lp["timestamp"][k]) * 1e-6, 3) if landed.any()
        else None,
        "vz_err_max_m_s": round(float(err.max()), 4),
        "excursion_s": round(float(np.count_nonzero(err > EXCURSION_M_S)) * step_s, 2),
        "t_takeoff_s": round(float(t_air_us) * 1e-6, 3),
        "estimate_hz": round((len(lp["timestamp"]) - 1)
                             / (float(lp["timestamp"][-1] - lp["timestamp"][0]) * 1e-6), 1),
    }


def main(argv: list[str]) -> int:
    """One JSON line per ULog under each directory (or ULog) given."""
    for arg in argv:
        p = Path(arg)
        for ulg in sorted(p.rglob("*.ulg")) if p.is_dir() else [p]:
            print(json.dumps({"ulog": str(ulg), **imu_report(ulg)}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

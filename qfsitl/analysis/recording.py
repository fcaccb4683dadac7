"""A recording (MCAP from ``qfsitl record``) as run-log columns, for plots and reports.

Joins, per control period, the vehicle's ``state`` (the truth) with the offboard's
``reference``, ``ideal`` and ``control`` samples by their simulated time (µs), and puts
t = 0 at the offboard's ``mission_start`` event, so the columns are those of
``qfsitl.analysis.timeseries`` and the metrics are computed by the same code as a run's.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from qfsitl.analysis.timeseries import COLUMNS, log_row
from qfsitl.telemetry.recorder import read_recording

NAN = math.nan


def _us(t_s: float) -> int:
    return round(t_s * 1e6)


def mission_info(samples: dict[str, list[dict[str, Any]]]) -> tuple[str, float | None]:
    """(mission name, start time in simulated s) of the last mission in the recording."""
    name, start = "", None
    for ev in samples.get("events", []):
        if ev.get("kind") == "mission_start":
            name, start = ev.get("text", ""), float(ev["t_sim_s"])
    return name, start


#: A control period is joined to the state samples within this of its time [µs]: the
#: offboard of a real flight stack stamps its periods on the stack's clock (ms resolution,
#: its own scheduling), the bridged vehicle its states on the physics clock.
NEAREST_STATE_US = 3000
#: The state's vector fields, interpolated linearly between two samples (``_state_at``).
STATE_FIELDS = ("pos_m", "vel_m_s", "euler_rad", "omega_body_rad_s", "rotor_rad_s")


def _blend(a: dict[str, Any], b: dict[str, Any], w: float) -> dict[str, Any]:
    """The state a fraction ``w`` of the way from sample ``a`` to sample ``b``: each field
    linearly, the Euler angles along the shorter way round (ψ across ±π)."""
    out = dict(a if w < 0.5 else b)
    for k in STATE_FIELDS:
        if a.get(k) is None or b.get(k) is None:  # not in both: the nearer one's
            continue
        va, vb = np.asarray(a[k], dtype=float), np.asarray(b[k], dtype=float)
        d = vb - va
        if k == "euler_rad":
            d = (d + math.pi) % (2.0 * math.pi) - math.pi
        out[k] = tuple(float(x) for x in va + w * d)
    return out


def _state_at(states: dict[int, dict[str, Any]], times: np.ndarray, t_us: int
              ) -> dict[str, Any] | None:
    """The state at ``t_us`` from the samples around it: interpolated between the two
    neighbours when both are within ``NEAREST_STATE_US`` (a stack's period stamped up to
    2 ms from the bridge's samples is up to 0.5° of attitude off in a fast tilt if the
    nearest were taken), else the nearer one within it, else None."""
    i = int(np.searchsorted(times, t_us))
    near = [int(times[j]) for j in (i - 1, i) if 0 <= j < len(times)
            and abs(int(times[j]) - t_us) <= NEAREST_STATE_US]
    if len(near) == 2 and near[0] < t_us < near[1]:
        return _blend(states[near[0]], states[near[1]],
                      (t_us - near[0]) / (near[1] - near[0]))
    return states[min(near, key=lambda t: abs(t - t_us))] if near else None


def _last_whole_period_us(refs: dict[int, Any], *others: dict[int, Any]) -> float:
    """The newest period [µs] whose offboard samples all came (each of its topics that the
    recording holds at all): a recording cut short (its recorder killed) can end between the
    topics of one period, and the periods after that one are left out, not NaN-filled; inf
    when nothing needs cutting."""
    held = [o for o in others if o]
    whole = [t for t in refs if all(t in o for o in held)]
    return max(whole) if held and whole else math.inf


def columns_from_samples(samples: dict[str, list[dict[str, Any]]]
                         ) -> tuple[dict[str, np.ndarray], str]:
    """Run-log columns of one vehicle's samples; (columns, mission name)."""
    name, start = mission_info(samples)
    refs = {_us(s["t_sim_s"]): s for s in samples.get("reference", [])}
    if not refs:
        raise ValueError("the recording holds no reference samples (was an offboard flying?)")
    if start is None:
        start = min(refs) * 1e-6
    ideals = {_us(s["t_sim_s"]): s for s in samples.get("ideal", [])}
    controls = {_us(s["t_sim_s"]): s for s in samples.get("control", [])}
    states = {_us(s["t_sim_s"]): s for s in samples.get("state", [])}
    state_times = np.array(sorted(states), dtype=np.int64)
    t0, t_end = _us(start), _last_whole_period_us(refs, ideals, controls)
    rows = []
    for t_us in sorted(k for k in refs if t0 <= k <= t_end):
        st = states.get(t_us)
        if st is None:  # a stack's clock ticks apart from the bridge's: between samples
            st = _state_at(states, state_times, t_us)
            if st is None:
                continue
        r, i, c = refs[t_us], ideals.get(t_us), controls.get(t_us)
        ideal = i["pos_m"] if i else (NAN, NAN, NAN)
        euler_ref = c["attitude_target_euler_rad"] if c else (NAN, NAN, NAN)
        v = c["v_m_s2"] if c else (NAN, NAN, NAN)
        u = [NAN if x is None else x for x in (c["u"] if c else (NAN,) * 4)]
        w_cmd = [NAN if x is None else x for x in (c["omega_cmd_rad_s"] if c else (NAN,) * 4)]
        rows.append(log_row(
            (t_us - t0) * 1e-6, st["pos_m"], st["vel_m_s"], st["euler_rad"],
            st["omega_body_rad_s"], (*r["pos_m"], r["psi_rad"]), ideal, euler_ref[:2], v, u,
            st["rotor_rad_s"], w_cmd,
        ))
    if not rows:
        raise ValueError("no period has both the vehicle's state and the offboard's reference")
    data = np.asarray(rows, dtype=float)
    return {c: data[:, j] for j, c in enumerate(COLUMNS)}, name


def columns_from_recording(path: str | Path, vehicle: str | None = None
                           ) -> tuple[dict[str, np.ndarray], str]:
    """Run-log columns of ``vehicle`` (the only one if None) in the MCAP file."""
    return columns_from_samples(read_recording(str(path), vehicle))

"""Where PX4's cascade read each attitude step of the step experiment, read from PX4's own
ULog (pyulog) after the flight.

The step experiment through PX4 (``qfsitl run --stack px4 --attitude-steps``) times each
step from the estimate it answers (LOCAL_POSITION_NED ``time_boot_ms``: EKF2's publication
of sample j on the lockstep clock). What the stack did with the step shows in three of its
topics, stamped on that clock and logged at every message (``PX4_LOGGED_TOPICS``):

- ``vehicle_attitude``: ``timestamp`` − ``timestamp_sample`` is how many loops after its
  IMU sample EKF2 published it (``lag_loops``). 0 when EKF2 keeps up; 1 and more when PX4's
  lockstep let the next sample in before EKF2 ran (``LockstepComponents::
  unregister_component`` posts the components' semaphore uncapped: docs/flight-stacks.md,
  "PX4 on a loaded machine"). ``mc_att_control`` makes a rate setpoint from each.
- ``actuator_motors``: ``mc_rate_control``'s output (through the allocator) for gyro
  sample n (``timestamp_sample``). It runs on the gyro before anything else of its loop, so
  it uses the rate setpoint made from the attitude EKF2 published in the loop before. The
  first output that jumped is its first use of a stepped rate setpoint: made from the
  attitude published in loop n − 1, whose sample is the angle controller's **read**,
  ``read_loops`` samples after j (the model's ``setpoint_loop``), and n is
  ``cascade_loops`` samples after it (the model's ``cascade_loops``: 1 + EKF2's lag). Over
  the rise, the lag's range gives the cascade's.
- ``vehicle_attitude_setpoint``: the companion's SET_ATTITUDE_TARGET as PX4's MAVLink
  receiver published it: the first with the step is when PX4 took it (``taken_ms``, for
  the reader: a setpoint taken in a loop is read in it or the next, as the threads fall).

The rate setpoints themselves (``vehicle_rates_setpoint``) would place the read directly,
but the logger copies a topic's newest message when it runs and was seen to miss one at
the step: a step whose answer or whose attitude is not in the log (and not implied by the
loops either side, EKF2's lag steady there) is not placed, never placed wrong.

On an idle machine ``read_loops`` is 1 and ``cascade_loops`` 1, as PX4's source orders its
modules (``qfsitl.compose.paper.StackLoop``); loaded, 1-2 and 1-2 were seen.
``qfsitl.compose.paper.stack_attitude_prediction`` takes them: the design through the
cascade PX4 actually ran in that step.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from qfsitl.analysis.metrics import write_metrics_json
from qfsitl.compose.identification import EULER_AXES
from qfsitl.compose.paper import STACK_LOOPS

#: the window of the step [s] after its estimate's sample where the motors' answer is looked
#: for and whose estimator lag counts: the rise (the design's loop, through a stack 3.2-4
#: Hz, ζ 0.75-0.92, is at 90 % of the step in 0.13-0.16 s)
LAG_WINDOW_S = 0.15
#: The rate controller's first output on a stepped rate setpoint is its largest change in
#: the step's rise (the rate error is largest then: the design's rate setpoint jumps to
#: ωn/2ζ · step, the rate's peak later is ωn/e · step, 0.74 of it at ζ 1), so the first
#: output within ``LAG_WINDOW_S`` to change by half the largest change is it; the largest
#: must stand ``ONSET_OVER_NOISE`` times above the motors' changes over the
#: ``NOISE_LOOPS`` samples before the estimate (the hover's), or the log shows no answer.
ONSET_OVER_NOISE = 5.0
NOISE_LOOPS = 20
#: PX4's cascade with EKF2 keeping up: ``mc_rate_control`` runs on the gyro before EKF2's
#: attitude of the same sample, so it uses the rate setpoint made one sample before
CASCADE_LOOPS = STACK_LOOPS["px4"].cascade_loops


@dataclass(frozen=True)
class StepPath:
    """What PX4's log says of one attitude step (module docstring): the angle controller
    read it ``read_loops`` samples after the estimate's, the rate controller used its rate
    setpoints ``cascade_loops`` (smallest, largest over ``LAG_WINDOW_S``) samples after
    they were made, as EKF2 published its attitude ``lag_loops`` loops after its samples;
    the receiver took the setpoint ``taken_ms`` after the estimate's publication."""

    axis: str
    read_loops: int
    cascade_loops: tuple[int, int]
    lag_loops: tuple[int, int]
    taken_ms: float | None

    def as_dict(self) -> dict[str, Any]:
        """The path as metrics.json carries it (``attitude_steps[i]["px4_path"]``)."""
        return {**asdict(self), "cascade_loops": list(self.cascade_loops),
                "lag_loops": list(self.lag_loops)}


def euler_axis_rad(q_wxyz: np.ndarray, axis: int) -> np.ndarray:
    """One ZYX Euler angle [rad] of quaternions (rows w, x, y, z), as PX4's
    ``matrix::Eulerf`` reads them (roll, pitch, yaw of FRD in NED)."""
    w, x, y, z = q_wxyz
    if axis == 0:
        return np.arctan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    if axis == 1:
        return np.arcsin(np.clip(2.0 * (w * y - z * x), -1.0, 1.0))
    return np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


@dataclass(frozen=True)
class CascadeLog:
    """The three topics of one flight, as arrays (µs stamps on the lockstep clock)."""

    attitude_t_us: np.ndarray
    attitude_sample_us: np.ndarray
    setpoint_t_us: np.ndarray
    setpoint_q_wxyz: np.ndarray  # rows w, x, y, z
    motors_sample_us: np.ndarray
    motors: np.ndarray  # rows: one per motor


def _first_jump(values: np.ndarray, before: np.ndarray | float) -> int | None:
    """Index of the first of ``values`` that differs from ``before`` by more than half the
    largest such difference (None when nothing differs)."""
    change = np.abs(values - before)
    if change.ndim > 1:
        change = change.max(axis=0)
    if change.size == 0 or not np.isfinite(change).any() or np.nanmax(change) <= 0.0:
        return None
    return int(np.flatnonzero(change > 0.5 * np.nanmax(change))[0])


def _published_in(log: CascadeLog, t_us: int, loop_us: float) -> int | None:
    """Index of the newest attitude EKF2 published in the loop that starts at ``t_us``
    (None when the log has none there: the logger missed it)."""
    inside = np.flatnonzero((log.attitude_t_us >= t_us) & (log.attitude_t_us < t_us + loop_us))
    return None if inside.size == 0 else int(inside[np.argmax(log.attitude_sample_us[inside])])


def _lag_of(log: CascadeLog, i: int, loop_us: float) -> int:
    return round(float(log.attitude_t_us[i] - log.attitude_sample_us[i]) / loop_us)


def sample_published_in(log: CascadeLog, t_us: int, loop_us: float) -> tuple[int, int] | None:
    """(IMU sample [µs], EKF2's lag [loops]) of the attitude published in the loop that
    starts at ``t_us``: from the log, or, where the logger missed it, from the loops either
    side when both are logged with the same lag (EKF2 steady); else None."""
    i = _published_in(log, t_us, loop_us)
    if i is not None:
        return int(log.attitude_sample_us[i]), _lag_of(log, i, loop_us)
    before, after = (_published_in(log, round(t_us + d * loop_us), loop_us) for d in (-1, 1))
    if before is None or after is None:
        return None
    lags = {_lag_of(log, before, loop_us), _lag_of(log, after, loop_us)}
    if len(lags) != 1:
        return None
    lag = lags.pop()
    return round(t_us - lag * loop_us), lag


def step_path(log: CascadeLog, axis: int, amplitude_rad: float, t0_us: int,
              loop_us: float) -> StepPath | None:
    """The path of the step on ``axis`` answering the estimate published at ``t0_us``
    (module docstring); None when the log cannot place it: the estimate's attitude, or the
    one the stepped rate setpoint was made from, neither in the log nor implied by the
    loops either side (``sample_published_in``; the logger copies a topic's newest message
    when it runs and may miss one), no motor output that answered the step (above the
    hover's noise), a motor output missing just before the jump, or a read before the
    stack's first possible loop."""
    estimate = sample_published_in(log, t0_us, loop_us)
    if estimate is None:
        return None
    j_us = estimate[0]
    rise = (log.attitude_sample_us >= j_us) & (log.attitude_sample_us <= j_us + LAG_WINDOW_S * 1e6)
    lag = np.rint((log.attitude_t_us[rise] - log.attitude_sample_us[rise]) / loop_us).astype(int)
    # the rate controller's first output on the step: the first motor output after sample j
    m_idx = np.flatnonzero((log.motors_sample_us > j_us)
                           & (log.motors_sample_us <= j_us + LAG_WINDOW_S * 1e6))
    if m_idx.size == 0 or m_idx[0] < NOISE_LOOPS + 1 or log.motors.ndim != 2:
        return None
    before = log.motors[:, m_idx[0] - 1:m_idx[0]]
    hover = np.abs(log.motors[:, m_idx[0] - 1 - NOISE_LOOPS:m_idx[0] - 1] - before).max()
    if not np.abs(log.motors[:, m_idx] - before).max() > ONSET_OVER_NOISE * hover:
        return None
    onset = _first_jump(log.motors[:, m_idx], before)
    if onset is None:
        return None
    onset_us = int(log.motors_sample_us[m_idx[onset]])
    if round((onset_us - int(log.motors_sample_us[m_idx[onset] - 1])) / loop_us) != 1:
        return None  # the sample before is not in the log: the onset may be earlier
    # the stepped rate setpoint it used: made from the attitude EKF2 published in the loop
    # before (mc_rate_control runs on the gyro before anything else of its loop)
    used = sample_published_in(log, onset_us - round(loop_us), loop_us)
    if used is None:
        return None
    used_us, used_lag = used
    read = round((used_us - j_us) / loop_us)
    cascade = round((onset_us - used_us) / loop_us)
    if read < STACK_LOOPS["px4"].first_loop or cascade < CASCADE_LOOPS:
        return None
    lags = (int(lag.min()), int(lag.max())) if lag.size else (used_lag, used_lag)
    return StepPath(EULER_AXES[axis], read,
                    (cascade + min(lags[0] - used_lag, 0), cascade + max(lags[1] - used_lag, 0)),
                    lags, _taken_ms(log, axis, amplitude_rad, t0_us))


def _taken_ms(log: CascadeLog, axis: int, amplitude_rad: float, t0_us: int) -> float | None:
    """Stack time [ms] from ``t0_us`` to the first attitude setpoint from it on that moved
    ``axis`` by more than half the step from the one before (None: not in the log)."""
    s_idx = np.flatnonzero(log.setpoint_t_us >= t0_us)
    if s_idx.size == 0 or s_idx[0] == 0:
        return None
    angle = euler_axis_rad(log.setpoint_q_wxyz, axis)
    moved = np.abs(np.angle(np.exp(1j * (angle[s_idx] - angle[s_idx[0] - 1]))))
    hit = s_idx[moved > 0.5 * abs(amplitude_rad)]
    return float(log.setpoint_t_us[hit[0]] - t0_us) * 1e-3 if hit.size else None


def _topic(log: Any, name: str) -> dict[str, np.ndarray] | None:
    for d in log.data_list:
        if d.name == name and d.multi_id == 0:
            return d.data
    return None


def newest_ulog(px4_workdir: Path) -> Path | None:
    """The newest ``.ulg`` under PX4's working directory (``log/<date>/<time>.ulg``)."""
    logs = sorted(px4_workdir.glob("log/*/*.ulg"), key=lambda p: p.stat().st_mtime)
    return logs[-1] if logs else None


def read_cascade_log(ulog_path: Path) -> CascadeLog | None:
    """The three topics of PX4's ULog at ``ulog_path`` (None when one is missing)."""
    from pyulog import ULog

    names = ["vehicle_attitude", "vehicle_attitude_setpoint", "actuator_motors"]
    log = ULog(str(ulog_path), names)
    att, sp, motors = (_topic(log, n) for n in names)
    if att is None or sp is None or motors is None:
        return None
    n_motors = sum(1 for i in range(16) if f"control[{i}]" in motors
                   and np.isfinite(motors[f"control[{i}]"]).any())
    if n_motors == 0:
        return None
    return CascadeLog(att["timestamp"].astype(np.int64), att["timestamp_sample"].astype(np.int64),
                      sp["timestamp"].astype(np.int64),
                      np.array([sp[f"q_d[{i}]"] for i in range(4)], dtype=float),
                      motors["timestamp_sample"].astype(np.int64),
                      np.array([motors[f"control[{i}]"] for i in range(n_motors)], dtype=float))


def px4_step_paths(ulog_path: Path, steps: Sequence[Any],
                   loop_hz: float) -> list[StepPath | None]:
    """The path of each of the step experiment's ``steps`` (metrics.json's
    ``attitude_steps``: ``axis``, ``amplitude_rad``, ``t0_ms``) in PX4's ULog, whose
    loop runs at ``loop_hz`` (the bridge's HIL_SENSOR rate); None for a step the log cannot
    place, or one that is not a step entry (no axis, a time or amplitude not finite)."""
    log = read_cascade_log(ulog_path)
    return [None if log is None else _placed(log, s, 1e6 / loop_hz) for s in steps]


def _placed(log: CascadeLog, step: Any, loop_us: float) -> StepPath | None:
    if not isinstance(step, Mapping) or step.get("axis") not in EULER_AXES:
        return None
    try:
        t0_ms, amplitude = float(step["t0_ms"]), float(step["amplitude_rad"])
    except (KeyError, TypeError, ValueError):
        return None
    if not (math.isfinite(t0_ms) and math.isfinite(amplitude) and t0_ms >= 0.0):
        return None
    return step_path(log, EULER_AXES.index(step["axis"]), amplitude, round(t0_ms * 1000),
                     loop_us)


def annotate_metrics(metrics_path: Path, px4_workdir: Path, loop_hz: float) -> list[str]:
    """Add each attitude step's path (``px4_path``, ``StepPath.as_dict``) to the flight's
    metrics.json, read from the ULog PX4 wrote in ``px4_workdir`` (its ``log/``, emptied
    before each run by ``flightstacks.px4_command``); one line per step for the user, and a
    line saying why when none could be placed. Whatever the files hold, nothing raises:
    metrics.json is rewritten (atomically) only when a step was placed."""
    try:
        metrics = json.loads(metrics_path.read_text())
    except (OSError, ValueError):
        return []
    steps = metrics.get("attitude_steps") if isinstance(metrics, dict) else None
    if not isinstance(steps, list) or not steps:
        return []
    ulog = newest_ulog(px4_workdir)
    if ulog is None:
        return [f"warning: no PX4 log in {px4_workdir / 'log'}: the attitude steps are "
                "judged as PX4's source runs its cascade"]
    try:
        paths = px4_step_paths(ulog, steps, loop_hz)
    except Exception as exc:  # a truncated or foreign log: the steps stay as flown
        return [f"warning: PX4's log {ulog} not read ({type(exc).__name__}: {exc}): the "
                "attitude steps are judged as PX4's source runs its cascade"]
    lines = []
    for step, path in zip(steps, paths, strict=True):
        if path is None:
            axis = step.get("axis", "?") if isinstance(step, Mapping) else "?"
            lines.append(f"attitude step {axis} through PX4: not placed in {ulog.name}")
            continue
        step["px4_path"] = path.as_dict()
        taken = "not seen" if path.taken_ms is None else f"{path.taken_ms:g} ms"
        lines.append(f"attitude step {path.axis} through PX4: read {path.read_loops} loops "
                     f"after its estimate, used {path.cascade_loops[0]}-"
                     f"{path.cascade_loops[1]} after that (EKF2 {path.lag_loops[0]}-"
                     f"{path.lag_loops[1]} loops behind its IMU; the setpoint taken {taken} "
                     "after the estimate)")
    if any(p is not None for p in paths):
        try:
            write_metrics_json(metrics_path, metrics)
        except OSError as exc:
            return [*lines, f"warning: {metrics_path} not rewritten ({exc})"]
    return lines

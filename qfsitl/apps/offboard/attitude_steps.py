"""The attitude step experiment *through* a flight stack (``--attitude-steps``).

The paper report identifies its attitude loop from a step of the attitude reference
(``qfsitl.compose.identification``: roll, pitch, yaw steps of ``ATTITUDE_STEP_RAD`` from a
level hover, thrust held at the weight, the angle fitted as a second-order step response).
Here the same steps go to the real stack as SET_ATTITUDE_TARGET while it hovers at the
mission's start pose, and the angle is the stack's own estimate (ATTITUDE_QUATERNION, NWU/FLU
Euler angles), timed on the stack's clock from the LOCAL_POSITION_NED the step answered: the
loop identified is the one the companion's position loop flies through — setpoint latency,
the stack's attitude and rate loops, its estimator, the bridged motors and rigid body.

Per axis: settle at the start pose under the position loop (with the companion gate on,
until it has engaged, ``GATE_SETTLES`` settles at most), hold the stepped attitude for
``STACK_STEP_HOLD_S``, fit (``qfsitl.analysis.identify.fit_second_order``), settle again.
Each result carries ``t0_ms``, the estimate's stack time, which ``qfsitl run --stack px4``
places in PX4's log after the flight (``qfsitl.compose.px4_cascade``).
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING, Any

import numpy as np

from qfsitl.analysis.identify import fit_second_order
from qfsitl.compose.identification import EULER_AXES
from qfsitl.compose.paper import ATTITUDE_STEP_RAD, STACK_STEP_HOLD_S
from qfsitl.math.rotations import euler_to_quat, quat_to_euler
from qfsitl.mavlink.frames import quat_ned_frd_to_nwu_flu

if TYPE_CHECKING:
    from qfsitl.apps.offboard.companion import StackCompanion

#: settles more a step waits for at most while the companion gate has not engaged (the
#: estimates not yet at the control rate): ungated, the stack runs ahead of a loaded
#: companion and reads the step late in its own time
GATE_SETTLES = 3


def _angle(msg: Any, axis: int) -> float:
    q = quat_ned_frd_to_nwu_flu((msg.q1, msg.q2, msg.q3, msg.q4))
    return float(quat_to_euler(q)[axis])


def step_axis(comp: StackCompanion, axis: int, amplitude_rad: float) -> dict[str, Any] | None:
    """Settle, step ``axis`` by ``amplitude_rad``, hold; the samples and the fit (None when
    the stack did not settle or the step could not be flown)."""
    first = comp.arm_and_settle()
    for _ in range(GATE_SETTLES):  # the step in the lockstep, not with the stack running free
        if first is None or comp.gate.active or not comp.gate.enabled:
            break
        first = comp.arm_and_settle()
    if first is None or comp.attitude is None:
        return None
    t0_ms = first.time_boot_ms
    y0 = _angle(comp.attitude, axis)
    psi0 = _angle(comp.attitude, 2)
    euler = [0.0, 0.0, psi0]
    euler[axis] += amplitude_rad
    q_step = euler_to_quat(*euler)
    gated = comp.gate.active if comp.gate.enabled else None  # as the step begins
    weight_n = comp.side.controller.estimates.mass_kg * comp.side.controller.estimates.gravity_m_s2
    comp.send_target(q_step, weight_n, t0_ms)
    t, y = [0.0], [y0]
    seen: list[Any] = []
    comp.attitude_sink = seen  # every ATTITUDE_QUATERNION polled, in order
    last_rx = time.monotonic()
    try:
        while not comp.stopping:
            msg = comp.poll(0.25)  # the newest LOCAL_POSITION_NED, or None
            for att in seen:
                if att.time_boot_ms > t0_ms:
                    t.append((att.time_boot_ms - t0_ms) * 1e-3)
                    y.append(_angle(att, axis))
            seen.clear()
            if msg is None:
                if time.monotonic() - last_rx > comp.opts.lost_timeout_s:
                    return None
                continue
            last_rx = time.monotonic()
            if (msg.time_boot_ms - t0_ms) * 1e-3 >= STACK_STEP_HOLD_S:
                break
            comp.send_target(q_step, weight_n, msg.time_boot_ms)
    finally:
        comp.attitude_sink = None
    if len(t) < 5:
        return None
    design = comp.mission.controller.attitude
    # the step goes from the settled angle y0 to the target: level + the amplitude in roll and
    # pitch (a stack hovers a few mrad off level: taking the amplitude alone read a hover at
    # -1.5 mrad, 1.5 % of a 0.1 rad step, as overshoot, ζ 0.81 for 0.91), yaw y0 + it
    hz, zeta = fit_second_order(np.array(t), np.array(y), y0, euler[axis] - y0,
                                guess=(design.natural_frequency_hz * 0.7, 0.7))
    return {"axis": EULER_AXES[axis], "amplitude_rad": amplitude_rad, "identified_hz": hz,
            "identified_zeta": zeta, "samples": len(t), "t0_ms": t0_ms,
            "gated": gated, "t_s": t, "angle_rad": y}


def run_attitude_steps(comp: StackCompanion) -> list[dict[str, Any]]:
    """Roll, pitch and yaw steps (``ATTITUDE_STEP_RAD``) in turn; one entry per axis flown."""
    out = []
    for axis, amplitude in enumerate(ATTITUDE_STEP_RAD):
        result = step_axis(comp, axis, amplitude)
        if result is None:
            print(f"warning: attitude step on {EULER_AXES[axis]} not flown", flush=True)
            continue
        print(f"attitude step {EULER_AXES[axis]}: {result['identified_hz']:.3f} Hz / "
              f"ζ {result['identified_zeta']:.3f} ({result['samples']} samples)", flush=True)
        out.append(result)
    return out

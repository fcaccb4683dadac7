"""The vehicle's lockstep period in one compiled call: the answer's datagram in, the next
estimate's datagram out.

In lockstep the vehicle's share of the critical path runs from the offboard's answer
(HIL_ACTUATOR_CONTROLS) to the next period's estimate (ODOMETRY). In Python that was ≈ 45 µs a
period (docs/benchmarks.md, "Fifth pass"); here it is one compiled call, ``answer_period``,
between a ``recvfrom_into`` and a ``sendto``:

1. the answer's checks: one whole unsigned MAVLink 2 frame of HIL_ACTUATOR_CONTROLS with a
   good CRC (``lean.whole_frame_values``' test), from the link's owner's system and
   component (its address is compared in Python), ``time_usec`` equal to the stamp of the
   state sent last (the lockstep's answer), ``MAV_MODE_FLAG_SAFETY_ARMED`` set and the four
   rotor controls in ``ACTUATOR_RANGE``. Anything else: nothing is done, and the link takes
   the datagram the Python way (decoded, refused, counted, or taken, as always);
2. the command the flight stack flies then, the answer's rotor speeds
   (``take_setpoint``'s ``Ω_i = max(c_i, 0) · Ω_max`` [rad/s], flown by the pilot in
   ``Motion.EXTERNAL``);
3. the physics over the period (``dynamics.advance``: ``n_sub`` RK4 steps, eqs. 1–3);
4. when the next period runs and its state is finite (the process's emergency check): the
   sensor model's measurement of it (the truth plus the next noise row, ``noisy_state``;
   Euler angles ZYX of the body → NWU quaternion), the estimate's quaternion
   (``euler_to_quat``), both turned into MAVLink's frames (NWU/FLU → NED/FRD,
   ``qfsitl.mavlink.frames``), packed on ODOMETRY's fixed tail (``state_link``'s, filled by
   ``qfsitl.mavlink.lean_jit``) with the link's sequence number, ids and CRC; behind it in
   the same datagram the truth's frames (``truth_frames``: the state and its specific force,
   ``specific_force_body`` of the period's mean acceleration), as
   ``StateEncoder.encode_period`` packs the period's datagram.

Python does, before the call, the checks that are Python state (in lockstep, the period
not flown yet, not held on the rail; the commander's motion ``EXTERNAL``; the link unsigned
and with an owner at the datagram's address), and after the ``sendto``, off the critical
path, what the Python path would have done with the same datagram: the link's intake of its
values (codec counters, owner, the command, the commander's setpoint time), the flight
stack's command call (navigator and pilot state; it returns the speeds flown) and the
vehicle's step count. The next period's ``_send_state`` then does the rest (the flight
stack's update, telemetry) as always. In a wait that blocks (the answer later than the
busy-poll), the offboard link's datagrams are read the same way until one is flown; the
rest wait for the next period's reads (the Python path read them all first: a command of
the same instant then counted one period earlier; only timing decides which happens,
either way).

The flight is the Python path's, bit for bit (``tests/test_lockstep_period.py``: the frames
against ``StateEncoder``'s, the flown commands and states against ``Vehicle.advance`` and
``measure``; ``tests/test_sitl_lockstep.py``: flights against ``simulate``).
"""

from __future__ import annotations

import math
import socket
import time
from typing import Any

import numpy as np

from qfsitl.math.jit import (
    euler_to_quat,
    kernel,
    kernel_with,
    quat_to_euler,
    specific_force_body,
)
from qfsitl.mavlink import frames, gcs_messages, lean, lean_jit
from qfsitl.mavlink.frames import Home
from qfsitl.mavlink.state_link import (
    ARMED_FLAG,
    ESTIMATE_TAIL,
    PERIOD_FRAMES,
    TRUTH_TAIL,
    StateSample,
)
from sim_vehicle import dynamics
from sim_vehicle.flightstack.commander import Motion
from sim_vehicle.links.mavlink_link import ACTUATOR_RANGE
from sim_vehicle.links.offboard import OffboardLink
from sim_vehicle.period_trace import tracer
from sim_vehicle.sensors import Measurement, noisy_state_kernel
from sim_vehicle.vehicle import Vehicle

_stamp = tracer("vehicle")

_pos_nwu_to_ned = kernel(frames.pos_nwu_to_ned)  # = vec_nwu_to_ned
_quat_nwu_flu_to_ned_frd = kernel(frames.quat_nwu_flu_to_ned_frd)
_rates_flu_to_frd = kernel(frames.rates_flu_to_frd)  # = vec_flu_to_frd
#: ``hil_state_quaternion_wire``'s own body, its callees compiled
_hil_wire = kernel_with(gcs_messages.hil_state_quaternion_wire,
                        quat_nwu_flu_to_ned_frd=_quat_nwu_flu_to_ned_frd,
                        vec_flu_to_frd=_rates_flu_to_frd, vec_nwu_to_ned=_pos_nwu_to_ned,
                        ned_to_geodetic_at=kernel(frames.ned_to_geodetic_at),
                        clamp_i16=kernel(gcs_messages.clamp_i16),
                        _u16=kernel(gcs_messages._u16), _i32=kernel(gcs_messages._i32))

_ACT = lean_jit.FrameSpec.of(lean.HIL_ACTUATOR_CONTROLS)
_ODO = lean_jit.FrameSpec.of(lean.ODOMETRY)
#: the estimate's head: ODOMETRY's first wire values, the stamp then 13 float32 (x y z,
#: q, vx vy vz, rates: ``StateEncoder._odometry_frame``'s order, the layout's)
_N_HEAD = len(_ODO.value_codes) - len(ESTIMATE_TAIL.tail)
if _ODO.value_codes[:_N_HEAD] != ("Q",) + ("f",) * 13:  # pragma: no cover - pymavlink's layout
    raise RuntimeError("ODOMETRY's head is no longer time_usec and 13 float32")

# iv: the call's integers (in: the datagram and the link; out: the ground contact)
(I_N, I_OWNER_SYS, I_OWNER_COMP, I_SENT_US, I_N_SUB, I_NEXT, I_NEXT_US, I_NOISE_ROW, I_SEQ,
 I_SYS, I_COMP, I_TOUCHED, I_ACT_MSGID, I_ACT_SIZE, I_ACT_CRC, I_ACT_TIME, I_ACT_CONTROLS,
 I_ACT_MODE, I_ARMED_FLAG, I_ODO_SIZE, I_ODO_CRC, I_ODO_TIME, I_TX_LEN, I_ODO_FLOATS
 ) = range(24)
N_IV = I_ODO_FLOATS + 13
# fv: the call's floats (in: scales, clamps, times; out: the command flown, the measurement)
F_OMEGA_MAX, F_ACT_LO, F_ACT_HI, F_LO, F_HI, F_T0, F_DT, F_CMD, F_MEAS = (
    0, 1, 2, 3, 4, 5, 6, 7, 11)
N_FV = F_MEAS + 16  # measurement: pos, vel, Euler angles, rates, then the estimate's quat

#: ``answer_period``'s outcomes
NOT_TAKEN, ADVANCED, ESTIMATE_PACKED = 0, 1, 2

_HIL = lean_jit.FrameSpec.of(lean.HIL_STATE_QUATERNION)
if _HIL.value_codes != ("Q",) + ("f",) * 7 + ("i",) * 3 + ("h",) * 3 + ("H",) * 2 + (
        "h",) * 3:  # pragma: no cover - pymavlink's layout
    raise RuntimeError("HIL_STATE_QUATERNION's wire values are no longer as packed here")
# tv, tf: ``truth_frames``' integers and floats
(T_US, T_SEQ, T_SYS, T_COMP, T_HIL_SIZE, T_HIL_MSGID, T_HIL_CRC, T_ODO_SIZE,
 T_ODO_CRC) = range(9)
T_HIL = 9  # the 19 offsets of HIL_STATE_QUATERNION's values
T_ODO = T_HIL + 19  # ODOMETRY's time and 13 head values' offsets
N_TV = T_ODO + 14
#: specific force FLU [m/s²] (``answer_period``: out), home, gravity [m/s²] (``answer_period``)
TF_FORCE, TF_LAT0, TF_LON0, TF_ALT0, TF_G = 0, 3, 4, 5, 6
N_TF = 7
#: the frames of the period's datagram (the estimate's, the truth's two): the sequence
#: numbers it takes
FRAMES_A_PERIOD = len(PERIOD_FRAMES.layouts)


@kernel
def _put_odometry_state(tx, at, offsets, pos, q, vel, om, scratch):  # noqa: ANN001
    """ODOMETRY's 13 state floats at ``tx[at + offsets[i]]``: the state (position, quaternion,
    velocity NWU/FLU, body rates FLU) turned into MAVLink's NED/FRD, in the layout's order.
    False where a float32 cannot hold one (``struct`` would raise: the Python path decides)."""
    pn, qn = _pos_nwu_to_ned(pos), _quat_nwu_flu_to_ned_frd(q)
    vn, rn = _pos_nwu_to_ned(vel), _rates_flu_to_frd(om)
    values = (pn[0], pn[1], pn[2], qn[0], qn[1], qn[2], qn[3], vn[0], vn[1], vn[2], rn[0],
              rn[1], rn[2])
    for i in range(13):
        if not lean_jit.put_f32(tx, at + offsets[i], values[i], scratch):
            return False
    return True


@kernel
def truth_frames(tx, mocap, tv, tf, y):  # noqa: ANN001, ANN201 - numba kernel
    """The truth's frames of the state ``y`` (``StateEncoder.encode_truth``, unsigned; in the
    period's datagram behind the estimate's, ``answer_period`` passes ``tx[n_est:]``):
    HIL_STATE_QUATERNION (``hil_state_quaternion_wire``'s values, truncated as
    ``lean.frame`` truncates) then ODOMETRY MOCAP (``mocap``: its fixed tail's frame) into
    ``tx``. Returns its length, or 0 where the Python path is to decide (a value not finite,
    or one a float32 cannot hold: ``round``/``struct`` raise there)."""
    for i in range(13):
        if not math.isfinite(y[i]):
            return 0
    force = (tf[TF_FORCE], tf[TF_FORCE + 1], tf[TF_FORCE + 2])
    if not math.isfinite(force[0] + force[1] + force[2]):
        return 0
    pos, vel = (y[0], y[1], y[2]), (y[3], y[4], y[5])
    q, om = (y[6], y[7], y[8], y[9]), (y[10], y[11], y[12])
    v = _hil_wire(tv[T_US], pos, vel, q, om, force, tf[TF_LAT0], tf[TF_LON0], tf[TF_ALT0])
    scratch = np.zeros(1, np.uint32)
    at = lean_jit.HEADER_LEN
    o = tv[T_HIL:T_HIL + 19]
    lean_jit.put_u64(tx, at + o[0], v[0])
    fl = (v[1], v[2], v[3], v[4], v[5], v[6], v[7])
    for i in range(7):
        if not lean_jit.put_f32(tx, at + o[1 + i], fl[i], scratch):
            return 0
    ints = (v[8], v[9], v[10], v[11], v[12], v[13], v[14], v[15], v[16], v[17], v[18])
    for i in range(11):
        lean_jit.put_int(tx, at + o[8 + i], ints[i], 4 if i < 3 else 2)
    seq = tv[T_SEQ]
    end = lean_jit.frame_at(tx, 0, tv[T_HIL_SIZE], seq, tv[T_SYS], tv[T_COMP], tv[T_HIL_MSGID],
                            tv[T_HIL_CRC])
    tx[end:end + mocap.size] = mocap
    od = tv[T_ODO:T_ODO + 14]
    if not _put_odometry_state(tx, end + at, od[1:], pos, q, vel, om, scratch):
        return 0
    lean_jit.put_u64(tx, end + at + od[0], tv[T_US])
    return lean_jit.seal(tx, end, tv[T_ODO_SIZE], (seq + 1) & 0xFF, tv[T_SYS], tv[T_COMP],
                         tv[T_ODO_CRC])


def _truth_ints() -> np.ndarray:
    """``tv`` with the frames' constants (from ``lean``'s layouts) in place."""
    tv = np.zeros(N_TV, np.int64)
    tv[T_HIL:T_HIL + 19] = _HIL.value_offsets
    tv[T_HIL_SIZE], tv[T_HIL_MSGID], tv[T_HIL_CRC] = _HIL.size, _HIL.msgid, _HIL.crc_extra
    tv[T_ODO:T_ODO + 14] = _ODO.value_offsets[:_N_HEAD]
    tv[T_ODO_SIZE], tv[T_ODO_CRC] = _ODO.size, _ODO.crc_extra
    return tv


@kernel
def answer_period(rx, tx, iv, fv, noise, y, cmd, accel, p, wind, mocap, tv,  # noqa: ANN001, ANN201
                  tf):  # noqa: ANN001 - numba kernel
    """One period of the vehicle from the answer's datagram ``rx[:iv[I_N]]`` to the next
    period's datagram in ``tx[:iv[I_TX_LEN]]`` (the module's steps 1–4: the estimate's frame,
    then the truth's, ``truth_frames`` with ``mocap``, ``tv`` and ``tf``, its time stamp and
    sequence number following the estimate's). Returns ``NOT_TAKEN`` (nothing changed),
    ``ADVANCED`` (answer taken, physics advanced; no datagram packed: the Python path sends
    it) or ``ESTIMATE_PACKED``. ``noise[iv[I_NOISE_ROW]]``: the next measurement's noise
    row (a row index < 0: no noise, the truth)."""
    n = iv[I_N]
    if not lean_jit.whole_frame(rx, n, iv[I_ACT_MSGID], iv[I_ACT_SIZE], iv[I_ACT_CRC]):
        return NOT_TAKEN
    if rx[lean_jit.SRC_SYSTEM_AT] != iv[I_OWNER_SYS] or (
            rx[lean_jit.SRC_COMPONENT_AT] != iv[I_OWNER_COMP]):
        return NOT_TAKEN
    at = lean_jit.HEADER_LEN
    if lean_jit.get_u64(rx, at + iv[I_ACT_TIME]) != iv[I_SENT_US]:
        return NOT_TAKEN
    if (rx[at + iv[I_ACT_MODE]] & iv[I_ARMED_FLAG]) == 0:
        return NOT_TAKEN
    scratch = np.zeros(1, np.uint32)  # get_f32/put_f32 convert through it
    lo, hi, k = fv[F_ACT_LO], fv[F_ACT_HI], fv[F_OMEGA_MAX]
    c0 = lean_jit.get_f32(rx, at + iv[I_ACT_CONTROLS], scratch)
    c1 = lean_jit.get_f32(rx, at + iv[I_ACT_CONTROLS] + 4, scratch)
    c2 = lean_jit.get_f32(rx, at + iv[I_ACT_CONTROLS] + 8, scratch)
    c3 = lean_jit.get_f32(rx, at + iv[I_ACT_CONTROLS] + 12, scratch)
    if not (lo <= c0 <= hi and lo <= c1 <= hi and lo <= c2 <= hi and lo <= c3 <= hi):
        return NOT_TAKEN  # NaN fails too
    # Python's max(c, 0.0) keeps c unless 0.0 > c (so -0.0 stays -0.0)
    omega = ((0.0 if 0.0 > c0 else c0) * k, (0.0 if 0.0 > c1 else c1) * k,
             (0.0 if 0.0 > c2 else c2) * k, (0.0 if 0.0 > c3 else c3) * k)
    for i in range(4):
        fv[F_CMD + i] = omega[i]
    iv[I_TOUCHED] = dynamics.advance(y, cmd, omega, fv[F_LO], fv[F_HI], accel, p, wind,
                                     fv[F_T0], fv[F_DT], iv[I_N_SUB])
    if iv[I_NEXT] == 0 or not math.isfinite(y[0] + y[1] + y[2] + y[6]):
        return ADVANCED
    euler = quat_to_euler((y[6], y[7], y[8], y[9]))
    row = iv[I_NOISE_ROW]
    if row >= 0:
        pos, vel, eul, om = noisy_state_kernel(y, euler, noise[row])
    else:
        pos, vel, eul, om = (y[0], y[1], y[2]), (y[3], y[4], y[5]), euler, (y[10], y[11], y[12])
    q = euler_to_quat(eul[0], eul[1], eul[2])
    m = fv[F_MEAS:F_MEAS + 16]
    m[0], m[1], m[2], m[3], m[4], m[5] = pos[0], pos[1], pos[2], vel[0], vel[1], vel[2]
    m[6], m[7], m[8], m[9], m[10], m[11] = eul[0], eul[1], eul[2], om[0], om[1], om[2]
    m[12], m[13], m[14], m[15] = q[0], q[1], q[2], q[3]
    if not _put_odometry_state(tx, at, iv[I_ODO_FLOATS:I_ODO_FLOATS + 13], pos, q, vel, om,
                               scratch):
        return ADVANCED
    lean_jit.put_u64(tx, at + iv[I_ODO_TIME], iv[I_NEXT_US])
    n_est = lean_jit.seal(tx, 0, iv[I_ODO_SIZE], iv[I_SEQ], iv[I_SYS], iv[I_COMP],
                          iv[I_ODO_CRC])
    force = specific_force_body((y[6], y[7], y[8], y[9]), (accel[0], accel[1], accel[2]),
                                tf[TF_G])
    tf[TF_FORCE], tf[TF_FORCE + 1], tf[TF_FORCE + 2] = force[0], force[1], force[2]
    tv[T_US], tv[T_SEQ] = iv[I_NEXT_US], (iv[I_SEQ] + 1) & 0xFF
    tv[T_SYS], tv[T_COMP] = iv[I_SYS], iv[I_COMP]
    n_truth = truth_frames(tx[n_est:], mocap, tv, tf, y)
    if n_truth == 0:
        return ADVANCED
    iv[I_TX_LEN] = n_est + n_truth
    return ESTIMATE_PACKED


def _layout_ints() -> np.ndarray:
    """``iv`` with the frames' constants (from ``lean``'s layouts) in place."""
    iv = np.zeros(N_IV, np.int64)
    iv[I_ACT_MSGID], iv[I_ACT_SIZE], iv[I_ACT_CRC] = _ACT.msgid, _ACT.size, _ACT.crc_extra
    iv[I_ACT_TIME] = _ACT.offsets["time_usec"]
    iv[I_ACT_CONTROLS] = _ACT.offsets["controls"]
    iv[I_ACT_MODE] = _ACT.offsets["mode"]
    iv[I_ARMED_FLAG] = ARMED_FLAG
    iv[I_ODO_SIZE], iv[I_ODO_CRC] = _ODO.size, _ODO.crc_extra
    iv[I_ODO_TIME] = _ODO.value_offsets[0]
    iv[I_ODO_FLOATS:I_ODO_FLOATS + 13] = _ODO.value_offsets[1:_N_HEAD]
    return iv


def period_buffer() -> np.ndarray:
    """``answer_period``'s ``tx``: the period's datagram, the estimate's fixed tail in place
    (``ESTIMATE_TAIL``), room behind it for the truth's frames."""
    estimate = lean_jit.template(ESTIMATE_TAIL)
    tx = np.zeros(PERIOD_FRAMES.length, np.uint8)  # the truth's frames untruncated at most
    tx[:estimate.size] = estimate
    return tx


def truth_arrays(home: Home, gravity_m_s2: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``answer_period``'s ``mocap``, ``tv`` and ``tf`` for a vehicle at ``home`` under
    ``gravity_m_s2`` [m/s²]: ODOMETRY MOCAP's fixed tail, the truth's frames' constants."""
    tf = np.zeros(N_TF)
    tf[TF_LAT0], tf[TF_LON0], tf[TF_ALT0] = home.lat_deg, home.lon_deg, home.alt_amsl_m
    tf[TF_G] = gravity_m_s2
    return lean_jit.template(TRUTH_TAIL), _truth_ints(), tf


_NO_NOISE = np.zeros((1, 12))
#: the next period, sent already: its measurement, its estimate and the truth's specific
#: force FLU [m/s²] (``VehicleProcess._answer_flown``)
Ahead = tuple[Measurement, StateSample, tuple[float, float, float]]


class CompiledAnswer:
    """The offboard link's busy-poll read (``VehicleProcess._poll(0.0)``) with the period
    compiled (``answer_period``) whenever the datagram is the lockstep's answer and the
    flight stack flies it; any other datagram goes to ``OffboardLink.take`` as before.
    ``proc``: the ``VehicleProcess`` (its period, clocks and flight stack)."""

    def __init__(self, proc: Any, link: OffboardLink, vehicle: Vehicle) -> None:
        self._proc = proc
        self._link = link
        self._veh = vehicle
        self._codec = link.codec
        self._sock: socket.socket = link.sock
        self._peer = link.endpoint.peer
        self._rx = bytearray(65535)  # recvfrom's size: a longer datagram is cut the same
        self._rx_arr = np.frombuffer(self._rx, np.uint8)
        self._rx_view = memoryview(self._rx)
        self._tx_arr = period_buffer()
        self._tx_view = memoryview(self._tx_arr.data)
        self._iv = _layout_ints()
        self._fv = np.zeros(N_FV)
        self._fv[F_ACT_LO], self._fv[F_ACT_HI] = ACTUATOR_RANGE
        self.taken = 0  # answers taken compiled (the rest: the Python path)
        self._mocap, self._tv, self._tf = truth_arrays(proc.home,
                                                       vehicle.params.gravity_m_s2)
        arr = vehicle.arrays()  # compile (or load the cached kernel) now: an empty datagram
        answer_period(self._rx_arr, self._tx_arr, self._iv, self._fv, _NO_NOISE, arr.y,
                      arr.cmd, arr.accel, arr.p, arr.wind, self._mocap, self._tv, self._tf)

    def drain(self) -> None:
        """Every waiting datagram (``OffboardLink.receive``), until one is flown compiled
        (the rest wait for the next period's reads)."""
        poll_one, proc = self.poll_one, self._proc
        while poll_one() and not proc._advanced:
            pass

    def poll_one(self) -> bool:
        """Read the next waiting datagram, if any (one system call, no wait); take it
        compiled if it is the answer to fly, else the Python way (never raises on bad
        input). True if one was read."""
        try:
            n, addr = self._sock.recvfrom_into(self._rx)
        except OSError:  # BlockingIOError when none is waiting, or a transient error
            return False
        _stamp("Q")
        proc, link = self._proc, self._link
        owner = link.owner.owner
        if (owner is None or addr != owner.addr or not proc._peer_alive or proc._advanced
                or proc._held or self._codec.check is not None
                or proc.flight.commander.motion is not Motion.EXTERNAL):
            link.take(self._rx_view[:n].tobytes(), addr)
            return True
        veh = self._veh
        arr = veh.arrays()
        iv, fv = self._iv, self._fv
        t_next = proc.dt_s * (proc._k + 1)  # the loop's time_s(k + 1)
        duration = proc.opts.duration_s
        go = not proc._stop and (duration is None or t_next < duration)
        nz = veh.next_noise() if go else None
        mav = self._codec.mav
        iv[I_N], iv[I_OWNER_SYS], iv[I_OWNER_COMP] = n, owner.sysid, owner.compid
        iv[I_SENT_US], iv[I_N_SUB], iv[I_NEXT] = proc.sent_us, proc.n_sub, go
        iv[I_NEXT_US], iv[I_NOISE_ROW] = round(t_next * 1e6), -1 if nz is None else nz[1]
        iv[I_SEQ], iv[I_SYS], iv[I_COMP] = mav.seq, mav.srcSystem, mav.srcComponent
        fv[F_OMEGA_MAX] = veh.params.omega_max_rad_s
        fv[F_LO], fv[F_HI], fv[F_T0], fv[F_DT] = (arr.omega_min_rad_s, arr.omega_max_rad_s,
                                                  veh.t_s, arr.dt_s)
        code = answer_period(self._rx_arr, self._tx_arr, iv, fv,
                             _NO_NOISE if nz is None else nz[0], arr.y, arr.cmd, arr.accel,
                             arr.p, arr.wind, self._mocap, self._tv, self._tf)
        if code == NOT_TAKEN:
            link.take(self._rx_view[:n].tobytes(), addr)
            return True
        if code == ESTIMATE_PACKED:
            if proc._pace is not None:  # held to --lockstep-speed, as the Python path is
                proc._pace.hold(t_next)
            try:
                self._sock.sendto(self._tx_view[:iv[I_TX_LEN]], self._peer)
            except OSError:
                pass
            mav.seq = (mav.seq + FRAMES_A_PERIOD) & 0xFF  # the estimate's, the truth's two
            _stamp("B")
            _stamp("A")
            _stamp("S")
        self.taken += 1
        # --- off the critical path: what the Python path does with the same datagram
        c = fv[F_CMD:F_CMD + 4].tolist()  # the speeds flown: take_setpoint's
        proc.accept_answer((c[0], c[1], c[2], c[3]))
        link.answer_taken(n, time.monotonic())
        proc.flight.command(proc._meas, proc.t_s)  # navigator, pilot: the speeds flown
        veh.stepped(proc.n_sub, iv[I_TOUCHED] != 0)
        ahead = None
        if code == ESTIMATE_PACKED:
            if nz is not None:
                veh.skip_noise()
            v = fv[F_MEAS:].tolist()
            meas = Measurement(veh.t_s, (v[0], v[1], v[2]), (v[3], v[4], v[5]),
                               (v[6], v[7], v[8]), (v[9], v[10], v[11]))
            f = self._tf[TF_FORCE:TF_FORCE + 3].tolist()
            ahead = (meas, StateSample(meas.pos_m, meas.vel_m_s, (v[12], v[13], v[14], v[15]),
                                       meas.omega_body_rad_s), (f[0], f[1], f[2]))
        proc._answer_flown(ahead)
        return True

    def flown(self) -> tuple[float, float, float, float]:
        """The rotor speeds [rad/s] the last compiled period flew."""
        c = self._fv[F_CMD:F_CMD + 4].tolist()
        return (c[0], c[1], c[2], c[3])

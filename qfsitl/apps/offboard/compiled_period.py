"""The offboard's lockstep period in one compiled call: the estimate's datagram in, the
answer's datagram out.

The offboard's share of the lockstep's critical path runs from the vehicle's estimate
(ODOMETRY) to its answer (HIL_ACTUATOR_CONTROLS). In Python that was ≈ 35 µs a period
(docs/benchmarks.md, "Fifth pass"); here it is one compiled call, ``estimate_period``,
between the read and the ``sendto``:

1. the estimate's checks: the datagram's first frame (the period's datagram holds the
   estimate, then the truth: ``state_link.PERIOD_FRAMES``) one whole unsigned MAVLink 2
   frame of ODOMETRY with a good CRC (``lean.whole_frame_values``' test), behind it nothing
   (a lone estimate: a vehicle of another make may send no truth) or the truth's two
   unsigned frames, whole, good CRCs, from the same sender (HIL_STATE_QUATERNION, then
   ODOMETRY MOCAP: no second estimate, which the Python path would read and answer instead;
   a truncated or damaged truth takes the whole datagram the Python way),
   ``estimator_type`` AUTOPILOT (the estimate, not the truth), ``time_usec`` the one the
   period was chosen for, and usable (``state_link``'s ``_usable``: every value finite, the
   quaternion's norm² in [0.81, 1.21]). Anything else: nothing done, and the app decodes
   the datagram the Python way (``OffboardApp._accept``);
2. the state in the paper's frames (NED/FRD → NWU/FLU, ``qfsitl.mavlink.frames``) and its
   Euler angles ZYX (``quat_to_euler``);
3. the controller's period (``flatness_period``: Fig. 1's position loop, attitude reference,
   MRP PD and mixer, eqs. 4–11; its integrators stepped in place) on period k's reference row;
4. the answer, ``controls[i] = Ω_i / Ω_max`` with ``time_usec`` echoed and armed
   (``ActuatorEncoder``'s frame), packed on HIL_ACTUATOR_CONTROLS' fixed tail with the
   link's sequence number, ids and CRC (``qfsitl.mavlink.lean_jit``).

Which period k a datagram is, and whether the flight answers it now (``OffboardApp._fly``'s
rules: not answered yet, not withheld for a missing truth, within the mission), is decided in
Python before the call from the stamp's bytes (``answerable``); the compiled call checks the
frame itself. After the ``sendto``, off the critical path, the codec counts the datagram as
``decode_whole`` counts it, and the period goes on as an ``Answered`` holding the call's
result (in the batch in place of the estimate's ``Odometry``, which nothing reads): its
``control_output`` is built, as ``control_step`` builds it, only when something asks for it
(a subscriber, a repeated answer), and its log row is read from the result
(``blocks.log_row_of_result``). The truth behind the estimate is read by one more call,
``truth_read``, or where its state cannot be flown on (NaN, no unit quaternion) decoded the
Python way (``MavCodec.decode_after``: the app counts it unusable), counted as ``decode``
counts the datagram either way.

``tests/test_offboard_compiled_period.py`` checks it against the Python path bit for bit.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, cast

import numpy as np

from qfsitl.compose import blocks as setup
from qfsitl.control.controller import (
    ControlOutput,
    FlatnessController,
    control_output,
    flatness_period,
)
from qfsitl.control.reference import FlatSamples
from qfsitl.math.jit import kernel, quat_to_euler
from qfsitl.math.rotations import Vec3
from qfsitl.mavlink import frames, lean, lean_jit
from qfsitl.mavlink.codec import MavCodec
from qfsitl.mavlink.state_link import (
    ARMED_ACTUATOR_TAIL,
    AUTOPILOT,
    MOCAP,
    PERIOD_ESTIMATE,
    PERIOD_FRAMES,
    PERIOD_TRUTH,
    QUAT_NORM2_MAX,
    QUAT_NORM2_MIN,
    Odometry,
    StateSample,
)
from sim_vehicle.period_trace import tracer

_pos_ned_to_nwu = kernel(frames.pos_ned_to_nwu)
_quat_ned_frd_to_nwu_flu = kernel(frames.quat_ned_frd_to_nwu_flu)
_rates_frd_to_flu = kernel(frames.rates_frd_to_flu)

_ODO = lean_jit.FrameSpec.of(lean.ODOMETRY)
_ACT = lean_jit.FrameSpec.of(lean.HIL_ACTUATOR_CONTROLS)
_T_AT = lean.HEADER_LEN + _ODO.offsets["time_usec"]  # the estimate's stamp in the datagram
#: the answer's head: HIL_ACTUATOR_CONTROLS' first wire values (time_usec, flags, then the
#: four rotors' controls: ``ActuatorEncoder.encode``'s order, the layout's)
_N_HEAD = len(_ACT.value_codes) - len(ARMED_ACTUATOR_TAIL.tail)
if _ACT.value_codes[:_N_HEAD] != ("Q", "Q", "f", "f", "f", "f"):  # pragma: no cover
    raise RuntimeError("HIL_ACTUATOR_CONTROLS' head is no longer time, flags, 4 controls")

#: the period's datagram (``state_link.PERIOD_FRAMES``): the estimate's ODOMETRY, then the
#: truth's HIL_STATE_QUATERNION and ODOMETRY
_HIL = lean_jit.FrameSpec.of(PERIOD_FRAMES.layouts[1])
if PERIOD_FRAMES.layouts != (lean.ODOMETRY, lean.HIL_STATE_QUATERNION, lean.ODOMETRY) or (
        PERIOD_ESTIMATE, PERIOD_TRUTH) != (0, 2):  # pragma: no cover
    raise RuntimeError("the period's datagram is no longer ODOMETRY, HIL_STATE, ODOMETRY")

# iv: the calls' integers (in: the frames' constants; out: the truth's stamp); what changes
# every period (the datagram's length, the stamp, the link, the row) are scalar arguments
(I_ODO_MSGID, I_ODO_SIZE, I_ODO_CRC, I_ODO_TYPE, I_AUTOPILOT, I_ODO_VALUES, I_ACT_SIZE,
 I_ACT_CRC, I_ACT_TIME, I_ACT_FLAGS, I_ACT_CONTROLS, I_HIL_MSGID, I_HIL_SIZE, I_HIL_CRC,
 I_TRUTH_ODO, I_PERIOD_LEN, I_MOCAP, I_TRUTH_T, I_TRUTH_HIL) = (
    *range(6), 18, 19, 20, 21, 22, 26, 27, 28, 29, 30, 31, 32, 33)
N_IV = I_TRUTH_HIL + 1
# fv: the call's floats (in: the controller's constants; out: the result)
(F_DT, F_KP, F_KD, F_B, F_BL, F_D, F_W2_MIN, F_W2_MAX, F_SCALE, F_OUT) = (
    0, 1, 4, 7, 8, 9, 10, 11, 12, 13)
#: a reference row in ``ref_rows`` (``reference_rows``): x y z, vx vy vz, ax ay az, ψ
N_REF = 10
N_OUT = 21  # flatness_period's result (``R_*``)
#: then the estimate's state in the paper's frames, ``StateSample``'s order: x y z, vx vy vz
#: (NWU), q (w x y z, FLU -> NWU), p q r (FLU)
F_STATE = F_OUT + N_OUT
N_STATE = 13
N_FV = F_STATE + N_STATE

#: ``estimate_period``'s outcomes
NOT_TAKEN, STEPPED, ANSWER_PACKED = 0, 1, 2

_stamp = tracer("offboard")  # the lockstep's period (sim_vehicle.period_trace), opt-in


@kernel
def _read_state(rx, at, iv, fv):  # noqa: ANN001 - numba kernel
    """The ODOMETRY payload at ``rx[at:]`` (its state's 13 values at ``iv[I_ODO_VALUES:]``):
    True if it can be flown on (``state_link._usable``' test: every value finite, the
    quaternion's norm² in [0.81, 1.21]), its state then in the paper's frames at
    ``fv[F_STATE:]`` (``odometry_of_values``' conversions, ``StateSample``'s order)."""
    scratch = np.zeros(1, np.uint32)
    v = np.empty(13)
    for i in range(13):  # x y z, q, vx vy vz, rates (NED/FRD)
        v[i] = lean_jit.get_f32(rx, at + iv[I_ODO_VALUES + i], scratch)
    n2 = v[3] * v[3] + v[4] * v[4] + v[5] * v[5] + v[6] * v[6]
    total = v[0] + v[1] + v[2] + v[7] + v[8] + v[9] + v[10] + v[11] + v[12] + n2
    if not (math.isfinite(total) and QUAT_NORM2_MIN <= n2 <= QUAT_NORM2_MAX):  # _usable's
        return False
    pos = _pos_ned_to_nwu((v[0], v[1], v[2]))
    vel = _pos_ned_to_nwu((v[7], v[8], v[9]))
    q = _quat_ned_frd_to_nwu_flu((v[3], v[4], v[5], v[6]))
    om = _rates_frd_to_flu((v[10], v[11], v[12]))
    for i in range(3):
        fv[F_STATE + i], fv[F_STATE + 3 + i], fv[F_STATE + 10 + i] = pos[i], vel[i], om[i]
    for i in range(4):
        fv[F_STATE + 6 + i] = q[i]
    return True


@kernel
def _truth_behind(rx, n, iv):  # noqa: ANN001 - numba kernel
    """True if the datagram ``rx[:n]`` is ``PERIOD_FRAMES``' behind its first frame (checked by
    the caller): the truth's two frames, whole, unsigned, good CRCs, from the estimate's
    sender (``lean.WholeFrames.values``' test), the ODOMETRY of ``estimator_type`` MOCAP
    (not a second estimate, which the Python path would read and answer instead)."""
    hil, odo = iv[I_TRUTH_HIL], iv[I_TRUTH_ODO]
    if (n != iv[I_PERIOD_LEN]
            or not lean_jit.whole_frame_at(rx, hil, iv[I_HIL_MSGID], iv[I_HIL_SIZE],
                                           iv[I_HIL_CRC])
            or not lean_jit.whole_frame_at(rx, odo, iv[I_ODO_MSGID], iv[I_ODO_SIZE],
                                           iv[I_ODO_CRC])
            or rx[odo + lean_jit.HEADER_LEN + iv[I_ODO_TYPE]] != iv[I_MOCAP]):
        return False
    for at in (hil, odo):  # one sender: the estimate's
        if (rx[at + lean_jit.SRC_SYSTEM_AT] != rx[lean_jit.SRC_SYSTEM_AT]
                or rx[at + lean_jit.SRC_COMPONENT_AT] != rx[lean_jit.SRC_COMPONENT_AT]):
            return False
    return True


@kernel
def truth_read(rx, iv, fv):  # noqa: ANN001, ANN201 - numba kernel
    """The truth behind the estimate in the period's datagram ``rx`` (its frames checked by
    ``estimate_period``: ``_truth_behind``) read: True if its state can be flown on, its
    ``time_usec`` then at ``iv[I_TRUTH_T]`` and its state at ``fv[F_STATE:]``; else False
    (the Python path's read: ``MavCodec.decode_after``)."""
    at = iv[I_TRUTH_ODO] + lean_jit.HEADER_LEN
    if not _read_state(rx, at, iv, fv):
        return False
    iv[I_TRUTH_T] = lean_jit.get_u64(rx, at)
    return True


@kernel
def estimate_period(rx, tx, iv, fv, ref_rows, law, integ, n, t_us, seq, sysid, compid,  # noqa: ANN001, ANN201
                    row):  # noqa: ANN001 - numba kernel
    """One offboard period from the estimate's datagram ``rx[:n]``, stamped ``t_us`` [µs], to
    the answer's frame in ``tx`` (the module's steps 1–4; sequence number ``seq``, our ids
    ``sysid``, ``compid``) on the reference row ``ref_rows[row]`` (``reference_rows``), the
    controller's ``law`` and integrators ``integ`` (``FlatnessController.kernel_args``).
    Returns ``NOT_TAKEN`` (nothing changed), ``STEPPED`` (the controller stepped; a control a
    float32 cannot hold, so no frame: the Python encoder decides) or ``ANSWER_PACKED``; the
    result at ``fv[F_OUT:]``, the state it was computed on at ``fv[F_STATE:]``."""
    n0 = iv[I_TRUTH_HIL]  # the estimate's frame's length
    if n < n0 or not lean_jit.whole_frame(rx, n0, iv[I_ODO_MSGID], iv[I_ODO_SIZE],
                                          iv[I_ODO_CRC]):
        return NOT_TAKEN
    if n != n0 and not _truth_behind(rx, n, iv):  # the truth's frames, and nothing else
        return NOT_TAKEN
    at = lean_jit.HEADER_LEN
    if (rx[at + iv[I_ODO_TYPE]] != iv[I_AUTOPILOT] or lean_jit.get_u64(rx, at) != t_us
            or not _read_state(rx, at, iv, fv)):
        return NOT_TAKEN
    s = F_STATE
    pos, vel = (fv[s], fv[s + 1], fv[s + 2]), (fv[s + 3], fv[s + 4], fv[s + 5])
    q, om = (fv[s + 6], fv[s + 7], fv[s + 8], fv[s + 9]), (fv[s + 10], fv[s + 11], fv[s + 12])
    ref = ref_rows[row]
    r = flatness_period(law, integ, fv[F_DT], (fv[F_KP], fv[F_KP + 1], fv[F_KP + 2]),
                        (fv[F_KD], fv[F_KD + 1], fv[F_KD + 2]), fv[F_B], fv[F_BL], fv[F_D],
                        fv[F_W2_MIN], fv[F_W2_MAX], (ref[0], ref[1], ref[2]),
                        (ref[3], ref[4], ref[5]), (ref[6], ref[7], ref[8]), ref[9], pos, vel,
                        quat_to_euler(q), om)
    for i in range(N_OUT):
        fv[F_OUT + i] = r[i]
    k = fv[F_SCALE]
    scratch = np.zeros(1, np.uint32)
    for i in range(4):  # ActuatorEncoder: controls[i] = Ω_i · (1 / Ω_max)
        if not lean_jit.put_f32(tx, at + iv[I_ACT_CONTROLS + i], r[i] * k, scratch):
            return STEPPED
    lean_jit.put_u64(tx, at + iv[I_ACT_TIME], t_us)
    lean_jit.put_u64(tx, at + iv[I_ACT_FLAGS], 0)
    lean_jit.seal(tx, 0, iv[I_ACT_SIZE], seq, sysid, compid, iv[I_ACT_CRC])
    return ANSWER_PACKED


def reference_rows(samples: FlatSamples) -> np.ndarray:
    """The reference of a window as one array (a row a period: x y z, vx vy vz, ax ay az, ψ;
    ``N_REF``), the values of ``FlatSamples.rows`` (the Python path's rows) unchanged."""
    return np.column_stack((samples.pos_m, samples.vel_m_s, samples.acc_m_s2,
                            samples.psi_rad))


def _layout_ints() -> np.ndarray:
    """``iv`` with the frames' constants (from ``lean``'s layouts) in place."""
    iv = np.zeros(N_IV, np.int64)
    iv[I_ODO_MSGID], iv[I_ODO_SIZE], iv[I_ODO_CRC] = _ODO.msgid, _ODO.size, _ODO.crc_extra
    iv[I_ODO_TYPE], iv[I_AUTOPILOT] = _ODO.offsets["estimator_type"], AUTOPILOT
    iv[I_ODO_VALUES:I_ODO_VALUES + 13] = _ODO.value_offsets[1:14]
    iv[I_ACT_SIZE], iv[I_ACT_CRC] = _ACT.size, _ACT.crc_extra
    iv[I_ACT_TIME], iv[I_ACT_FLAGS] = _ACT.value_offsets[0], _ACT.value_offsets[1]
    iv[I_ACT_CONTROLS:I_ACT_CONTROLS + 4] = _ACT.value_offsets[2:_N_HEAD]
    iv[I_HIL_MSGID], iv[I_HIL_SIZE], iv[I_HIL_CRC] = _HIL.msgid, _HIL.size, _HIL.crc_extra
    iv[I_TRUTH_HIL], iv[I_TRUTH_ODO] = PERIOD_FRAMES.starts[1], PERIOD_FRAMES.starts[PERIOD_TRUTH]
    iv[I_PERIOD_LEN] = PERIOD_FRAMES.length
    iv[I_MOCAP] = MOCAP
    return iv


def _state_sample(s: list[float]) -> StateSample:
    """The ``StateSample`` of the 13 values ``_read_state`` wrote (``fv[F_STATE:]``)."""
    return StateSample((s[0], s[1], s[2]), (s[3], s[4], s[5]), (s[6], s[7], s[8], s[9]),
                       (s[10], s[11], s[12]))


class Answered:
    """A period the offboard answered: the estimate's stamp ``time_usec`` [µs], the period
    ``k``, the reference row ``ref`` (x, y, z [m], ψ [rad]) and the ideal position ``ideal``
    [m] (NWU) — ``control_step``'s — and the controller's output: ``out`` given (the Python
    path), or ``flatness_period``'s result ``r`` (the compiled call's; in the batch
    ``_accept`` gives, in place of its estimate), whose ``out()`` is built only when asked
    for (a subscriber, a repeated answer) and whose log row is read from ``r`` (``row``)."""

    __slots__ = ("_out", "ideal", "k", "r", "ref", "time_usec")

    def __init__(self, time_usec: int, k: int, r: tuple[float, ...] | None,
                 ref: tuple[float, ...], ideal: Vec3, out: ControlOutput | None = None) -> None:
        if (r is None) == (out is None):
            raise ValueError("an answered period has r or out")
        self.time_usec, self.k, self.r, self.ref, self.ideal = time_usec, k, r, ref, ideal
        self._out = out

    def out(self) -> ControlOutput:
        """``control_step``'s output of the period (given, or ``control_output`` of ``r``)."""
        out = self._out
        if out is None:
            assert self.r is not None  # (one of them is: __init__)
            out = self._out = control_output(self.r, self.ref[3])
        return out

    def row(self, t_s: float, truth: StateSample) -> tuple[float, ...]:
        """The period's log row at ``t_s`` [s] with its true state ``truth``
        (``log_row_of_state`` of ``out()``; from ``r`` without it)."""
        if self.r is None:
            return setup.log_row_of_state(t_s, truth, self.ref, self.ideal, self.out())
        return setup.log_row_of_result(t_s, truth, self.ref, self.ideal, self.r)


class CompiledEstimate:
    """The offboard's reads during the mission with the period compiled: ``take`` answers
    the estimate ``answerable`` picks, or leaves the datagram to the Python path."""

    def __init__(self, side: setup.ControlSide, codec: MavCodec, omega_max_rad_s: float,
                 sendto: Callable[[Any, tuple[str, int]], object], addr: tuple[str, int]
                 ) -> None:
        ctrl: FlatnessController = side.controller
        self._side, self._codec, self._sendto, self._addr = side, codec, sendto, addr
        law, integ, dt, kp, kd, b, bl, d, w2_min, w2_max = ctrl.kernel_args()
        self._law, self._integ = law, integ
        self._iv = _layout_ints()
        fv = self._fv = np.zeros(N_FV)
        fv[F_DT], fv[F_KP:F_KP + 3], fv[F_KD:F_KD + 3] = dt, kp, kd
        fv[F_B], fv[F_BL], fv[F_D], fv[F_W2_MIN], fv[F_W2_MAX] = b, bl, d, w2_min, w2_max
        fv[F_SCALE] = 1.0 / omega_max_rad_s  # ActuatorEncoder's scale
        self._tx = lean_jit.template(ARMED_ACTUATOR_TAIL)
        self._tx_view = memoryview(self._tx.data)
        self._t0_us = 0
        self._answerable: Callable[[int], bool] | None = None
        self.taken = 0  # estimates answered compiled (the rest: the Python path)
        #: the reference window in use: (k0, k1, ``reference_rows``, its plain rows and ideal
        #: rows: ``side.rows``', ``side.ideal_rows``'); none yet
        self._window: tuple[int, int, np.ndarray, list[Any], list[Vec3]] = (
            0, 0, np.zeros((1, N_REF)), [], [])
        # compile (or load the cached kernel) now: an empty datagram
        estimate_period(np.frombuffer(b"", np.uint8), self._tx, self._iv, fv,
                        self._window[2], law, integ, 0, 0, 0, 0, 0, 0)
        truth_read(np.zeros(PERIOD_FRAMES.length, np.uint8), self._iv, fv)

    @staticmethod
    def usable_for(ctrl: FlatnessController) -> bool:
        """The controller's period is the compiled one (no attitude feedforward)."""
        return not ctrl.config.attitude_feedforward

    def start(self, t0_us: int, answerable: Callable[[int], bool]) -> None:
        """The mission's t = 0 [µs on the vehicle's clock] and the flight's rule: whether
        period k would be answered now."""
        self._t0_us, self._answerable = t0_us, answerable

    def stop(self) -> None:
        """The flight is over: every datagram the Python way again."""
        self._answerable = None

    def take(self, data: bytes) -> list[Any] | None:
        """The estimate of ``data`` answered (``[the period, the truth's messages behind
        it]``, what ``_accept`` gives for the datagram), or None: nothing done (not the
        estimate of a period to answer now, or not a valid one), the Python path decides.
        ``data`` came from the vehicle's address."""
        answerable = self._answerable
        n = len(data)
        if answerable is None or self._codec.check is not None or (
                n != _ODO.frame_len and n != PERIOD_FRAMES.length):
            return None
        t_us = int.from_bytes(data[_T_AT:_T_AT + 8], "little")
        side = self._side
        k = side.period_of(t_us, self._t0_us)
        if not answerable(k):
            return None
        fv = self._fv
        mav = self._codec.mav
        k0, k1, ref_rows, rows, ideal_rows = self._window
        if not k0 <= k < k1:  # the next window of the reference (every WINDOW_PERIODS)
            w = side.window_at(k)
            k0, k1, ref_rows, rows, ideal_rows = self._window = (
                w.k0, w.k1, reference_rows(w.samples), w.rows, cast("list[Vec3]", w.ideal_rows))
        rx = np.frombuffer(data, np.uint8)
        code = estimate_period(rx, self._tx, self._iv, fv, ref_rows, self._law, self._integ, n,
                               t_us, mav.seq, mav.srcSystem, mav.srcComponent, k - k0)
        if code == NOT_TAKEN:
            return None
        if code == ANSWER_PACKED:
            self._sendto(self._tx_view, self._addr)
            _stamp("E")
            mav.seq = (mav.seq + 1) & 0xFF
        r = tuple(fv[F_OUT:F_STATE].tolist())
        pos, _, _, psi = rows[k - k0]  # control_step's reference row (x, y, z, ψ)
        done = Answered(t_us, k, r, (*pos, psi), ideal_rows[k - k0])
        self.taken += 1
        if code == STEPPED:  # the Python path's frame (its encoder raises on such a control)
            scale = fv[F_SCALE]
            self._sendto(ARMED_ACTUATOR_TAIL.pack(mav, t_us, 0, r[0] * scale, r[1] * scale,
                                                  r[2] * scale, r[3] * scale), self._addr)
            _stamp("E")
        codec = self._codec
        if n == _ODO.frame_len:  # a lone estimate
            codec.count_whole(n)
            return [done]
        iv = self._iv
        if truth_read(rx, iv, fv):  # the truth behind it
            codec.count_whole(n, len(PERIOD_FRAMES.layouts))
            return [done, Odometry(int(iv[I_TRUTH_T]), MOCAP, True,
                                   _state_sample(fv[F_STATE:].tolist()),
                                   data[lean.SRC_SYSTEM_AT])]
        return [done, *codec.decode_after(data, _ODO.frame_len)]  # a truth not usable

"""The offboard's compiled lockstep period (``qfsitl.apps.offboard.compiled_period``) against
the Python path it replaces: for the same estimate datagrams, the same answer frames, the same
controller outputs and integrators (``control_step`` and ``ActuatorEncoder``), the same
``Odometry`` and codec counters; what is not the estimate to answer is left to the Python
path, nothing changed. In process, no sockets, nothing timed."""

from __future__ import annotations

import math
import random

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from qfsitl.apps.offboard.compiled_period import N_REF, CompiledEstimate, reference_rows
from qfsitl.compose import blocks as setup
from qfsitl.compose.blocks import WINDOW_PERIODS
from qfsitl.math.rotations import euler_to_quat, quat_to_euler
from qfsitl.mavlink import lean
from qfsitl.mavlink.codec import MavCodec
from qfsitl.mavlink.ids import DEFAULT_SYSID, OFFBOARD_COMPID
from qfsitl.mavlink.ports import LOOPBACK, vehicle_offboard_port
from qfsitl.mavlink.state_link import (
    MOCAP,
    ActuatorEncoder,
    Odometry,
    StateEncoder,
    StateSample,
    odometry_of,
    odometry_of_values,
)
from qfsitl.mission.loader import load_mission
from tests.sitl import MISSIONS
from tests.test_mavlink_lean import link, random_message

VEHICLE = (1, 1)
ADDR = (LOOPBACK, vehicle_offboard_port(0))  # the vehicle's, as the offboard sends
DT_US = 4000


def _side():
    side = setup.build_control_side(load_mission(MISSIONS / "steps.yaml"))
    side.controller.reset()
    return side


def _estimate(rng: random.Random, k: int, side) -> StateSample:
    """A state near period k's reference (the flight's estimates), in the paper's frames."""
    pos, vel, _, psi = side.rows[k]
    e = (rng.gauss(0, 0.05), rng.gauss(0, 0.05), psi + rng.gauss(0, 0.05))
    return StateSample(tuple(p + rng.gauss(0, 0.1) for p in pos),
                       tuple(v + rng.gauss(0, 0.1) for v in vel), euler_to_quat(*e),
                       tuple(rng.gauss(0, 0.3) for _ in range(3)))


class _Lane:
    """A ``CompiledEstimate`` on its own side, codec and captured sends."""

    def __init__(self, answerable=lambda k: True) -> None:
        self.side = _side()
        self.codec = MavCodec(DEFAULT_SYSID, OFFBOARD_COMPID)
        self.sent: list[bytes] = []
        est = self.side.controller.estimates
        self.lane = CompiledEstimate(self.side, self.codec, est.omega_max_rad_s,
                                     lambda data, addr: self.sent.append(bytes(data)), ADDR)
        self.lane.start(0, answerable)


def test_the_compiled_period_answers_as_the_python_path_bit_for_bit():
    """2 500 periods of Fig. 2 on noisy estimates: the answer's frame (sequence wrapping),
    the controller's output and integrators, the ``Odometry`` read and the counters."""
    rng = random.Random(2)
    py_side, jit = _side(), _Lane()
    py_codec = MavCodec(DEFAULT_SYSID, OFFBOARD_COMPID)
    py_codec.mav.seq = jit.codec.mav.seq = 250
    omega_max = py_side.controller.estimates.omega_max_rad_s
    answers = ActuatorEncoder(py_codec.mav, omega_max)
    vehicle = StateEncoder(mavlink.MAVLink(None, srcSystem=VEHICLE[0], srcComponent=VEHICLE[1]))
    for k in range(2500):
        t_s, est = k * DT_US * 1e-6, _estimate(rng, k, py_side)
        if k % 2:  # the period's datagram, as the vehicle sends it: the truth behind
            truth_state = _estimate(rng, k, py_side)
            data = vehicle.encode_period(t_s, est, truth_state, (0.1, 0.2, 9.8))
            msgs = py_codec.decode(data)  # the Python path's read of every frame
            odo, want_rest = odometry_of(msgs[0]), [odometry_of(msgs[2])]
        else:  # a lone estimate
            data = vehicle.encode_estimate(t_s, est)
            odo = odometry_of_values(py_codec.decode_whole(lean.ODOMETRY, data),
                                     data[lean.SRC_SYSTEM_AT])
            want_rest = []
        s = odo.state
        sent: list[bytes] = []

        def answer(omega, sent=sent, t_us=odo.time_usec) -> None:
            sent.append(answers.encode(t_us, omega, True))

        out, ref, ideal = setup.control_step(py_side, k, s.pos_m, s.vel_m_s,
                                             quat_to_euler(s.quat_wxyz), s.omega_body_rad_s,
                                             answer)
        got = jit.lane.take(data)
        assert got is not None and repr(got[1:]) == repr(want_rest)  # the truth, as read
        assert jit.sent[-1:] == sent
        done = got[0]
        assert (done.time_usec, done.k, done.ref, done.ideal) == (odo.time_usec, k, ref, ideal)
        assert repr(done.out()) == repr(out)  # built from the call's result (-0.0 and all)
        truth = _estimate(rng, k, py_side)  # the period's log row, from r as from out
        row = setup.log_row_of_state(k * DT_US * 1e-6, truth, ref, ideal, out)
        assert repr(done.row(k * DT_US * 1e-6, truth)) == repr(row)
        if k % 250 == 0:  # its telemetry (every topic wanted), the output built for it
            samples: list[list] = []
            for given in (out, done.out):
                got_samples: list = []
                samples.append(got_samples)
                py_side.publish(lambda *a, into=got_samples, **f: into.append((a, f)), 1.0, k,
                                ideal, given)
            assert len(samples[0]) == 3 and repr(samples[0]) == repr(samples[1])
        assert jit.codec.counters == py_codec.counters and jit.codec.mav.seq == py_codec.mav.seq
    c_py, c_jit = py_side.controller, jit.side.controller
    assert c_py.position.integrators.tolist() == c_jit.position.integrators.tolist()


def test_what_is_not_the_estimate_to_answer_is_left_to_the_python_path_untouched():
    """Damaged frames, the truth (MOCAP), another stamp's period, a state that cannot be
    flown on (NaN, inf, no unit quaternion), other ids, signed frames, a period the flight
    does not answer now: None, nothing sent, the controller and counters unchanged."""
    rng = random.Random(4)
    jit = _Lane(answerable=lambda k: k == 0)
    side = jit.side
    mav = mavlink.MAVLink(None, srcSystem=VEHICLE[0], srcComponent=VEHICLE[1])
    vehicle = StateEncoder(mav)
    good_state = _estimate(rng, 0, side)
    good = vehicle.encode_estimate(0.0, good_state)
    bad_crc = bytearray(good)
    bad_crc[-2] ^= 0x10
    truth = vehicle.encode_truth(0.0, good_state, (0.0, 0.0, 9.81))
    mocap = truth[-len(good):]  # the truth's ODOMETRY alone
    signed = link(True)
    signed.srcSystem = VEHICLE[0]
    period = vehicle.encode_period(0.0, good_state, good_state, (0.0, 0.0, 9.81))
    hil_end = len(good) + len(truth) - len(mocap)
    second_estimate = bytearray(period)  # behind the estimate: the truth's HIL, an estimate
    second_estimate[hil_end:] = good
    refused = [bytes(bad_crc), good[:-1], good + b"\0", good + good, b"", mocap, truth,
               period[:-1], period + b"\0", good + mocap + truth[:hil_end - len(good)],
               bytes(second_estimate), good + truth + mocap,
               vehicle.encode_estimate(DT_US * 1e-6, good_state),  # period 1: not now
               StateEncoder(signed).encode_estimate(0.0, good_state),
               random_message(lean.HIL_ACTUATOR_CONTROLS, rng)[0].pack(link(False))]
    for bad in (math.nan, math.inf, -math.inf):
        refused.append(vehicle.encode_estimate(0.0, good_state._replace(
            vel_m_s=(0.0, bad, 0.0))))
    refused.append(vehicle.encode_estimate(0.0, good_state._replace(
        quat_wxyz=(1.2, 0.0, 0.0, 0.0))))
    integ = side.controller.position.integrators.copy()
    counters = dict(jit.codec.counters)
    for data in refused:
        assert jit.lane.take(data) is None, data.hex()
        assert jit.sent == [] and jit.lane.taken == 0
        assert np.array_equal(side.controller.position.integrators, integ)
        assert jit.codec.counters == counters
    assert jit.lane.take(good) is not None and len(jit.sent) == 1
    got = jit.lane.take(period)  # the period's datagram: answered, its truth read behind
    assert got is not None and len(jit.sent) == 2 and len(got) == 2
    assert got[1].estimator_type == MOCAP and got[1].usable
    jit.lane.stop()
    assert jit.lane.take(good) is None  # after the flight: the Python path


def test_a_datagram_shorter_than_an_estimate_is_refused_before_any_read():
    """``estimate_period`` as plain Python (its ``py_func``: what ``NUMBA_DISABLE_JIT=1``
    runs, where a read past the buffer raises): an empty datagram (the constructor's warm-up
    call) and every cut of an estimate's frame are NOT_TAKEN, nothing read past them."""
    from qfsitl.apps.offboard import compiled_period as cp

    rng = random.Random(6)
    good = StateEncoder(mavlink.MAVLink(None, srcSystem=VEHICLE[0])).encode_estimate(
        0.0, _estimate(rng, 0, _side()))
    iv, fv = cp._layout_ints(), np.zeros(cp.N_FV)
    for n in range(len(good)):
        rx = np.frombuffer(good[:n], np.uint8)
        assert cp.estimate_period.py_func(rx, np.zeros(64, np.uint8), iv, fv,
                                          np.zeros((1, N_REF)), None, None, n, 0, 0, 0, 0,
                                          0) == cp.NOT_TAKEN


def test_reference_rows_hold_the_python_paths_rows_exactly():
    """The compiled call's reference (one array a window) is ``FlatSamples.rows``, value for
    value, in every window of the mission (the last one shorter)."""
    side = _side()
    for k in range(0, side.n_steps, WINDOW_PERIODS):
        w = side.window_at(k)
        arr = reference_rows(w.samples)
        assert arr.shape == (w.k1 - w.k0, N_REF) and arr.flags.c_contiguous
        for i, (pos, vel, acc, psi) in enumerate(w.rows):
            assert tuple(arr[i].tolist()) == (*pos, *vel, *acc, psi)


def test_the_truth_is_read_compiled_as_the_python_path_reads_it():
    """The truth behind an estimate the compiled call answers, on the same bytes as the
    Python path (``decode`` then ``odometry_of``): the vehicle's period datagrams read to the
    same ``Odometry`` and counters; behind the estimate damaged, cut, reordered, signed,
    two senders, random values (NaN, no unit quaternion: unusable), the estimate's type:
    the datagram refused (None: nothing answered, nothing counted) or, when answered, its
    truth read as the Python path reads it, compiled (``truth_read``) or not
    (``MavCodec.decode_after``: a truth that cannot be flown on)."""
    from tests.test_mavlink_lean import _truths

    rng = random.Random(5)
    jit = _Lane()
    vehicle = StateEncoder(mavlink.MAVLink(None, srcSystem=VEHICLE[0], srcComponent=VEHICLE[1]))
    side = jit.side
    flown = [vehicle.encode_period(k * DT_US * 1e-6, _estimate(rng, k, side),
                                   _estimate(rng, k, side), (0.1, -0.2, 9.8))
             for k in range(300)]
    lone = len(vehicle.encode_estimate(0.0, _estimate(rng, 0, side)))
    others = [flown[k][:lone] + data for k in range(100) for _, data in _truths(rng)]
    for k in range(20):  # whole frames, the truth not usable (NaN, no unit quaternion)
        s = _estimate(rng, k, side)
        bad = s._replace(vel_m_s=(0.0, math.nan, 0.0)) if k % 2 else s._replace(
            quat_wxyz=(1.2, 0.0, 0.0, 0.0))
        t_us = k * DT_US
        others.append(flown[k][:lone] + flown[k][lone:-lone]
                      + vehicle._odometry_frame(t_us, bad, MOCAP))
    read_compiled = answered = 0
    for i, data in enumerate(flown + others):
        py_codec = MavCodec(DEFAULT_SYSID, OFFBOARD_COMPID)
        msgs = py_codec.decode(data)
        want = [m if type(m) is Odometry else odometry_of(m) for m in msgs[1:]
                if m.get_type() == "ODOMETRY"]
        jit.codec.counters = dict.fromkeys(jit.codec.counters, 0)
        sent = len(jit.sent)
        got = jit.lane.take(data)
        if got is None:
            assert i >= len(flown), i  # every flown period is answered compiled
            assert not any(jit.codec.counters.values()) and len(jit.sent) == sent
            continue
        answered += 1
        rest = [m if type(m) is Odometry else odometry_of(m) for m in got[1:]
                if type(m) is Odometry or m.get_type() == "ODOMETRY"]
        read_compiled += any(type(m) is Odometry for m in got[1:])
        assert repr(rest) == repr(want), i
        assert jit.codec.counters == py_codec.counters, i
        if i < len(flown):
            assert type(got[1]) is Odometry and got[1].usable  # read compiled
            assert got[1].estimator_type == mavlink.MAV_ESTIMATOR_TYPE_MOCAP
    assert read_compiled >= len(flown)  # and the unusable truths the Python way:
    assert answered - read_compiled >= 20

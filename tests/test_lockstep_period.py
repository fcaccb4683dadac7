"""The vehicle's compiled lockstep period (``sim_vehicle.lockstep_period``) and its compiled
frame pieces (``qfsitl.mavlink.lean_jit``) against the Python path they replace: the same
frame test and values as ``lean`` (pymavlink's layouts), float32 bytes as ``struct``'s, and
one period — answer in, physics, measurement, estimate frame out — bit for bit the Python
path's ``Vehicle.advance``, ``measure`` and ``StateEncoder``. Anything that is not the answer
to fly is left to the Python path, nothing changed. In process, no sockets, nothing timed."""

from __future__ import annotations

import math
import random
import struct

import numpy as np
import pytest
from pymavlink.dialects.v10 import common as mavlink_v1
from pymavlink.dialects.v20 import common as mavlink

from qfsitl.compose.vehicle import VehicleSetup
from qfsitl.math.rotations import euler_to_quat, specific_force_body
from qfsitl.mavlink import lean, lean_jit
from qfsitl.mavlink.frames import Home
from qfsitl.mavlink.state_link import ActuatorEncoder, StateEncoder, StateSample
from qfsitl.mission.loader import load_mission
from sim_vehicle import lockstep_period as lp
from sim_vehicle.links.mavlink_link import ACTUATOR_RANGE
from tests.sitl import MISSIONS
from tests.test_mavlink_lean import link, random_message

N_SUB = 4  # Fig. 2: 250 Hz control, 1 kHz physics
OWNER = (1, 1)  # the offboard's system and component (the link's owner)
SYSID = 7  # the vehicle's


def _buffer(data: bytes) -> np.ndarray:
    """``data`` at the start of a receive buffer (recvfrom_into's)."""
    buf = np.zeros(65535, np.uint8)
    buf[:len(data)] = np.frombuffer(data, np.uint8)
    return buf


def _variants(frame: bytes, rng: random.Random) -> list[bytes]:
    """The frame and what a link may get instead: a bit flipped anywhere (bad CRC, length,
    id, flags), cut short, one byte more, two frames, empty."""
    out = [frame, frame[:-1], frame[:-3], frame + b"\0", frame + frame, b"", frame[:5]]
    for _ in range(8):
        bad = bytearray(frame)
        bad[rng.randrange(len(bad))] ^= 1 << rng.randrange(8)
        out.append(bytes(bad))
    return out


@pytest.mark.parametrize("layout", list(lean.LAYOUTS.values()), ids=lambda lay: lay.name)
def test_the_compiled_frame_test_and_values_are_leans(layout):
    """``whole_frame`` accepts exactly what ``lean.whole_frame_values`` accepts, for random
    frames of every lean id (NaN, inf, -0.0, zeros) and their damaged variants, signed
    frames, other ids' frames; the values read compiled are ``struct``'s."""
    rng = random.Random(7 + layout.msgid)
    spec = lean_jit.FrameSpec.of(layout)
    scratch = np.zeros(1, np.uint32)
    others = [lay for lay in lean.LAYOUTS.values() if lay is not layout]
    heartbeat = mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3)
    heartbeat_v1 = mavlink_v1.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(
        mavlink_v1.MAVLink(None))
    n_accepted = 0
    for _ in range(40):
        msg, _ = random_message(layout, rng)
        frames = [*_variants(msg.pack(link(False)), rng), msg.pack(link(True))]
        frames += [random_message(rng.choice(others), rng)[0].pack(link(False)),
                   heartbeat.pack(link(False)), heartbeat_v1]
        for data in frames:
            buf = _buffer(data)
            want = lean.whole_frame_values(layout, data)
            got = lean_jit.whole_frame(buf, len(data), spec.msgid, spec.size, spec.crc_extra)
            assert got == (want is not None), data.hex()
            if want is None:
                continue
            n_accepted += 1
            for value, code, at in zip(want, spec.value_codes, spec.value_offsets, strict=True):
                if code == "f":  # the same float64, bit for bit (NaN and -0.0 too)
                    got_f = lean_jit.get_f32(buf, lean.HEADER_LEN + at, scratch)
                    assert struct.pack("<d", got_f) == struct.pack("<d", value)
                elif code == "Q" and value < 2**63:
                    assert lean_jit.get_u64(buf, lean.HEADER_LEN + at) == value
    assert n_accepted >= 10  # the undamaged frames whose last payload byte is not zero


def test_put_f32_writes_structs_bytes_and_refuses_what_struct_cannot_pack():
    edge = [0.0, -0.0, 1.0, -1.5, math.nan, -math.nan, math.inf, -math.inf, 1e-45, 1e-46,
            -1e-40, 3.4028234663852886e38, 3.4028235677973366e38, 3.402823567797337e38,
            -3.4028235677973366e38, 1e39, -1e300, 1e300, 0.1, 2.0**-149, 5e-324]
    rng = random.Random(3)
    values = edge + [rng.uniform(-1e6, 1e6) for _ in range(300)] + [
        rng.choice([-1, 1]) * 10.0 ** rng.uniform(-50, 50) for _ in range(300)]
    scratch = np.zeros(1, np.uint32)
    buf = np.zeros(8, np.uint8)
    for x in values:
        try:
            want = struct.pack("<f", x)
        except OverflowError:
            want = None
        buf[:] = 0
        ok = lean_jit.put_f32(buf, 2, x, scratch)
        if want is None:
            assert not ok and not buf.any(), x
        else:
            assert ok and bytes(buf[2:6]) == want, x
    for v in [0, 1, 255, 256, 4000, 2**40 + 17, 2**63 - 1]:
        buf[:] = 0
        lean_jit.put_u64(buf, 0, v)
        assert bytes(buf) == struct.pack("<Q", v)


def _two_vehicles():
    setup = VehicleSetup.from_mission(load_mission(MISSIONS / "steps.yaml"))
    return setup.build_vehicle(), setup.build_vehicle()


class _Call:
    """``answer_period`` as ``CompiledAnswer.poll_one`` calls it, on ``vehicle``."""

    def __init__(self, vehicle, mav) -> None:
        self.veh, self.mav = vehicle, mav
        self.rx = np.zeros(65535, np.uint8)
        self.tx = lp.period_buffer()
        self.mocap, self.tv, self.tf = lp.truth_arrays(Home(), vehicle.params.gravity_m_s2)
        self.iv = lp._layout_ints()
        self.fv = np.zeros(lp.N_FV)
        self.fv[lp.F_ACT_LO], self.fv[lp.F_ACT_HI] = ACTUATOR_RANGE

    def __call__(self, data: bytes, sent_us: int, t_next_s: float, go: bool = True) -> int:
        veh, iv, fv = self.veh, self.iv, self.fv
        arr = veh.arrays()
        self.rx[:] = 0
        self.rx[:len(data)] = np.frombuffer(data, np.uint8)
        nz = veh.next_noise() if go else None
        iv[lp.I_N], iv[lp.I_OWNER_SYS], iv[lp.I_OWNER_COMP] = len(data), *OWNER
        iv[lp.I_SENT_US], iv[lp.I_N_SUB], iv[lp.I_NEXT] = sent_us, N_SUB, go
        iv[lp.I_NEXT_US], iv[lp.I_NOISE_ROW] = round(t_next_s * 1e6), -1 if nz is None else nz[1]
        iv[lp.I_SEQ], iv[lp.I_SYS], iv[lp.I_COMP] = (self.mav.seq, self.mav.srcSystem,
                                                     self.mav.srcComponent)
        fv[lp.F_OMEGA_MAX] = veh.params.omega_max_rad_s
        fv[lp.F_LO], fv[lp.F_HI], fv[lp.F_T0], fv[lp.F_DT] = (
            arr.omega_min_rad_s, arr.omega_max_rad_s, veh.t_s, arr.dt_s)
        code = lp.answer_period(self.rx, self.tx, iv, fv, lp._NO_NOISE if nz is None else nz[0],
                                arr.y, arr.cmd, arr.accel, arr.p, arr.wind, self.mocap,
                                self.tv, self.tf)
        if code != lp.NOT_TAKEN:
            veh.stepped(N_SUB, iv[lp.I_TOUCHED] != 0)
        if code == lp.ESTIMATE_PACKED:
            self.mav.seq = (self.mav.seq + lp.FRAMES_A_PERIOD) & 0xFF
            if nz is not None:
                veh.skip_noise()
        return code


def _python_period(veh, controls, estimator: StateEncoder, t_next_s: float):
    """The Python path of the same period: the link's and ``take_setpoint``'s speeds,
    ``Vehicle.advance``, ``measure``, the truth and its specific force as
    ``VehicleProcess._send_state`` builds them, ``StateEncoder.encode_period``."""
    k = veh.params.omega_max_rad_s
    omega = tuple(max(c, 0.0) * k for c in controls)
    veh.advance(omega, N_SUB)
    y = veh.y
    meas = veh.measure(y)
    est = StateSample(meas.pos_m, meas.vel_m_s, euler_to_quat(*meas.euler_rad),
                      meas.omega_body_rad_s)
    q = (y[6], y[7], y[8], y[9])
    force = specific_force_body(q, veh.accel_m_s2, veh.params.gravity_m_s2)
    truth = StateSample((y[0], y[1], y[2]), (y[3], y[4], y[5]), q, (y[10], y[11], y[12]))
    return omega, meas, est, force, estimator.encode_period(t_next_s, est, truth, force)


def test_one_compiled_period_is_the_python_paths_bit_for_bit():
    """Random answers (in range, -0.0, below zero, full speed), noisy sensors (Fig. 2), 3 000
    periods: the speeds flown, the state, the sensors' noise rows, the measurement, the
    estimate's frame (sequence wrapping) all equal."""
    rng = random.Random(11)
    py, jit = _two_vehicles()
    mav_py = mavlink.MAVLink(None, srcSystem=SYSID, srcComponent=1)
    mav_jit = mavlink.MAVLink(None, srcSystem=SYSID, srcComponent=1)
    mav_py.seq = mav_jit.seq = 200
    offboard = mavlink.MAVLink(None, srcSystem=OWNER[0], srcComponent=OWNER[1])
    answers = ActuatorEncoder(offboard, py.params.omega_max_rad_s)
    call = _Call(jit, mav_jit)
    encoder = StateEncoder(mav_py)
    dt = 0.004
    hover = py.params.hover_omega_rad_s / py.params.omega_max_rad_s
    lo = ACTUATOR_RANGE[0]  # below zero: flown as 0
    for k in range(3000):
        sent_us, t_next = round(dt * k * 1e6), dt * (k + 1)
        controls = [rng.choice([hover + rng.uniform(-0.02, 0.02),
                                min(hover * rng.uniform(0.5, 1.5), 1.0), lo * 0.9, 1.0, -0.0,
                                0.0]) for _ in range(4)]
        frame = answers.encode(sent_us, [c * py.params.omega_max_rad_s for c in controls],
                               True)
        wire = lean.whole_frame_values(lean.HIL_ACTUATOR_CONTROLS, frame)[2:6]  # as read
        omega, meas, _, force, want = _python_period(py, wire, encoder, t_next)
        assert call(frame, sent_us, t_next) == lp.ESTIMATE_PACKED
        assert tuple(call.fv[lp.F_CMD:lp.F_CMD + 4].tolist()) == omega
        assert jit.y == py.y and jit.arrays().cmd.tolist() == py.arrays().cmd.tolist()
        assert jit.t_s == py.t_s and jit.on_ground == py.on_ground
        assert jit.accel_m_s2 == py.accel_m_s2
        v = call.fv[lp.F_MEAS:].tolist()
        assert tuple(v[:12]) == (*meas.pos_m, *meas.vel_m_s, *meas.euler_rad,
                                 *meas.omega_body_rad_s)
        assert tuple(v[12:]) == euler_to_quat(*meas.euler_rad)
        assert tuple(call.tf[lp.TF_FORCE:lp.TF_FORCE + 3].tolist()) == force
        assert bytes(call.tx[:call.iv[lp.I_TX_LEN]]) == want
        assert mav_jit.seq == mav_py.seq


def test_the_period_without_the_next_estimate_only_flies():
    """The flight's last period (or a stop): the answer flown, no estimate packed."""
    py, jit = _two_vehicles()
    offboard = mavlink.MAVLink(None, srcSystem=OWNER[0], srcComponent=OWNER[1])
    k = py.params.omega_max_rad_s
    frame = ActuatorEncoder(offboard, k).encode(4000, (k * 0.5,) * 4, True)
    call = _Call(jit, mavlink.MAVLink(None, srcSystem=SYSID))
    before = bytes(call.tx)
    assert call(frame, 4000, 0.008, go=False) == lp.ADVANCED
    py.advance((0.5 * k,) * 4, N_SUB)
    assert jit.y == py.y and bytes(call.tx) == before


def test_what_is_not_the_answer_to_fly_is_left_to_the_python_path_untouched():
    """Bad CRC, wrong length, another id, signed, a stranger's ids, another period's stamp,
    not armed, a control NaN, infinite or out of range: NOT_TAKEN, the vehicle, the frame
    buffer and the noise as they were (the link then decodes, refuses and counts as
    always)."""
    _, veh = _two_vehicles()
    k = veh.params.omega_max_rad_s
    good = (0.5 * k,) * 4

    def answer(sysid=OWNER[0], compid=OWNER[1], stamp=4000, omega=good, armed=True,
               sign=False) -> bytes:
        mav = link(sign)
        mav.srcSystem, mav.srcComponent = sysid, compid
        return ActuatorEncoder(mav, k).encode(stamp, omega, armed)

    frame = answer()
    bad_crc = bytearray(frame)
    bad_crc[-1] ^= 0xFF
    rng = random.Random(5)
    refused = [bytes(bad_crc), frame[:-1], frame + b"\0", frame + frame, b"", answer(sign=True),
               answer(sysid=9), answer(compid=2), answer(stamp=0), answer(stamp=8000),
               answer(armed=False), *(answer(omega=(good[0], bad, good[2], good[3]))
                                      for bad in (math.nan, math.inf, -math.inf, -0.01 * k,
                                                  1.01 * k)),
               mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(link(False)),
               random_message(lean.ODOMETRY, rng)[0].pack(link(False))]
    call = _Call(veh, mavlink.MAVLink(None, srcSystem=SYSID))
    for data in refused:
        y, tx = veh.y, bytes(call.tx)
        noise = veh.next_noise()
        assert call(data, 4000, 0.008) == lp.NOT_TAKEN, data.hex()
        assert veh.y == y and bytes(call.tx) == tx and veh.next_noise()[1] == noise[1]
    assert call(frame, 4000, 0.008) == lp.ESTIMATE_PACKED  # the same call takes the answer


def _random_truth(rng: random.Random) -> tuple[np.ndarray, tuple[float, float, float]]:
    """A state array and specific force [m/s²] as the flight gives them, with the edges of
    the integer fields: halves of a cm/s or mG (rounded to even), speeds that saturate, a
    force and velocity of zero (HIL_STATE_QUATERNION's payload then truncated)."""
    kind = rng.randrange(4)
    y = np.zeros(17)
    y[0:3] = [rng.uniform(-1e3, 1e3) for _ in range(3)]
    if kind == 0:
        y[3:6] = [(rng.randrange(-4000, 4000) + 0.5) / 100.0 for _ in range(3)]
    elif kind == 1:
        y[3:6] = [rng.uniform(-500.0, 500.0) for _ in range(3)]  # beyond int16 cm/s
    elif kind == 2:
        y[3:6] = [rng.uniform(-5.0, 5.0) for _ in range(3)]
    q = np.array([rng.gauss(0, 1) for _ in range(4)])
    y[6:10] = q / np.linalg.norm(q)
    y[10:13] = [rng.uniform(-3.0, 3.0) for _ in range(3)]
    g = 9.80665 / 1000.0  # one mG [m/s²]
    force = ((0.0, 0.0, 0.0) if kind == 3 else
             ((rng.randrange(-2000, 2000) + 0.5) * g, rng.uniform(-20, 20), rng.uniform(-20, 20)))
    return y, force


def test_the_truths_datagram_is_state_encoders_bit_for_bit():
    """``truth_frames`` against ``StateEncoder.encode_truth`` (HIL_STATE_QUATERNION's
    quantization and truncation, ODOMETRY MOCAP), 3 000 states at two homes, the sequence
    wrapping; a state with NaN or inf is left to the Python path (0)."""
    rng = random.Random(21)
    tx = np.zeros(600, np.uint8)
    mocap = lean_jit.template(lp.TRUTH_TAIL)
    tv, tf = lp._truth_ints(), np.zeros(lp.N_TF)
    for home in (Home(), Home(-33.9, 151.2, 12.5)):
        mav_py = mavlink.MAVLink(None, srcSystem=SYSID, srcComponent=1)
        mav_py.seq = seq = 254
        encoder = StateEncoder(mav_py, home)
        tf[lp.TF_LAT0], tf[lp.TF_LON0], tf[lp.TF_ALT0] = (home.lat_deg, home.lon_deg,
                                                          home.alt_amsl_m)
        for k in range(1500):
            y, force = _random_truth(rng)
            s = y.tolist()
            truth = StateSample((s[0], s[1], s[2]), (s[3], s[4], s[5]), (s[6], s[7], s[8], s[9]),
                                (s[10], s[11], s[12]))
            t = k * 0.004
            want = encoder.encode_truth(t, truth, force)
            tv[lp.T_US], tv[lp.T_SEQ], tv[lp.T_SYS], tv[lp.T_COMP] = round(t * 1e6), seq, SYSID, 1
            tf[lp.TF_FORCE:lp.TF_FORCE + 3] = force
            n = lp.truth_frames(tx, mocap, tv, tf, y)
            assert bytes(tx[:n]) == want, k
            seq = (seq + 2) & 0xFF
            assert seq == mav_py.seq
    for bad in (math.nan, math.inf):
        y, force = _random_truth(rng)
        y[4] = bad
        assert lp.truth_frames(tx, mocap, tv, tf, y) == 0
        y[4] = 0.0
        tf[lp.TF_FORCE] = bad
        assert lp.truth_frames(tx, mocap, tv, tf, y) == 0

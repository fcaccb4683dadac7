"""The contract between the vehicle process and its links (``sim_vehicle.links.contract``):
a link decodes and checks, then hands its ``VehiclePort`` typed commands; it works against
any port (here a recording fake, no process, no flight stack). The process applies the
lockstep's stamp rules (``sim_vehicle.intake``); the one lockstep wait
(``sim_vehicle.lockstep``) gives up only after its timeout."""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import common as mavlink

from qfsitl.mavlink import signing
from qfsitl.mavlink.codec import MavCodec
from qfsitl.mavlink.frames import DEFAULT_HOME, quat_ned_frd_to_nwu_flu, rates_frd_to_flu
from qfsitl.mavlink.ids import DEFAULT_SYSID, OFFBOARD_COMPID
from qfsitl.mavlink.ports import (
    LOOPBACK,
    gcs_port,
    offboard_port,
    vehicle_gcs_port,
    vehicle_offboard_port,
)
from sim_vehicle.flightstack.pilot import ExternalCommand
from sim_vehicle.intake import Verdict, take_answer, take_setpoint
from sim_vehicle.links.contract import (
    AttitudeCommand,
    Command,
    Link,
    Reply,
    RotorCommand,
    SigningCommand,
)
from sim_vehicle.links.gcs import GcsLink
from sim_vehicle.links.offboard import OffboardLink
from sim_vehicle.lockstep import Lockstep
from sim_vehicle.params import load_params
from tests.sitl import free_instance

M = mavlink
ADDR = (LOOPBACK, 40011)  # the sender's address (an ephemeral port)
ARMED = M.MAV_MODE_FLAG_SAFETY_ARMED


class RecordingPort:
    """A ``VehiclePort`` that records what a link hands it (and takes every command)."""

    sysid = 1

    def __init__(self) -> None:
        self.accepted: list[Command] = []
        self.refused: list[str] = []
        self.served: list[str] = []

    def accept(self, command: Command) -> bool:
        self.accepted.append(command)
        return True

    def refuse(self, why: str) -> None:
        self.refused.append(why)

    def service(self, msg: object, reply: Reply, origin: Link) -> bool:
        self.served.append(msg.get_type())
        reply([])
        return msg.get_type() == "COMMAND_LONG"


@pytest.fixture
def port_and_link():
    port = RecordingPort()
    n = free_instance()
    link = OffboardLink(port, vehicle_offboard_port(n), offboard_port(n), DEFAULT_HOME)
    yield port, link
    link.close()


def _frame(msg) -> bytes:
    return MavCodec(DEFAULT_SYSID, OFFBOARD_COMPID).pack(msg)


def test_a_link_hands_its_port_checked_commands_in_the_papers_frames(port_and_link) -> None:
    port, link = port_and_link
    controls = [0.25, 0.5, 0.75, -1e-4] + [0.0] * 12  # a hair below 0 is 0
    link.take(_frame(M.MAVLink_hil_actuator_controls_message(8000, controls, ARMED, 0)), ADDR)
    q_ned = (0.9238795, 0.0, 0.0, 0.3826834)  # 45° yaw, NED/FRD
    link.take(_frame(M.MAVLink_set_attitude_target_message(
        8, 1, 1, 0, list(q_ned), 0.1, 0.2, 0.3, 0.4)), ADDR)
    rotor, attitude = port.accepted
    assert rotor == RotorCommand(8000, 1, (0.25, 0.5, 0.75, 0.0), True)
    assert isinstance(attitude, AttitudeCommand)
    assert (attitude.stamp, attitude.unit_us) == (8, 1000)
    n = math.sqrt(sum(x * x for x in q_ned))
    assert attitude.q_ref == pytest.approx(quat_ned_frd_to_nwu_flu(
        tuple(x / n for x in q_ned)))
    assert attitude.body_rates_flu_rad_s == pytest.approx(rates_frd_to_flu((0.1, 0.2, 0.3)))
    assert attitude.thrust == pytest.approx(0.4)
    assert link.commands == 2 and port.refused == []


def test_an_ignored_field_is_none_the_command_in_force_keeps_it(port_and_link) -> None:
    port, link = port_and_link
    from qfsitl.mavlink.state_link import IGNORE_ATTITUDE, IGNORE_THRUST
    link.take(_frame(M.MAVLink_set_attitude_target_message(
        8, 1, 1, IGNORE_ATTITUDE | IGNORE_THRUST, [math.nan] * 4, 0, 0, 0, math.nan)), ADDR)
    (cmd,) = port.accepted
    assert cmd.q_ref is None and cmd.thrust is None


@pytest.mark.parametrize("msg", [
    M.MAVLink_hil_actuator_controls_message(0, [math.nan] + [0.5] * 15, ARMED, 0),
    M.MAVLink_hil_actuator_controls_message(0, [1.5] + [0.5] * 15, ARMED, 0),
    M.MAVLink_set_attitude_target_message(0, 1, 1, 0, [2.0, 0, 0, 0], 0, 0, 0, 0.5),
    M.MAVLink_set_attitude_target_message(0, 1, 1, 0, [1.0, 0, 0, 0], math.inf, 0, 0, 0.5),
    M.MAVLink_set_attitude_target_message(0, 1, 1, 0, [1.0, 0, 0, 0], 0, 0, 0, 1.5),
    # a start no signer can go on from: its six bytes would wrap (a fuzz found it: the
    # vehicle's own stamp passed 2**48 - 1 after a SETUP_SIGNING at the top)
    M.MAVLink_setup_signing_message(1, 1, list(range(32)), signing.MAX_TIMESTAMP),
    M.MAVLink_setup_signing_message(1, 1, list(range(32)), signing.MAX_START_TIMESTAMP + 1),
])
def test_bad_values_are_refused_by_the_link_and_never_reach_the_process(
        port_and_link, msg) -> None:
    port, link = port_and_link
    link.take(_frame(msg), ADDR)
    assert port.accepted == [] and len(port.refused) == 1 and link.commands == 0


def test_setup_signing_is_a_command_and_services_go_through_the_port(port_and_link) -> None:
    port, link = port_and_link
    key = bytes(range(32))
    link.take(_frame(M.MAVLink_setup_signing_message(1, 1, list(key), 5)), ADDR)
    link.take(_frame(M.MAVLink_setup_signing_message(1, 1, [0] * 32, 0)), ADDR)
    assert port.accepted == [SigningCommand(key, 5), SigningCommand(None)]
    link.take(_frame(M.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)), ADDR)
    link.take(_frame(M.MAVLink_param_request_list_message(1, 1)), ADDR)
    assert port.served == ["COMMAND_LONG", "PARAM_REQUEST_LIST"]
    assert link.ignored == 1  # the port took no service for the second


def test_the_ground_station_link_needs_only_a_port_too() -> None:
    port = RecordingPort()
    n = free_instance()
    link = GcsLink(port, vehicle_gcs_port(n), [(LOOPBACK, gcs_port(n))])
    try:
        link.take(_frame(M.MAVLink_hil_actuator_controls_message(
            4000, [0.5] * 16, ARMED, 0)), ADDR)
        assert port.accepted == [RotorCommand(4000, 1, (0.5,) * 4, True)]
    finally:
        link.close()


# --- the process's side: the lockstep's stamp rules ------------------------------------------

PARAMS = load_params()


def _rotor(stamp_us: int, level: float = 0.5) -> RotorCommand:
    return RotorCommand(stamp_us, 1, (level,) * 4, True)


def test_a_setpoint_from_the_future_or_older_than_the_one_in_force_is_not_taken() -> None:
    ext = ExternalCommand()
    assert take_setpoint(ext, _rotor(12000), 8000, PARAMS) is Verdict.FUTURE
    assert ext.kind == "" and ext.answered_us == -1
    assert take_setpoint(ext, _rotor(4000), 8000, PARAMS) is Verdict.TAKEN  # late: no release
    assert ext.answered_us == -1 and ext.omega_rad_s == (0.5 * PARAMS.omega_max_rad_s,) * 4
    assert take_setpoint(ext, _rotor(8000, 0.6), 8000, PARAMS) is Verdict.TAKEN  # the answer
    assert ext.answered_us == 8000 and ext.stamp_us == 8000
    assert take_setpoint(ext, _rotor(4000, 0.9), 8000, PARAMS) is Verdict.STALE
    assert ext.omega_rad_s == (0.6 * PARAMS.omega_max_rad_s,) * 4


def test_the_compiled_answers_intake_is_what_take_setpoint_does_with_the_answer() -> None:
    """``take_answer`` (the compiled period's answer, its speeds known) leaves the command in
    force as ``take_setpoint`` leaves it for the same armed answer to the state sent last,
    after no command, a late one, an attitude target or an answer of the period before."""
    k = PARAMS.omega_max_rad_s
    before: list[tuple[RotorCommand | AttitudeCommand, int]] = [
        (_rotor(4000, 0.2), 4000), (_rotor(0, 0.3), 4000),
        (AttitudeCommand(4, 1000, (1.0, 0.0, 0.0, 0.0), (0.1, 0.0, 0.0), 0.4), 4000)]
    for earlier in [None, *before]:
        for controls in [(0.5, 0.25, 1.0, 0.0), (-0.0, 0.1, 0.2, 0.3)]:
            a, b = ExternalCommand(u1_n=1.5), ExternalCommand(u1_n=1.5)
            if earlier is not None:
                for ext in (a, b):
                    assert take_setpoint(ext, earlier[0], earlier[1], PARAMS) is Verdict.TAKEN
            sent_us = 8000
            take_answer(a, (controls[0] * k, controls[1] * k, controls[2] * k,
                            controls[3] * k), sent_us)
            answer = RotorCommand(sent_us, 1, controls, True)
            assert take_setpoint(b, answer, sent_us, PARAMS) is Verdict.TAKEN
            assert repr(vars(a)) == repr(vars(b)) and a.answered_us == sent_us


def test_the_compiled_answers_count_is_the_links_read_of_it() -> None:
    """``OffboardLink.answer_taken`` counts the lockstep's answer (whose checks and intake
    were compiled) as ``take`` counts and hears the same frame from the link's owner."""
    frame = _frame(M.MAVLink_hil_actuator_controls_message(4000, [0.5] * 16, ARMED, 0))
    a_port, b_port = RecordingPort(), RecordingPort()
    n, m = free_instance(), free_instance() + 1
    a = OffboardLink(a_port, vehicle_offboard_port(n), offboard_port(n), DEFAULT_HOME)
    b = OffboardLink(b_port, vehicle_offboard_port(m), offboard_port(m), DEFAULT_HOME)
    try:
        for link in (a, b):
            link.take(frame, ADDR)  # the owner claims the link
        a.answer_taken(len(frame), 12.5)
        b.owner._last_heard_s = -1.0
        b.take(frame, ADDR)
        assert len(b_port.accepted) == 2 and a.owner.owner == b.owner.owner
        assert a.counters() == b.counters() and a.codec.counters == b.codec.counters
        assert a.owner._last_heard_s == 12.5 and b.owner._last_heard_s > 0.0
    finally:
        a.close()
        b.close()


def test_an_attitude_setpoint_keeps_what_it_leaves_out_and_scales_thrust() -> None:
    ext = ExternalCommand(u1_n=1.5)
    q = (0.0, 0.0, 0.0, 1.0)
    cmd = AttitudeCommand(8, 1000, None, (0.1, 0.2, 0.3), None)
    assert take_setpoint(ext, cmd, 8000, PARAMS) is Verdict.TAKEN
    assert (ext.kind, ext.u1_n, ext.q_ref, ext.answered_us) == ("attitude", 1.5,
                                                                (1.0, 0.0, 0.0, 0.0), 8000)
    assert take_setpoint(ext, AttitudeCommand(8, 1000, q, (0, 0, 0), 0.5), 8999, PARAMS) \
        is Verdict.TAKEN  # to the millisecond: still the answer to the state of 8.999 ms
    assert ext.q_ref == q and ext.u1_n == pytest.approx(0.5 * PARAMS.u1_max_n)


# --- the one lockstep wait -------------------------------------------------------------------


def test_the_wait_returns_when_answered_and_asks_again_meanwhile() -> None:
    polls: list[float] = []
    resends: list[int] = []
    rule = Lockstep(timeout_s=math.inf, resend_s=0.0)
    ok = rule.wait(lambda: len(polls) >= 3, polls.append, lambda: False,
                   lambda: resends.append(1))
    assert ok and len(polls) == 3 and len(resends) == 3


def test_the_wait_gives_up_only_after_its_timeout_and_a_stop_ends_it() -> None:
    polls: list[float] = []
    assert Lockstep(timeout_s=0.0).wait(lambda: False, polls.append, lambda: False) is False
    assert polls == []  # no time left: a timeout at once, nothing polled
    stop = iter([False, True])
    assert Lockstep(timeout_s=math.inf).wait(lambda: False, polls.append,
                                             lambda: next(stop)) is True
    assert len(polls) == 1
    capped: list[float] = []
    Lockstep(timeout_s=math.inf, max_poll_s=0.1).wait(
        lambda: bool(capped), capped.append, lambda: False)
    assert capped == [0.1]  # one poll, no longer than max_poll_s (a stop flag is seen)


def test_the_answers_fast_read_hands_the_port_what_the_decoded_message_would():
    """The offboard link reads the lockstep's answer (a whole unsigned HIL_ACTUATOR_CONTROLS
    frame) without a message object; fed the same datagrams — good, NaN, out of range,
    unarmed (a truncated frame), a stranger's — its port gets what the general decode and
    dispatch (``MavlinkLink.take``) hand a twin link's, counters included."""
    from qfsitl.mavlink import lean
    from sim_vehicle.links.mavlink_link import MavlinkLink

    stranger = MavCodec(DEFAULT_SYSID + 5, OFFBOARD_COMPID)
    datagrams = [
        (_frame(M.MAVLink_hil_actuator_controls_message(4000, [0.5, 0.25, 1.0, 0.0] + [0.0] * 12,
                                                        ARMED, 0)), ADDR),
        (_frame(M.MAVLink_hil_actuator_controls_message(8000, [math.nan] + [0.5] * 15, ARMED,
                                                        0)), ADDR),
        (_frame(M.MAVLink_hil_actuator_controls_message(8000, [1.5, 0.5, 0.5, 0.5] + [0.0] * 12,
                                                        ARMED, 0)), ADDR),
        (_frame(M.MAVLink_hil_actuator_controls_message(12000, [0.3] * 4 + [0.0] * 12, 0, 0)),
         ADDR),
        (stranger.pack(M.MAVLink_hil_actuator_controls_message(16000, [0.7] * 16, ARMED, 0)),
         (LOOPBACK, 40012)),
        (_frame(M.MAVLink_hil_actuator_controls_message(20000, [-0.0, 0.1, 0.2, 0.3]
                                                        + [0.0] * 12, ARMED, 0)), ADDR),
    ]
    fast, general = RecordingPort(), RecordingPort()
    n, m = free_instance(), free_instance() + 1
    a = OffboardLink(fast, vehicle_offboard_port(n), offboard_port(n), DEFAULT_HOME)
    b = OffboardLink(general, vehicle_offboard_port(m), offboard_port(m), DEFAULT_HOME)
    try:
        read_whole = 0
        for data, addr in datagrams:
            whole = lean.whole_frame_values(lean.HIL_ACTUATOR_CONTROLS, data) is not None
            read_whole += whole
            a.take(data, addr)
            MavlinkLink.take(b, data, addr)
        assert read_whole == 5  # every armed frame was whole (the unarmed one truncated)
        assert repr(fast.accepted) == repr(general.accepted) and len(fast.accepted) == 3
        assert fast.refused == general.refused and len(fast.refused) == 3
        assert a.counters() == b.counters()
        assert a.codec.counters == b.codec.counters
    finally:
        a.close()
        b.close()

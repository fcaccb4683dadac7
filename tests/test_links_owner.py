"""Links have owners (in process, no vehicle loop): the offboard link obeys the system that
established it, the ground-station stream goes to every ground station and is never stolen,
a silent ground station expires, and lockstep is released only by an answer to the state
sent last."""

from __future__ import annotations

import math
import socket

import pytest
from pymavlink.dialects.v20 import common as mavlink

from qfsitl.compose.vehicle import VehicleSetup
from qfsitl.mavlink.codec import MavCodec
from qfsitl.mavlink.ids import DEFAULT_SYSID, GCS_SYSID, OFFBOARD_COMPID
from qfsitl.mavlink.ports import GCS_PORT, LOOPBACK
from qfsitl.mavlink.px4_modes import AutoSubMode, MainMode
from sim_vehicle.links.owner import GroundStations, LinkOwner, Peer
from sim_vehicle.process import VehicleOptions
from tests.sitl import QuietTelemetry, free_instance

M = mavlink
OWNER = (LOOPBACK, 40001)
STRANGER_ADDR = (LOOPBACK, 40002)
OWNER_IDS = (DEFAULT_SYSID, OFFBOARD_COMPID)  # the offboard app's
ARMED = M.MAV_MODE_FLAG_SAFETY_ARMED


@pytest.fixture
def proc():
    p = VehicleSetup().build_process(VehicleOptions(instance=free_instance()), QuietTelemetry())
    p.sent_us = 8000  # the state of t = 8 ms went out last
    yield p
    for link in p.links:
        link.close()


def _decoded(msg, ids: tuple[int, int] = OWNER_IDS):
    """``msg`` as the vehicle's codec decodes it from a sender with these ids."""
    frame = MavCodec(*ids).pack(msg)
    (m,) = MavCodec(GCS_SYSID).decode(frame)
    return m


def _actuators(t_us: int, level: float = 0.5):
    return M.MAVLink_hil_actuator_controls_message(t_us, [level] * 4 + [0.0] * 12, ARMED, 0)


def _attitude(t_ms: int, thrust: float = 0.5):
    return M.MAVLink_set_attitude_target_message(t_ms, 1, 1, 7, [1.0, 0.0, 0.0, 0.0], 0, 0, 0,
                                                 thrust)


# --- the pure rules ----------------------------------------------------------------------------


def test_the_first_sender_owns_the_link_until_it_is_silent() -> None:
    o = LinkOwner(release_s=2.5)
    a, b = Peer(1, 191, OWNER), Peer(1, 191, STRANGER_ADDR)
    assert o.admit(a, 0.0) and o.admit(a, 2.0)
    assert not o.admit(b, 4.0)  # same ids, another address: a stranger
    assert not o.admit(Peer(2, 191, OWNER), 4.1)  # same address, another system
    assert o.strangers == 2 and o.owner == a
    assert o.admit(b, 2.0 + 2.5)  # a silent for 2.5 s: the link is free again
    assert not o.admit(a, 5.0) and o.claims == 2


def test_ground_stations_configured_stay_heard_expire_and_the_list_is_bounded() -> None:
    g = GroundStations([(LOOPBACK, GCS_PORT)], timeout_s=5.0, max_heard=2)
    g.heartbeat((LOOPBACK, 1001), 0.0)
    g.heartbeat((LOOPBACK, 1002), 1.0)
    g.heartbeat((LOOPBACK, 1003), 1.0)  # full: turned away, nobody replaced
    assert g.addresses() == [(LOOPBACK, GCS_PORT), (LOOPBACK, 1001), (LOOPBACK, 1002)]
    assert g.turned_away == 1
    g.heartbeat((LOOPBACK, 1002), 4.0)
    g.prune(5.0)  # 1001 silent for 5 s; 1002 heard 1 s ago
    assert g.addresses() == [(LOOPBACK, GCS_PORT), (LOOPBACK, 1002)] and g.expired == 1
    g.prune(1000.0)  # the configured one never expires
    assert g.addresses() == [(LOOPBACK, GCS_PORT)]


# --- the offboard link: a stranger's valid setpoints and commands --------------------------------


def test_a_strangers_valid_setpoints_and_commands_are_refused_and_counted(proc) -> None:
    link, ext, c = proc.offboard, proc.flight.pilot.external, proc.flight.commander
    link.dispatch(_decoded(_actuators(8000, 0.5)), OWNER)  # the offboard establishes the link
    assert ext.omega_rad_s[0] > 0.0 and ext.answered_us == 8000
    before = (ext.omega_rad_s, ext.kind, c.custom_mode, c.armed)
    stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    stranger.bind((LOOPBACK, 0))
    stranger.settimeout(2.0)
    addr = stranger.getsockname()
    try:
        proc.sent_us = 12000
        for ids in (OWNER_IDS, (66, 1)):  # even with the owner's ids, from elsewhere
            link.dispatch(_decoded(_actuators(12000, 0.9), ids), addr)
            link.dispatch(_decoded(_attitude(12, 0.9), ids), addr)
            land = M.MAVLink_command_long_message(1, 1, M.MAV_CMD_DO_SET_MODE, 0, 1.0,
                                                  float(MainMode.AUTO),
                                                  float(AutoSubMode.LAND), 0, 0, 0, 0)
            link.dispatch(_decoded(land, ids), addr)
            ack = MavCodec(GCS_SYSID).decode(stranger.recv(65535))[0]
            assert (ack.get_type(), ack.command, ack.result) == (
                "COMMAND_ACK", M.MAV_CMD_DO_SET_MODE, M.MAV_RESULT_DENIED)
            assert (ack.target_system, ack.target_component) == ids
            link.dispatch(_decoded(M.MAVLink_param_set_message(1, 1, b"COM_OF_LOSS_T", 9.0,
                                                               9), ids), addr)
    finally:
        stranger.close()
    assert (ext.omega_rad_s, ext.kind, c.custom_mode, c.armed) == before
    assert ext.answered_us == 8000  # nothing released
    assert proc.flight.params.get("COM_OF_LOSS_T") != 9.0
    assert proc.counters["refused_commands"] == 8
    assert link.counters()["stranger_messages"] == 8 and link.counters()["owner_claims"] == 1
    link.dispatch(_decoded(_actuators(12000, 0.7)), OWNER)  # the owner still flies it
    assert ext.answered_us == 12000 and ext.omega_rad_s != before[0]


# --- lockstep: only an answer to the state sent releases the period ---------------------------


@pytest.mark.parametrize("kind", ["actuators", "attitude"])
def test_a_future_or_forged_time_stamp_releases_nothing(proc, kind: str) -> None:
    link, ext = proc.offboard, proc.flight.pilot.external
    msg = _actuators if kind == "actuators" else (lambda t_us: _attitude(t_us // 1000))
    for t_us in (12000, 2**40, 4_000_000_000_000):  # later than the state sent: refused
        if kind == "attitude" and t_us // 1000 >= 2**32:
            continue
        link.dispatch(_decoded(msg(t_us)), OWNER)
        assert not proc._answered(8000) and ext.kind == ""
    refused = proc.counters["refused_commands"]
    assert refused >= 2
    link.dispatch(_decoded(msg(4000)), OWNER)  # an earlier state's stamp: taken, no release
    assert ext.kind == kind and not proc._answered(8000)
    assert proc.counters["refused_commands"] == refused
    link.dispatch(_decoded(msg(8000)), OWNER)  # the answer to the state sent
    assert proc._answered(8000)
    assert proc.counters["stale_commands"] == 0
    link.dispatch(_decoded(msg(4000)), OWNER)  # a late duplicate does not take it back
    assert proc._answered(8000)
    assert proc.counters["refused_commands"] == refused


@pytest.mark.parametrize("kind", ["actuators", "attitude"])
def test_a_command_older_than_the_one_in_force_is_stale_a_copy_changes_nothing(
        proc, kind: str) -> None:
    """Duplicated, reordered or delayed on the way, a late copy of answer k must not replace
    answer k + 1: dropped and counted. A copy of the command in force is the same command."""
    link, ext = proc.offboard, proc.flight.pilot.external
    if kind == "actuators":
        def msg(t_us: int, level: float):
            return _actuators(t_us, level)
        def level() -> float:
            return ext.omega_rad_s[0]
    else:
        def msg(t_us: int, level: float):
            return _attitude(t_us // 1000, level)
        def level() -> float:
            return ext.u1_n
    link.dispatch(_decoded(msg(4000, 0.3)), OWNER)  # answer to an earlier state, in force
    in_force = level()
    link.dispatch(_decoded(msg(8000, 0.6)), OWNER)  # the answer to the state sent
    assert proc._answered(8000) and level() != in_force
    in_force, commands = level(), link.commands
    link.dispatch(_decoded(msg(4000, 0.9)), OWNER)  # older than the one in force: stale
    assert level() == in_force and proc.counters["stale_commands"] == 1
    assert link.commands == commands  # not taken
    link.dispatch(_decoded(msg(8000, 0.6)), OWNER)  # a copy of the one in force (a resend)
    assert level() == in_force and proc.counters["stale_commands"] == 1
    assert proc.counters["refused_commands"] == 0  # nor refused: not bad input, only late
    link.dispatch(_decoded(msg(4000, math.nan)), OWNER)  # bad and late: refused as bad
    assert proc.counters["refused_commands"] == 1 and proc.counters["stale_commands"] == 1

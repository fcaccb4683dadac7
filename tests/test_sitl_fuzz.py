"""Fuzz: 100,000 random and damaged datagrams at every port of a SITL flying Fig. 2.

``qfsitl vehicle --lockstep`` flies missions/steps.yaml with ``qfsitl offboard --check``;
meanwhile this test sends seeded junk (``tests.fuzzing.fuzz_plan``) to the vehicle's offboard
port (``vehicle_offboard_port(N)``), its ground-station port (``vehicle_gcs_port(N)``) and
the offboard's own port (``offboard_port(N)``):
random bytes, valid frames with flipped bits, truncated
frames, valid frames of unknown message ids, MAVLink 1 and 2 HIL_ACTUATOR_CONTROLS with NaN,
infinite or out-of-range controls and plausible time stamps, SET_ATTITUDE_TARGET with a NaN
quaternion (or bad thrust, bad rates), junk around valid frames, several frames per datagram,
and harmless valid requests (an unknown command, a request for an unknown parameter, ...).

No fuzz datagram carries a command the vehicle should fly: every decodable message is
classified before it is sent (``_classify``), so a valid in-range command can never slip in
(not even by a CRC collision of a mutation): it would be flown, and the flight would differ.

Two sockets send: A is bound at the ground station's port ``gcs_port(N)`` and so receives the
vehicle's ground-station link (STATUSTEXT "Refused ...", SYS_STATUS); B, an ephemeral port,
sends only undecodable junk to the ground-station port and must never hear from the vehicle
(junk does not redirect the ground-station link).

On the offboard link A is a stranger: everything it sends is refused there, unread (the link
belongs to the offboard); the offboard reads nothing that does not come from its vehicle.
(The handlers behind the offboard link get every message id in process, from the owner:
tests/test_any_input.py.)

What must hold: the vehicle survives and exits cleanly on SIGTERM; every datagram is
counted, its codec counters equal those of the same datagrams decoded here (the codec resets
per datagram, so decoding is deterministic), no datagram dropped by the kernel (the sender
waits while the vehicle's receive queues are long); every bad command is refused and
counted, and reported; the flight is the in-process one: Fig. 2 tolerances hold and the
metrics equal ``qfsitl simulate``'s to float32 rounding (as tests/test_sitl_lockstep.py), so
no bad command released a lockstep period or changed a rotor speed.

The datagrams to the offboard's own port go first (each port's in the plan's order): the
offboard counts what reaches it only while it flies, and the test checks that its share was
all sent while the vehicle still flew.

The fuzzed flight is one module-scoped fixture (``fuzzed``; ``predicted`` decodes the same
datagrams here); each test checks one of those behaviours on it.
"""

from __future__ import annotations

import json
import math
import re
import socket
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import common as mavlink

from qfsitl.mavlink.codec import COUNTER_NAMES, MavCodec
from qfsitl.mavlink.ids import GCS_COMPID, GCS_SYSID
from qfsitl.mavlink.ports import LOOPBACK, gcs_port, vehicle_offboard_port
from qfsitl.mavlink.state_link import IGNORE_ATTITUDE, IGNORE_THRUST
from qfsitl.runtime.ports import udp_queues
from sim_vehicle.links.mavlink_link import ACTUATOR_RANGE, BAD_QUATERNION
from sim_vehicle.links.offboard import STRANGER
from tests.conftest import flown
from tests.fuzzing import FUZZ_SYSID, TARGETS, fuzz_plan, target_ports
from tests.gcs import flying, offboard, vehicle_counters
from tests.sitl import PATIENT, assert_same_metrics, free_instance, stop, vehicle

#: tier (see pyproject.toml): real processes on loopback
pytestmark = pytest.mark.sitl

M = mavlink
SEED = 20240611
N_DATAGRAMS = 100_000
FUZZ_TIME_LIMIT_S = 300.0  # the sending is bounded in time too (it takes ~10-30 s)
#: the fuzzed flight's lockstep held to at most this × real time (``--lockstep-speed``): Fig. 2's
#: 60 s last >= 15 wall s, so a sender starved on a loaded machine is not overtaken by the end
FUZZ_LOCKSTEP_SPEED = 4.0
#: the NaN test's: hold_1m.yaml's 120 s last >= 12 wall s, longer than its checks take
NAN_LOCKSTEP_SPEED = 10.0
CHUNK = 20  # datagrams between looks at the receive queues
MAX_RX_QUEUE_BYTES = 256 * 1024  # of the vehicle's 2 MB and the offboard's 1 MB buffers
#: the ports fuzzed are ``tests.fuzzing.TARGETS``' (the vehicle's offboard and ground-station
#: links, the offboard's own); the offboard's own by its name there
COMPANION = "companion"
assert COMPANION in TARGETS
ERROR_COUNTERS = ("bad_crc", "malformed", "unknown", "truncated", "empty")
REPORT = re.compile(r"Refused [^()]+ \(\d+ so far\)")  # the vehicle's refusal STATUSTEXT

def _classify(m) -> str:
    """``refused``: a command the vehicle must refuse; ``harmless``: anything else it may get.
    Raises if a decodable fuzz message is a command the vehicle would act on."""
    t = m.get_type()
    lo, hi = ACTUATOR_RANGE
    if t == "HIL_ACTUATOR_CONTROLS":
        assert not all(lo <= c <= hi for c in m.controls[:4]), f"would be flown: {m}"
        return "refused"
    if t == "SET_ATTITUDE_TARGET":
        if m.target_system not in (0, 1):
            return "harmless"
        n = math.sqrt(sum(x * x for x in m.q))
        bad = ((not m.type_mask & IGNORE_ATTITUDE and not 0.9 <= n <= 1.1)
               or not all(math.isfinite(r) and abs(r) < 50.0 for r in
                          (m.body_roll_rate, m.body_pitch_rate, m.body_yaw_rate))
               or (not m.type_mask & IGNORE_THRUST and not 0.0 <= m.thrust <= 1.0))
        assert bad, f"would be flown: {m}"
        return "refused"
    if t == "COMMAND_LONG":
        assert m.target_system != 1 or m.command in (31999, M.MAV_CMD_REQUEST_MESSAGE), m
        return "harmless"
    assert t in ("HEARTBEAT", "PARAM_REQUEST_READ", "MISSION_REQUEST_LIST", "SYSTEM_TIME"), m
    return "harmless"


# --- helpers ---------------------------------------------------------------------------------


class Listener:
    """Socket A: decodes what the vehicle sends to the ground station."""

    def __init__(self, sock: socket.socket) -> None:
        self.sock = sock
        self.codec = MavCodec(GCS_SYSID)
        self.texts: list[str] = []
        self.sys_status: list = []
        self.heartbeats: list = []
        self.counts: dict[str, int] = {}

    def pump(self, duration_s: float = 0.0) -> None:
        """Handle what has arrived (``duration_s`` 0) or what arrives within ``duration_s``."""
        limit = time.monotonic() + duration_s
        while True:
            left = limit - time.monotonic()
            if left > 0.0:
                self.sock.settimeout(left)
            else:
                self.sock.setblocking(False)
            try:
                data = self.sock.recv(65535)
            except (BlockingIOError, TimeoutError):
                return
            for m in self.codec.decode(data):
                t = m.get_type()
                self.counts[t] = self.counts.get(t, 0) + 1
                if t == "STATUSTEXT":
                    self.texts.append(m.text)
                elif t == "SYS_STATUS":
                    self.sys_status.append(m)
                elif t == "HEARTBEAT":
                    self.heartbeats.append(m)


def _udp_socket(port: int = 0) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
    s.bind((LOOPBACK, port))
    return s


def _command(sock: socket.socket, port: int, codec: MavCodec, command: int, *p: float
             ) -> bytes:
    params = [*p, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0][:7]
    data = codec.pack(M.MAVLink_command_long_message(1, 1, command, 0, *params))
    sock.sendto(data, (LOOPBACK, port))
    return data


# --- the fuzzed flight ----------------------------------------------------------------------


@dataclass
class Fuzzed:
    """What the fuzzed flight left."""

    plan: list[tuple[str, str, bytes]]  # (port name, sender A/B, datagram)
    sent: bytes  # A's SET_MESSAGE_INTERVAL to the ground-station link, before the fuzz
    junk: list[bytes]  # B's junk to the ground-station port after the flight
    vehicle_alive: bool  # at every look during the fuzz, and after the flight
    vehicle_rc: int | None
    offboard_rc: int | None
    offboard_output: str
    in_flight: int  # datagrams sent while the offboard still flew
    companion_while_flying: bool  # the offboard's share all sent while the vehicle flew
    attitude_after_junk: int  # ATTITUDE messages A got in the 1 s after B's junk
    b_answered: bool  # B heard from the vehicle
    table: dict[int, tuple[int, int]]  # receive queues: port -> (bytes queued, drops)
    a: Listener
    counters: dict[str, Any]
    out: Path


@pytest.fixture(scope="module")
def fuzzed(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Fuzzed]:
    """steps.yaml flown in lockstep with ``--check`` while the fuzz plan goes to every port,
    then B's junk to the ground-station port; the vehicle stopped at the end."""
    tmp_path = tmp_path_factory.mktemp("fuzz")
    # the offboard's port first (each port's datagrams in the plan's order): the offboard
    # counts what reaches it only while it flies, so its share goes out early in the flight,
    # which the fuzz itself slows (a slow sender on a busy machine once let the flight end
    # with the last 0.7 % of them unsent to a reader)
    drawn = list(fuzz_plan(SEED, N_DATAGRAMS, tuple(TARGETS)))
    plan = ([d for d in drawn if d[0] == COMPANION] + [d for d in drawn if d[0] != COMPANION])
    n_companion = sum(d[0] == COMPANION for d in plan)
    n = free_instance()
    ports = target_ports(n)
    sock_a = _udp_socket(gcs_port(n))  # the ground station's port: A hears the GCS link
    sock_b = _udp_socket()
    a = Listener(sock_a)
    gcs_codec = MavCodec(GCS_SYSID, GCS_COMPID)
    alive = True
    try:
        with vehicle(tmp_path, n, "--lockstep-speed", f"{FUZZ_LOCKSTEP_SPEED:g}",
                     mission="steps.yaml") as veh:
            # heartbeats at 50 Hz: held to FUZZ_LOCKSTEP_SPEED, Fig. 2 lasts 15 wall s or more
            sent = _command(sock_a, ports["gcs"], gcs_codec, M.MAV_CMD_SET_MESSAGE_INTERVAL,
                            M.MAVLINK_MSG_ID_HEARTBEAT, 20_000)
            with offboard(tmp_path, n, "steps.yaml", "--check") as (offb, out, offb_log):
                limit = time.monotonic() + 60.0
                while not any(flying(m) for m in a.heartbeats):
                    assert time.monotonic() < limit, "the vehicle never flew"
                    assert offb.poll() is None, offb_log.read_text()
                    a.pump(0.05)
                # --- fuzz, while it flies ------------------------------------------------
                limit = time.monotonic() + FUZZ_TIME_LIMIT_S
                in_flight = 0
                companion_while_flying = False
                queues = tuple(ports.values())
                for i, (port, sender, data) in enumerate(plan):
                    if i % CHUNK == 0:
                        a.pump()
                        while max((q for q, _ in udp_queues(queues).values()),
                                  default=0) > MAX_RX_QUEUE_BYTES:
                            assert time.monotonic() < limit, f"fuzz not sent in time ({i})"
                            time.sleep(0.0005)
                        alive = alive and veh.poll() is None
                    (sock_a if sender == "A" else sock_b).sendto(data, (LOOPBACK, ports[port]))
                    in_flight += offb.poll() is None
                    if i + 1 == n_companion:  # the offboard's share is out: still flying?
                        a.pump()
                        companion_while_flying = (offb.poll() is None
                                                  and flying(a.heartbeats[-1]))
                limit = time.monotonic() + 120.0
                while offb.poll() is None and time.monotonic() < limit:
                    a.pump(0.05)
                offboard_rc = offb.poll()
                offboard_output = offb_log.read_text()
            # --- junk from elsewhere does not take the ground-station link away from A ---
            a.pump(0.2)
            before = a.counts.get("ATTITUDE", 0)
            junk = [d for p, s, d in plan if s == "B"][:50]
            for data in junk:
                sock_b.sendto(data, (LOOPBACK, ports["gcs"]))
            a.pump(1.0)
            attitude_after_junk = a.counts.get("ATTITUDE", 0) - before
            sock_b.setblocking(False)
            try:
                sock_b.recv(65535)
                b_answered = True
            except BlockingIOError:
                b_answered = False
            table = udp_queues(tuple(ports.values()))
            alive = alive and veh.poll() is None
            stop(veh)
    finally:
        sock_a.close()
        sock_b.close()
    yield Fuzzed(plan, sent, junk, alive, veh.returncode, offboard_rc, offboard_output,
                 in_flight, companion_while_flying, attitude_after_junk, b_answered, table, a,
                 vehicle_counters(tmp_path / "vehicle.log"), out)


@dataclass
class Predicted:
    """The same datagrams decoded here: the counters the vehicle's links must show."""

    gcs: dict[str, int]
    offboard: dict[str, int]
    refused: int  # the commands the vehicle must have refused


@pytest.fixture(scope="module")
def predicted(fuzzed: Fuzzed) -> Predicted:
    codecs = {"offboard": MavCodec(GCS_SYSID), "gcs": MavCodec(GCS_SYSID)}
    codecs["gcs"].decode(fuzzed.sent)
    refused = 0
    for port, _, data in fuzzed.plan:
        if port in codecs:
            for m in codecs[port].decode(data):
                kind = _classify(m)  # nothing in the fuzz would be flown
                # A is a stranger on the offboard link: all it says is refused there
                refused += kind == "refused" if port == "gcs" else m.get_type() != "HEARTBEAT"
    for data in fuzzed.junk:
        codecs["gcs"].decode(data)
    return Predicted(codecs["gcs"].counters, codecs["offboard"].counters, refused)


def test_the_vehicle_survives_the_fuzz_and_exits_cleanly(fuzzed: Fuzzed) -> None:
    assert fuzzed.vehicle_alive, "the vehicle died"
    assert fuzzed.vehicle_rc == 0


def test_the_offboard_flies_fig2_within_its_tolerances_through_the_fuzz(fuzzed: Fuzzed
                                                                        ) -> None:
    assert fuzzed.offboard_rc == 0, fuzzed.offboard_output  # Fig. 2 tolerances (--check)


def test_junk_from_elsewhere_does_not_take_the_ground_station_link(fuzzed: Fuzzed) -> None:
    assert fuzzed.attitude_after_junk >= 5  # 20 Hz stream still to A
    assert not fuzzed.b_answered  # B never sent a valid frame: the vehicle never answered it


def test_no_datagram_was_dropped_and_all_were_sent_while_it_flew(fuzzed: Fuzzed) -> None:
    # nothing lost on the way: the kernel dropped no datagram
    assert all(drops == 0 for _, drops in fuzzed.table.values()), fuzzed.table
    assert fuzzed.in_flight == N_DATAGRAMS, f"only {fuzzed.in_flight} datagrams sent while it flew"


def test_the_ground_station_link_counts_every_datagram_as_decoded_here(
        fuzzed: Fuzzed, predicted: Predicted) -> None:
    gcs = fuzzed.counters["gcs_link"]
    assert {k: gcs[k] for k in COUNTER_NAMES} == predicted.gcs, (gcs, predicted.gcs)


def test_the_offboard_link_counts_every_datagram_as_decoded_here(
        fuzzed: Fuzzed, predicted: Predicted) -> None:
    offb_link, expected_offb = fuzzed.counters["offboard_link"], predicted.offboard
    for k in (*ERROR_COUNTERS, "mavlink1"):
        assert offb_link[k] == expected_offb[k], (k, offb_link, expected_offb)
    offboard_datagrams = offb_link["received"] - expected_offb["received"]
    assert offb_link["decoded"] - expected_offb["decoded"] == offboard_datagrams  # all valid
    assert offboard_datagrams >= 15_000  # one answer per period of the 60 s flight, and more
    assert sum(predicted.gcs[k] + expected_offb[k] for k in ERROR_COUNTERS) > N_DATAGRAMS // 4
    assert offb_link["owner_claims"] == 1  # the offboard's, never A's


def test_every_bad_command_is_refused_and_counted(fuzzed: Fuzzed, predicted: Predicted
                                                  ) -> None:
    assert predicted.refused > N_DATAGRAMS // 10
    assert fuzzed.counters["refused_commands"] == predicted.refused, (fuzzed.counters,
                                                                      predicted.refused)


def test_refusals_are_reported_with_their_count(fuzzed: Fuzzed) -> None:
    reports = [t for t in fuzzed.a.texts if t.startswith("Refused ")]
    assert reports and all(REPORT.fullmatch(t) for t in reports), fuzzed.a.texts  # not cut off


def test_sys_status_counts_the_refusals_and_the_errors(fuzzed: Fuzzed, predicted: Predicted
                                                       ) -> None:
    gcs, offb_link = fuzzed.counters["gcs_link"], fuzzed.counters["offboard_link"]
    last = fuzzed.a.sys_status[-1]  # sent after the fuzz (at 1 Hz, and A listened > 1 s after)
    assert last.errors_count1 == min(predicted.refused, 65535)
    assert 0 < last.errors_comm <= sum(gcs[k] + offb_link[k] for k in ERROR_COUNTERS)


# the flight is the in-process one: no bad command released a period or was flown, and the
# offboard read none of the datagrams sent to its own port (not from its vehicle)


def test_no_bad_command_released_a_lockstep_period(fuzzed: Fuzzed) -> None:
    assert fuzzed.counters["lockstep_timeouts"] == 1, fuzzed.counters  # only at the end


def test_the_offboard_reads_none_of_the_datagrams_to_its_port(fuzzed: Fuzzed) -> None:
    assert fuzzed.companion_while_flying, "the flight ended before the fuzz to its port"
    sitl = json.loads((fuzzed.out / "metrics.json").read_text())
    assert sitl["foreign_datagrams"] == sum(p == COMPANION for p, _, _ in fuzzed.plan)


def test_the_fuzzed_flight_is_the_in_process_one(fuzzed: Fuzzed) -> None:
    sitl = json.loads((fuzzed.out / "metrics.json").read_text())
    ref = flown("steps").metrics
    assert_same_metrics(sitl, ref)
    assert sitl["complete"] and sitl["check"]["failures"] == []
    # ... its answers flown by the compiled period, the fuzz beside them (held to the pace)
    assert fuzzed.counters["compiled_answers"] >= fuzzed.counters["periods"] // 2, \
        fuzzed.counters


# --- a few bad commands, each accounted for ----------------------------------------------------


def test_nan_commands_are_refused_reported_and_the_flight_goes_on(tmp_path: Path):
    """Four bad commands while the vehicle flies hold_1m.yaml in lockstep: three
    HIL_ACTUATOR_CONTROLS (NaN, +inf, 1.5) at the offboard port from a stranger's socket
    (refused as a stranger's), one SET_ATTITUDE_TARGET with a NaN quaternion from the ground
    station. Each is refused and counted (SYS_STATUS errors_count1, the exit counters), the
    first is reported at once by STATUSTEXT, and the flight is exactly the in-process one."""
    from qfsitl.compose.closed_loop import simulate
    from qfsitl.mission import load_mission
    from tests.gcs import GroundStation, mission_path

    n = free_instance()
    stranger = _udp_socket()
    codec = MavCodec(FUZZ_SYSID, 1)
    try:
        with (vehicle(tmp_path, n, *PATIENT, "--lockstep-speed", f"{NAN_LOCKSTEP_SPEED:g}",
                      mission=mission_path("hold_1m.yaml")) as veh,
              GroundStation(n) as gcs):
            gcs.wait_for("HEARTBEAT", timeout_s=30.0)
            gcs.set_rate(M.MAVLINK_MSG_ID_HEARTBEAT, 20.0)  # lockstep: 12 wall s or more
            gcs.set_rate(M.MAVLINK_MSG_ID_SYS_STATUS, 20.0)
            with offboard(tmp_path, n, "hold_1m.yaml", "--check") as (offb, out, offb_log):
                gcs.wait_for("HEARTBEAT", flying, timeout_s=60.0)
                pos = gcs.wait_for("LOCAL_POSITION_NED", timeout_s=5.0)
                t_us = pos.time_boot_ms * 1000  # a time stamp of the flight
                for bad in (math.nan, math.inf, 1.5):
                    msg = M.MAVLink_hil_actuator_controls_message(
                        t_us, [0.5, bad, 0.5, 0.5] + [0.0] * 12, M.MAV_MODE_FLAG_SAFETY_ARMED, 0)
                    stranger.sendto(codec.pack(msg), (LOOPBACK, vehicle_offboard_port(n)))
                gcs.mav.set_attitude_target_send(pos.time_boot_ms, 1, 1, 0, [math.nan] * 4,
                                                 0.0, 0.0, 0.0, 0.5)
                # the first refusal is reported at once, whichever socket the vehicle read
                # first (a loaded ci39 read the ground station's before the stranger's);
                # the next ones within the second are counted, not reported again
                firsts = {f"Refused {why} (1 so far)" for why in (STRANGER, BAD_QUATERNION)}
                gcs.wait_for("STATUSTEXT", lambda m: m.text in firsts, timeout_s=10.0)
                gcs.wait_for("SYS_STATUS", lambda m: m.errors_count1 == 4, timeout_s=10.0)
                hb = gcs.wait_for("HEARTBEAT", timeout_s=5.0)
                assert offb.poll() is None, "the flight ended before the checks"
                assert flying(hb) and hb.system_status == M.MAV_STATE_ACTIVE, hb
                assert offb.wait(120.0) == 0, offb_log.read_text()
            assert veh.poll() is None
            stop(veh)
            assert veh.returncode == 0
    finally:
        stranger.close()
    counters = vehicle_counters(tmp_path / "vehicle.log")
    assert counters["refused_commands"] == 4, counters
    assert counters["compiled_answers"] >= counters["periods"] // 2, counters  # beside them
    # none in flight (the flight equals simulate, below); the one after the mission's end
    # needs PATIENT's 5 s, which the vehicle may not have waited before it was stopped
    assert counters["lockstep_timeouts"] <= 1, counters
    sitl = json.loads((out / "metrics.json").read_text())
    ref = simulate(load_mission(mission_path("hold_1m.yaml")), progress=False).metrics
    assert_same_metrics(sitl, ref)

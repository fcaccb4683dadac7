"""MAVLink 2 signing between real processes over UDP on 127.0.0.1.

- A signed lockstep flight (``--signing-key`` on vehicle and offboard, a pymavlink ground
  station with the key) while a forger sends dangerous commands and setpoints to both of the
  vehicle's ports: unsigned, signed with another key, and well signed but replayed (a
  recording of an earlier frame). Every one is refused and counted by kind, none acts (the
  flight is the in-process one, the vehicle stays armed in OFFBOARD), and the flight
  completes.
- MAVProxy, as a user types it: a vehicle started with a passphrase key file ignores
  MAVProxy until ``signing key PASSPHRASE``, then obeys it; ``signing remove`` turns the
  vehicle's signing off.
"""

from __future__ import annotations

import contextlib
import json
import socket
import time
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mavlink

from qfsitl.mavlink import signing
from qfsitl.mavlink.ids import GCS_COMPID, GCS_SYSID
from qfsitl.mavlink.ports import LOOPBACK, vehicle_gcs_port, vehicle_offboard_port
from qfsitl.mavlink.px4_modes import AutoSubMode, MainMode
from tests.gcs import OFFBOARD_MODE, GroundStation, mission_path, offboard, vehicle_counters
from tests.sitl import (
    PATIENT,
    assert_same_metrics,
    free_instance,
    one_line_error,
    stop,
    vehicle,
)
from tests.test_sitl_mavproxy import MAVPROXY, mavproxy

#: tier (see pyproject.toml): real processes on loopback
pytestmark = pytest.mark.sitl

M = mavlink
PASSPHRASE = "qfsitl-test-passphrase"
KEY = signing.passphrase_to_key(PASSPHRASE)
WRONG_KEY = signing.passphrase_to_key("not-the-passphrase")
FORGER_IDS = (GCS_SYSID, GCS_COMPID)  # the ground station's own ids
ROUNDS = 20  # of each forgery, per port


@pytest.fixture
def key_file(tmp_path: Path) -> Path:
    f = tmp_path / "signing.key"
    f.write_text(PASSPHRASE + "\n")
    return f


def _link(ids: tuple[int, int], key: bytes | None, timestamp: int, link_id: int = 7
          ) -> M.MAVLink:
    mav = M.MAVLink(None, srcSystem=ids[0], srcComponent=ids[1])
    if key is not None:
        signing.enable(mav.signing, key, link_id, timestamp)
    return mav


def _land() -> M.MAVLink_message:
    return M.MAVLink_command_long_message(1, 1, M.MAV_CMD_DO_SET_MODE, 0, 1.0,
                                          float(MainMode.AUTO), float(AutoSubMode.LAND), 0, 0,
                                          0, 0)


def _forgeries(t_us: int, timestamp: int) -> list[bytes]:
    """Commands and setpoints that would end or bend the flight, as one sender's frames:
    unsigned, then signed with a wrong key."""
    msgs = [
        _land(),
        M.MAVLink_command_long_message(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0.0, 21196.0,
                                       0, 0, 0, 0, 0),
        M.MAVLink_hil_actuator_controls_message(t_us, [0.9] * 4 + [0.0] * 12,
                                                M.MAV_MODE_FLAG_SAFETY_ARMED, 0),
        M.MAVLink_set_attitude_target_message(t_us // 1000, 1, 1, 7, [1.0, 0, 0, 0], 0, 0, 0,
                                              0.9),
        M.MAVLink_setup_signing_message(1, 1, [0] * 32, 0),  # "signing off"
    ]
    unsigned = _link(FORGER_IDS, None, 0)
    wrong = _link(FORGER_IDS, WRONG_KEY, timestamp)
    return [m.pack(mav) for mav in (unsigned, wrong) for m in msgs]


def test_every_forged_command_is_refused_while_a_signed_flight_completes(tmp_path, key_file):
    from qfsitl.compose.closed_loop import simulate
    from qfsitl.mission import load_mission

    n = free_instance()
    ports = {"gcs_link": (LOOPBACK, vehicle_gcs_port(n)),
             "offboard_link": (LOOPBACK, vehicle_offboard_port(n))}
    forger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    forger.bind((LOOPBACK, 0))
    keyed = ("--signing-key", str(key_file))
    mission = mission_path("hold_1m.yaml")
    try:
        with (vehicle(tmp_path, n, *PATIENT, *keyed, mission=mission) as veh,
              GroundStation(n, signing_key=KEY) as gcs):
            gcs.wait_for("HEARTBEAT", timeout_s=30.0)
            gcs.set_rate(M.MAVLINK_MSG_ID_HEARTBEAT, 20.0)  # signed, so obeyed
            with offboard(tmp_path, n, "hold_1m.yaml", "--check", *keyed) as (offb, out, log):
                gcs.wait_for("HEARTBEAT", lambda m: m.custom_mode == OFFBOARD_MODE
                             and m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED, timeout_s=60.0)
                t_us = gcs.wait_for("LOCAL_POSITION_NED", timeout_s=5.0).time_boot_ms * 1000
                now = signing.timestamp_now()
                sent = {"unsigned": 0, "bad_signature": 0, "replayed": 0}
                for addr in ports.values():
                    for r in range(ROUNDS):
                        frames = _forgeries(t_us + r, now + r)
                        for f in frames:
                            forger.sendto(f, addr)
                        sent["unsigned"] += len(frames) // 2
                        sent["bad_signature"] += len(frames) // 2
                        time.sleep(0.005)  # a receive buffer never overflows
                # a recording: a frame the vehicle accepted, played back, and older
                # well-signed commands of the same stream (signed before the accepted one)
                rec = _link(FORGER_IDS, KEY, now + 1000, link_id=9)
                older = _link(FORGER_IDS, KEY, now + 500, link_id=9)
                accepted = M.MAVLink_param_request_read_message(1, 1, b"MAV_SYS_ID",
                                                                -1).pack(rec)
                forger.sendto(accepted, ports["gcs_link"])
                forger.settimeout(5.0)
                reply = M.MAVLink(None).parse_buffer(forger.recv(65535))
                assert [m.get_type() for m in reply] == ["PARAM_VALUE"]  # the key works
                for addr in ports.values():
                    for _ in range(ROUNDS):
                        forger.sendto(accepted, addr)
                        forger.sendto(_land().pack(older), addr)  # older, each one newer
                        sent["replayed"] += 2
                time.sleep(1.0)
                hb = gcs.wait_for("HEARTBEAT", timeout_s=5.0)
                assert offb.poll() is None, "the flight ended before the checks"
                assert hb.custom_mode == OFFBOARD_MODE and hb.base_mode & \
                    M.MAV_MODE_FLAG_SAFETY_ARMED, hb
                assert offb.wait(120.0) == 0, log.read_text()
            stop(veh)
            assert veh.returncode == 0
    finally:
        forger.close()
    counters = vehicle_counters(tmp_path / "vehicle.log")
    got = {k: sum(counters[link][k] for link in ports) for k in sent}
    assert got == sent, counters
    assert counters["refused_commands"] == 0  # none got as far as the value checks
    assert counters["offboard_link"]["stranger_messages"] == 0  # nor to the owner check
    assert all(counters[link]["signed"] > 0 for link in ports)
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["complete"] and metrics["codec"]["signed"] > 1000
    assert sum(metrics["codec"][k] for k in signing.REFUSAL_COUNTERS) == 0
    ref = simulate(load_mission(mission), progress=False).metrics
    assert_same_metrics(metrics, ref)


def test_a_bad_key_file_is_one_line_and_exit_2(tmp_path, capsys):
    bad = tmp_path / "bad.key"
    bad.write_text("two words\n")
    n = str(free_instance())
    for app in (["vehicle"], ["offboard", "--mission", mission_path("hold_1m.yaml")],
                ["run", "--mission", mission_path("hold_1m.yaml")]):
        line = one_line_error(capsys, *app, "--instance", n, "--signing-key", str(bad),
                              "--no-telemetry")
        assert line.startswith("error: signing key ") and str(bad) in line, line
    line = one_line_error(capsys, "vehicle", "--bridge", "px4", "--signing-key", str(bad))
    assert "a flight stack signs its links itself" in line, line


def test_mavproxy_is_obeyed_only_with_the_key_and_removes_signing(tmp_path, key_file):
    assert MAVPROXY.exists(), f"{MAVPROXY}: pip install MAVProxy"
    n = free_instance()
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # MAVProxy's --out, unread
    sink.bind((LOOPBACK, 0))
    with (contextlib.closing(sink),
          vehicle(tmp_path, n, "--signing-key", str(key_file), mission=None,
                  lockstep=False) as veh,
          mavproxy(tmp_path, n, sink.getsockname()[1]) as type_):
        log = type_.log
        type_("arm throttle")
        time.sleep(3.0)  # MAVProxy unsigned: no answer at all
        assert "COMPONENT_ARM_DISARM" not in log.read_text()
        type_(f"signing key {PASSPHRASE}", "Setup signing key")
        type_("arm throttle", "COMPONENT_ARM_DISARM: ACCEPTED")
        type_("disarm", "Disarmed")
        assert log.read_text().count("COMPONENT_ARM_DISARM: ACCEPTED") == 2
        type_("signing remove", "MAVLink signing off")
        stop(veh)
    counters = vehicle_counters(tmp_path / "vehicle.log")
    assert counters["gcs_link"]["unsigned"] > 0 and counters["gcs_link"]["signed"] > 0

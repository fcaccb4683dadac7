"""The stack companion in process (``qfsitl.apps.offboard.companion``), on a scripted link:
it flies only its ``--sysid`` (another system's messages, even a HEARTBEAT in another mode,
are counted and change nothing), and the stack leaving the companion's mode or disarming
mid-mission ends the flight with EXIT_MODE_LOST, a warning naming the mode and not one more
attitude target. The same against the real stacks: tests/flightstacks/test_companion_honest.py.
"""

from __future__ import annotations

from collections import deque
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import common as mavlink

from qfsitl.apps.offboard.approach import SETTLE_S, START_VEL_M_S
from qfsitl.apps.offboard.companion import (
    PROFILES,
    CompanionOptions,
    StackCompanion,
    SystemFilter,
    mode_text,
)
from qfsitl.mavlink.ardupilot_modes import CopterMode
from qfsitl.mavlink.lean_stream import FrameReader
from qfsitl.mavlink.px4_modes import AutoSubMode, MainMode, encode_custom_mode
from qfsitl.mission import load_mission
from qfsitl.runtime.exit_codes import EXIT_MODE_LOST, EXIT_OK
from tests.sitl import MISSIONS

M = mavlink
ARMED = M.MAV_MODE_FLAG_SAFETY_ARMED | M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
PX4_LOITER = encode_custom_mode(MainMode.AUTO, AutoSubMode.LOITER)
#: the companion's vehicle-lost timeout (wall clock): no test here loses the vehicle, so it
#: only ends a flight whose script ran out; long, so that a stall of a loaded machine (the
#: suite runs in parallel, tests/parallel.py) is not taken for a lost vehicle
LOST_TIMEOUT_S = 30.0


def from_system(msg: Any, sysid: int, compid: int = 1) -> Any:
    """``msg`` as received from system ``sysid``."""
    msg._header = M.MAVLink_header(msg.id, srcSystem=sysid, srcComponent=compid)
    return msg


def lpn(t_ms: int, sysid: int, vz_m_s: float = 0.0) -> Any:
    """LOCAL_POSITION_NED at the start pose (1 m up) of system ``sysid``."""
    return from_system(M.MAVLink_local_position_ned_message(t_ms, 0.0, 0.0, -1.0, 0, 0,
                                                            vz_m_s), sysid)


def heartbeat(stack: str, custom_mode: int, armed: bool, sysid: int) -> Any:
    """The stack's HEARTBEAT in ``custom_mode``."""
    base = ARMED if armed else M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    return from_system(M.MAVLink_heartbeat_message(
        M.MAV_TYPE_QUADROTOR, PROFILES[stack].autopilot, base, custom_mode,
        M.MAV_STATE_ACTIVE, 3), sysid)


class Link:
    """A scripted link (``StackLink``'s interface): each ``poll`` hands out the next batch of
    ``script`` (a message, or a list: what arrived together), decodes the frames sent and keeps
    the time_boot_ms of each SET_ATTITUDE_TARGET."""

    def __init__(self, script: list[Any]) -> None:
        self.script = deque(script)
        self.targets: list[int] = []  # time_boot_ms of each SET_ATTITUDE_TARGET
        self.commands: list[tuple[int, float]] = []  # (command, param1) of each COMMAND_LONG
        self.mav = M.MAVLink(None, srcSystem=255, srcComponent=190)
        self.rx = M.MAVLink(None)
        self.reader = FrameReader(())
        self.url = "scripted"
        self.errors = 0

    def poll(self, timeout_s: float) -> list[Any]:
        if not self.script:
            return []
        batch = self.script.popleft()
        return batch if isinstance(batch, list) else [batch]

    def send(self, frame: bytes) -> None:
        for msg in self.rx.parse_buffer(frame) or []:
            if msg.get_type() == "SET_ATTITUDE_TARGET":
                self.targets.append(msg.time_boot_ms)
            elif msg.get_type() == "COMMAND_LONG":
                self.commands.append((msg.command, msg.param1))

    def send_message(self, msg: Any) -> None:
        self.send(msg.pack(self.mav))

    def close(self) -> None:
        pass


class Telemetry:
    """Keeps the events; publishes nothing."""

    def __init__(self) -> None:
        self.events: list[tuple[str, str]] = []

    def publish(self, *_args: Any, **_kw: Any) -> None:
        pass

    def event(self, _t_s: float, kind: str, text: str) -> None:
        self.events.append((kind, text))


def fresh(stack: str, out_dir: Path, **opts: Any) -> tuple[StackCompanion, Telemetry]:
    """A companion of ``stack`` on steps_short, not connected (``opts``: CompanionOptions)."""
    tel = Telemetry()
    return StackCompanion(CompanionOptions(
        mission=load_mission(MISSIONS / "steps_short.yaml"), out_dir=out_dir, stack=stack,
        progress=False, **opts), tel), tel


def companion(stack: str, tmp_path: Path, sysid: int | None = None,
              instance: int = 0) -> tuple[StackCompanion, Telemetry]:
    """A companion of ``stack``, flying (armed in its mode, the attitude known)."""
    c, tel = fresh(stack, tmp_path, instance=instance, sysid=sysid,
                   lost_timeout_s=LOST_TIMEOUT_S)
    c.mode, c.armed = c.profile.fly_mode, True
    c._att = from_system(M.MAVLink_attitude_quaternion_message(0, 1, 0, 0, 0, 0, 0, 0),
                         c.systems.sysid)
    return c, tel


def fly(c: StackCompanion, script: list[Any]) -> tuple[int, Link]:
    """``_fly`` from a first estimate at t = 1 s on the scripted link."""
    link = Link(script)
    c.link = link  # type: ignore[assignment]
    return c._fly(lpn(1000, c.systems.sysid)), link


def test_default_system_ids() -> None:
    assert [PROFILES["px4"].default_sysid(n) for n in (0, 1, 5)] == [1, 2, 6]
    assert [PROFILES["ardupilot"].default_sysid(n) for n in (0, 1, 5)] == [1, 1, 1]


def test_the_filter_counts_other_systems() -> None:
    f = SystemFilter(2)
    got = [f.accept(lpn(0, s)) for s in (2, 1, 3, 2, 1, 255)]
    assert got == [True, False, False, True, False, False]
    assert dict(f.foreign) == {1: 2, 3: 1, 255: 1}


def test_other_systems_change_nothing(tmp_path: Path) -> None:
    """PX4 instance 1 (system 2): system 1's estimates and its HEARTBEAT in AUTO.LOITER are
    ignored; the mission flies to its end on system 2's estimates alone."""
    c, tel = companion("px4", tmp_path, instance=1)
    assert c.systems.sysid == 2
    n = c.side.n_steps
    script = []
    for k in range(1, n + 1):
        t_ms = 1000 + k * 20
        script += [lpn(t_ms + 5, 1), heartbeat("px4", PX4_LOITER, True, 1), lpn(t_ms, 2)]
    status, link = fly(c, script)
    assert status == EXIT_OK
    assert len(link.targets) == n  # k = 0 .. n - 1, each once, none from system 1's clock
    assert c.systems.foreign[1] == 2 * n
    assert not [e for e in tel.events if e[0] == "warning"]


@pytest.mark.parametrize(("stack", "mode", "armed", "named"), [
    ("px4", PX4_LOITER, True, "AUTO.LOITER (armed)"),
    ("px4", encode_custom_mode(MainMode.OFFBOARD), False, "OFFBOARD (disarmed)"),
    ("ardupilot", CopterMode.LAND, True, "LAND (armed)"),
    ("ardupilot", CopterMode.GUIDED_NOGPS, False, "GUIDED_NOGPS (disarmed)"),
])
def test_leaving_the_mode_ends_the_flight(stack: str, mode: int, armed: bool, named: str,
                                          tmp_path: Path) -> None:
    c, tel = companion(stack, tmp_path)
    sysid = c.systems.sysid
    script = [lpn(1020, sysid), lpn(1040, sysid), heartbeat(stack, mode, armed, sysid),
              lpn(1060, sysid), lpn(1080, sysid)]
    status, link = fly(c, script)
    assert status == EXIT_MODE_LOST
    assert link.targets == [1000, 1020, 1040]  # none after the heartbeat
    warnings = [text for kind, text in tel.events if kind == "warning"]
    assert len(warnings) == 1 and f"is in {named}" in warnings[0], warnings
    assert ("mission_end", "aborted") in tel.events


def test_mode_text_of_an_unknown_mode() -> None:
    assert mode_text(PROFILES["ardupilot"], 99, True) == "MODE(99) (armed)"
    assert mode_text(PROFILES["px4"], None, False) == "no mode heard (disarmed)"


@pytest.mark.parametrize("stack", ["px4", "ardupilot"])
def test_the_settled_estimate_is_left_for_the_caller_to_answer(stack: str,
                                                               tmp_path: Path) -> None:
    """``arm_and_settle`` returns the estimate that is the mission's t = 0 (or an attitude
    step's) unanswered: the caller's target is its only answer. Answered with the approach's
    target as well, the stack (let run half a period past it by the gate) read the caller's a
    period later whenever it had taken the first: the step identified 3.40 for 3.81 Hz."""
    c, _ = companion(stack, tmp_path)
    sysid = c.systems.sysid
    link = Link([lpn(1000 + 20 * k, sysid) for k in range(400)])
    c.link = link  # type: ignore[assignment]
    first = c.arm_and_settle()
    assert first is not None
    assert link.targets and link.targets[-1] < first.time_boot_ms  # the approach answered
    assert first.time_boot_ms not in link.targets  # all but the settled one
    assert len(link.targets) == (first.time_boot_ms - 1000) // 20


def estimate(t_ms: int, sysid: int) -> list[Any]:
    """What the stack streams each period: LOCAL_POSITION_NED and ATTITUDE_QUATERNION."""
    return [lpn(t_ms, sysid), from_system(M.MAVLink_attitude_quaternion_message(
        t_ms, 1, 0, 0, 0, 0, 0, 0), sysid)]


def origin(sysid: int) -> Any:
    """GPS_GLOBAL_ORIGIN at PX4's default home (ArduCopter sends it once its EKF has one)."""
    return from_system(M.MAVLink_gps_global_origin_message(473977418, 85455938, 0), sysid)


def prepared(stack: str, script: list[Any], tmp_path: Path,
             ready_timeout_s: float) -> tuple[str | None, StackCompanion, Link]:
    """``_prepare`` (parameters, streams, estimate, origin) of a fresh companion of ``stack``
    on the scripted link: why not ready (None: ready), the companion, the link."""
    c, _ = fresh(stack, tmp_path, ready_timeout_s=ready_timeout_s)
    link = Link(script)
    c.link = link  # type: ignore[assignment]
    return c._prepare(), c, link


def test_ardupilot_is_ready_only_once_it_has_sent_its_ekf_origin(tmp_path: Path) -> None:
    """ArduCopter's estimate flows before its EKF origin is set (external navigation from
    boot; the origin from SITL's GPS about 10 s later), and an origin set in flight put its
    estimate 5 cm off the vehicle (docs/flight-stacks.md): the companion asks for
    GPS_GLOBAL_ORIGIN and is ready when it comes (the estimate flowing), not before."""
    sysid = PROFILES["ardupilot"].default_sysid(0)
    script = [estimate(1000 + 20 * k, sysid) for k in range(5)]
    script += [origin(sysid), *[estimate(1100 + 20 * k, sysid) for k in range(3)]]
    why, c, link = prepared("ardupilot", script, tmp_path, ready_timeout_s=30.0)
    assert why is None and c.origin_heard
    assert (M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN) in link.commands
    assert len(link.script) == 3  # ready at the origin: the estimates after it are left
    # without the origin it never is, and says why
    why, c, _ = prepared("ardupilot", [estimate(1000 + 20 * k, sysid) for k in range(5)],
                         tmp_path / "none", ready_timeout_s=1.0)
    assert why is not None and "origin" in why and not c.origin_heard


def test_px4_is_ready_on_its_estimate_alone(tmp_path: Path) -> None:
    """PX4's ``paper`` profile fuses no GPS and has no global origin: the first estimate
    with an attitude makes it ready, and no origin is asked for."""
    sysid = PROFILES["px4"].default_sysid(0)
    why, _, link = prepared("px4", [estimate(1000 + 20 * k, sysid) for k in range(3)],
                            tmp_path, ready_timeout_s=30.0)
    assert why is None
    assert len(link.script) == 2  # the first estimate was enough
    assert not [c for c in link.commands if c[0] == M.MAV_CMD_REQUEST_MESSAGE]


@pytest.mark.parametrize("stack", ["px4", "ardupilot"])
def test_the_stack_is_armed_only_once_its_estimate_is_at_rest(
        stack: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """On the ground, disarmed, the estimate moving (EKF2 swung by 0.36 m/s after boot on a
    loaded machine, the vehicle at rest): no mode switch and no arming however long it
    goes on; at rest (below ``START_VEL_M_S``) for ``SETTLE_S``, the switch goes out."""
    def attempts(moving_s: float, rest_s: float) -> list[int]:
        c, _ = fresh(stack, tmp_path / f"{moving_s:g}-{rest_s:g}", ready_timeout_s=0.5)
        sysid = c.systems.sysid
        c._att = estimate(0, sysid)[1]
        c.mode, c.armed = c.profile.hold_mode, False
        n_moving, n_rest = int(moving_s * 50), int(rest_s * 50)
        script = [lpn(1000 + 20 * k, sysid, 2 * START_VEL_M_S) for k in range(n_moving)]
        script += [lpn(1000 + 20 * (n_moving + k), sysid) for k in range(n_rest)]
        link = Link(script)
        c.link = link  # type: ignore[assignment]
        c.arm_and_settle()
        return [cmd for cmd, _ in link.commands if cmd in (M.MAV_CMD_DO_SET_MODE,
                                                            M.MAV_CMD_COMPONENT_ARM_DISARM)]

    assert attempts(moving_s=10.0, rest_s=0.0) == []
    assert "estimate never came to rest" in capsys.readouterr().out  # and says so
    assert attempts(moving_s=0.0, rest_s=0.0) == []  # no estimate at all: not that error
    assert "estimate never came to rest" not in capsys.readouterr().out
    assert attempts(moving_s=10.0, rest_s=SETTLE_S - 0.1) == []
    assert attempts(moving_s=10.0, rest_s=SETTLE_S + 0.1) == [M.MAV_CMD_DO_SET_MODE]

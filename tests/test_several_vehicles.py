"""Several vehicles, honest states (in process): system ids per instance, MAV_SYS_ID applied
at reboot as PX4 does (``@reboot_required true`` in PX4's mavlink_params.c), the pre-arm and
emergency states in SYS_STATUS, the ground-station port shared by every instance, start-up
interrupts."""

from __future__ import annotations

import argparse
import signal

import pytest
from pymavlink.dialects.v20 import common as mavlink

from qfsitl import cli
from qfsitl.apps import vehicle as vehicle_app
from qfsitl.mavlink.codec import MavCodec
from qfsitl.mavlink.ids import GCS_COMPID, GCS_SYSID, SYSID_RANGE
from qfsitl.mavlink.param_codec import INT32, encode_param_value
from qfsitl.mavlink.ports import GCS_PORT, LOOPBACK, vehicle_gcs_port
from qfsitl.runtime.exit_codes import EXIT_INTERRUPTED
from sim_vehicle.flightstack.commander import FORCE_MAGIC, Commander
from tests.sitl import QuietTelemetry, free_instance

GCS = MavCodec(GCS_SYSID, GCS_COMPID)
REBOOT = mavlink.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN
ARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM


def _wire(msg: mavlink.MAVLink_message) -> mavlink.MAVLink_message:
    (out,) = MavCodec(sysid=1).decode(GCS.pack(msg))
    return out


def _command(target: int, command: int, *params: float) -> mavlink.MAVLink_message:
    p = [*params, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0][:7]
    return _wire(mavlink.MAVLink_command_long_message(target, 1, command, 0, *p))


def _vehicle_args(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    vehicle_app.register(parser.add_subparsers())
    return parser.parse_args(["vehicle", *argv])


@pytest.fixture
def proc():
    opts, setup = vehicle_app.options_from_args(_vehicle_args("--instance",
                                                              str(free_instance())))
    p = setup.build_process(opts, QuietTelemetry())
    yield p
    for link in p.links:
        link.close()


# --- identities --------------------------------------------------------------------------


@pytest.mark.parametrize("instance", [0, 3, 17])
def test_system_id_is_instance_plus_one_and_the_gcs_port_is_shared(instance) -> None:
    opts, setup = vehicle_app.options_from_args(_vehicle_args("--instance", str(instance)))
    assert setup.commander.sysid == instance + 1  # PX4 rcS: MAV_SYS_ID = px4_instance + 1
    assert opts.gcs_peer_port == GCS_PORT  # every instance streams to the one GCS port
    assert opts.port(opts.gcs_listen_port) == vehicle_gcs_port(instance)  # its own


def test_sysid_flag_overrides_and_is_range_checked() -> None:
    _, setup = vehicle_app.options_from_args(_vehicle_args("--instance", "3", "--sysid", "42"))
    assert setup.commander.sysid == 42
    for bad in ("0", "251"):
        with pytest.raises(ValueError, match="system id"):
            vehicle_app.options_from_args(_vehicle_args("--sysid", bad))


def test_process_speaks_as_its_system(proc) -> None:
    n = proc.opts.instance
    assert proc.sysid == n + 1
    assert proc.flight.params.get("MAV_SYS_ID") == n + 1
    assert all(link.codec.sysid == n + 1 for link in proc.links)
    assert proc.gcs.endpoint.peer == (LOOPBACK, GCS_PORT)


# --- MAV_SYS_ID at reboot ----------------------------------------------------------------


def _set_sysid(proc, value: int) -> None:
    wire_value = encode_param_value(value, INT32, True)
    msg = _wire(mavlink.MAVLink_param_set_message(proc.sysid, 1, b"MAV_SYS_ID", wire_value,
                                                  INT32))
    (echo,) = proc.flight.handle(msg, proc.t_s).messages
    assert echo.get_type() == "PARAM_VALUE"


def test_mav_sys_id_takes_effect_at_reboot(proc) -> None:
    old = proc.sysid
    lo, hi = SYSID_RANGE
    new = lo + old % hi  # the next valid id: never the old one, whatever the instance
    _set_sysid(proc, new)
    assert proc.flight.params.get("MAV_SYS_ID") == new  # held (and read back) at once...
    assert proc.sysid == old and proc.flight.sysid == old  # ...applied at the reboot, as PX4
    reply = proc.flight.handle(_command(old, REBOOT, 1.0), proc.t_s)
    (ack,) = [m for m in reply.messages if m.get_type() == "COMMAND_ACK"]
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED and proc.flight.reboot_requested
    proc._reboot()  # what the loop does once the ack is out
    assert proc.sysid == proc.flight.sysid == new and not proc.flight.reboot_requested
    assert all(link.codec.sysid == new for link in proc.links)
    assert proc.builder.sysid == new
    hb = MavCodec().decode(proc.gcs.codec.pack(proc.build([0])[0]))[0]
    assert hb.get_srcSystem() == new
    # services answer the new id only
    assert proc.flight.handle(_command(old, mavlink.MAV_CMD_REQUEST_MESSAGE, 148),
                              proc.t_s).messages == []
    reply = proc.flight.handle(_command(new, mavlink.MAV_CMD_REQUEST_MESSAGE, 148), proc.t_s)
    assert reply.messages[0].result == mavlink.MAV_RESULT_ACCEPTED


def test_reboot_refused_while_armed_and_shutdown_refused() -> None:
    c = Commander()
    out = c.handle_command(_command(1, REBOOT, 2.0), 0.0)  # shutdown: no input ends us
    assert out.ack.result == mavlink.MAV_RESULT_DENIED and not out.reboot
    c.arm(0.0)
    out = c.handle_command(_command(1, REBOOT, 1.0), 0.0)
    assert out.ack.result == mavlink.MAV_RESULT_DENIED and not out.reboot


# --- honest pre-arm / emergency state -----------------------------------------------------


def test_snapshot_armable_when_idle_not_in_emergency(proc) -> None:
    snap = proc.snapshot()
    assert snap.prearm_ok and snap.estimate_ok  # idle in AUTO.LOITER: arming is accepted
    assert proc.flight.commander.arm(proc.t_s)[0] == mavlink.MAV_RESULT_ACCEPTED
    proc.flight.commander.disarm(proc.t_s, force=True)
    proc._emergency()
    snap = proc.snapshot()
    assert not snap.prearm_ok and not snap.estimate_ok
    assert proc.flight.commander.arm(proc.t_s)[0] == mavlink.MAV_RESULT_DENIED
    proc.flight.handle(_command(proc.sysid, ARM, 1.0, float(FORCE_MAGIC)), proc.t_s)
    assert proc.snapshot().estimate_ok  # a forced arm clears the emergency


# --- start-up interrupts -----------------------------------------------------------------


@pytest.mark.parametrize("swallowed", [False, True])
def test_ctrl_c_while_starting_up_is_exit_130(monkeypatch, capsys, swallowed) -> None:
    """Importing the apps takes seconds; a Ctrl-C then ends with 130 and one line, even when a
    library catches the KeyboardInterrupt (numba's and weakref's atexit hooks do)."""
    real = cli.build_parser
    ran: list[bool] = []

    def interrupted_parser(*commands: tuple[str, ...] | None) -> argparse.ArgumentParser:
        parser = real(*commands)
        try:
            signal.raise_signal(signal.SIGINT)
        except KeyboardInterrupt:
            if not swallowed:
                raise
        return parser

    monkeypatch.setattr(cli, "build_parser", interrupted_parser)
    monkeypatch.setattr(vehicle_app, "run_vehicle", lambda _args: ran.append(True) or 0)
    old = signal.getsignal(signal.SIGINT)
    cli._interrupts.clear()
    try:
        assert cli.main(["vehicle", "--no-telemetry"]) == EXIT_INTERRUPTED
    finally:
        signal.signal(signal.SIGINT, old)
        cli._interrupts.clear()
    assert not ran
    assert "interrupted" in capsys.readouterr().err


def test_run_gives_sysid_to_vehicle_and_offboard() -> None:
    from qfsitl.apps import run

    parser = argparse.ArgumentParser()
    run.register(parser.add_subparsers())
    args = parser.parse_args(["run", "--mission", "m.yaml", "--instance", "2", "--sysid", "9"])
    for cmd in (run.vehicle_command(args), run.offboard_command(args)):
        assert cmd[cmd.index("--sysid") + 1] == "9", cmd
    args = parser.parse_args(["run", "--mission", "m.yaml", "--instance", "2"])
    for cmd in (run.vehicle_command(args), run.offboard_command(args)):
        assert "--sysid" not in cmd  # the vehicle's default (3), which the offboard hears

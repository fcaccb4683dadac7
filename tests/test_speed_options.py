"""The real-time factor options: ``qfsitl run --speed`` (a cap in lockstep, the pace with
``--realtime``), ``qfsitl vehicle --lockstep-speed`` (only where a lockstep takes one) and
``--speed``; a bad value is one line and exit 2, before anything starts. (The held flight
itself: tests/test_sitl_lockstep.py; the pace: tests/test_pace.py.)"""

from __future__ import annotations

import argparse

import pytest

from qfsitl.apps import run as launcher
from tests.sitl import free_instance, one_line_error

MISSION = "missions/steps_short.yaml"
#: a vehicle that took a bad value would fly this long in real time and exit 0 (not 2)
SHORT = ("--duration", "0.1")


def _run_args(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    launcher.register(parser.add_subparsers())
    return parser.parse_args(["run", "--mission", MISSION, *argv])


def test_run_speed_caps_the_lockstep_or_paces_real_time() -> None:
    def vehicle_of(*argv: str) -> list[str]:
        return launcher.vehicle_command(_run_args(*argv))

    assert "--lockstep-speed" not in vehicle_of() and "--speed" not in vehicle_of()
    cmd = vehicle_of("--speed", "5")
    assert "--lockstep" in cmd and cmd[cmd.index("--lockstep-speed") + 1] == "5.0"
    assert "--speed" not in vehicle_of("--realtime")  # the vehicle's own default: real time
    cmd = vehicle_of("--realtime", "--speed", "2")
    assert "--lockstep" not in cmd and "--lockstep-speed" not in cmd
    assert cmd[cmd.index("--speed") + 1] == "2.0"


@pytest.mark.parametrize("value", ["0", "-1", "nan", "inf"])
def test_a_bad_speed_is_exit_2_with_one_line_naming_it(capsys, value: str) -> None:
    n = str(free_instance())
    for args, flag in ((("vehicle", "--lockstep", "--lockstep-speed", value, *SHORT),
                        "--lockstep-speed"),
                       (("vehicle", "--speed", value, *SHORT), "--speed"),
                       (("run", "--mission", MISSION, "--speed", value), "--speed"),
                       (("run", "--mission", MISSION, "--stack", "px4", "--stack-speed", value),
                        "--stack-speed")):
        line = one_line_error(capsys, *args, "--instance", n, "--no-telemetry")
        assert f"{flag} {float(value)}" in line, line


def test_a_speed_where_nothing_takes_it_is_refused(capsys) -> None:
    """A cap nothing would apply is refused, not ignored: ``--lockstep-speed`` of a vehicle in
    real time or of ArduPilot's bridge (ArduPilot paces itself), ``run --stack --speed``."""
    n = str(free_instance())
    for args in (("vehicle", "--lockstep-speed", "2", *SHORT),
                 ("vehicle", "--bridge", "ardupilot", "--lockstep-speed", "2", *SHORT),
                 ("run", "--mission", MISSION, "--stack", "px4", "--speed", "2")):
        line = one_line_error(capsys, *args, "--instance", n, "--no-telemetry")
        assert ("--lockstep-speed 2.0" in line or "--speed 2.0" in line), line

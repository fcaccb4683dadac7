"""The vehicle's flight stack as composed from a mission: a parameter change reaches every
consumer, the onboard loops use the mission's design, a diverged physics is an emergency."""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import common as mavlink

from qfsitl.compose.blocks import controller_config, nominal_estimates
from qfsitl.compose.vehicle import VehicleSetup
from qfsitl.control.gains import PoleSpec, attitude_gains
from qfsitl.mavlink.ports import GCS_PORT, LOOPBACK
from qfsitl.mission.schema import AttitudeLoop, Controller
from sim_vehicle.process import VehicleOptions
from tests.sitl import QuietTelemetry, free_instance


@pytest.fixture
def proc():
    p = VehicleSetup().build_process(VehicleOptions(instance=free_instance()), QuietTelemetry())
    yield p
    for link in p.links:
        link.close()


def test_rotor_limit_change_reaches_physics_links_and_onboard_mixer(proc) -> None:
    flight, vehicle = proc.flight, proc.vehicle
    b = vehicle.params.thrust_factor_n_s2
    assert flight.params.set("SIM_OMEGA_MAX", 200.0)
    assert vehicle.params.omega_max_rad_s == 200.0
    loops = flight.pilot.loops
    assert loops.mixer.w2_max == pytest.approx(200.0**2)  # the onboard mixer
    assert loops.u1_max_n == pytest.approx(4 * b * 200.0**2)  # the onboard thrust limit
    # the offboard link scales normalized rotor commands with the new limit ...
    proc.sent_us = 0  # answers to the state of t = 0
    msg = mavlink.MAVLink_hil_actuator_controls_message(0, [0.5] * 4 + [0.0] * 12, 128, 0)
    proc.offboard._take_actuators(msg)
    assert flight.pilot.external.omega_rad_s == (100.0,) * 4
    # ... and SET_ATTITUDE_TARGET's thrust with the new U1 max
    att = mavlink.MAVLink_set_attitude_target_message(0, 1, 1, 7, [1, 0, 0, 0], 0, 0, 0, 0.5)
    proc.offboard._take_attitude(att)
    assert flight.pilot.external.u1_n == pytest.approx(0.5 * 4 * b * 200.0**2)


def test_mass_change_reaches_the_onboard_loops(proc) -> None:
    assert proc.flight.params.set("SIM_MASS", 0.7)
    assert proc.vehicle.params.mass_kg == pytest.approx(0.7)
    assert proc.flight.pilot.loops.est.mass_kg == pytest.approx(0.7)


def test_onboard_attitude_loop_uses_the_missions_design() -> None:
    slow = Controller(attitude=AttitudeLoop(natural_frequency_hz=2.0, damping=0.9))
    setup = VehicleSetup(controller=slow)
    vehicle = setup.build_vehicle()
    loops = setup.build_flight_stack(vehicle).pilot.loops
    est = nominal_estimates(vehicle.params)
    expected = attitude_gains(PoleSpec(2.0, 0.9), est.inertia_kg_m2, 1.0 / slow.rate_hz)
    assert (loops.attitude_loop.kp, loops.attitude_loop.kd) == expected
    default = attitude_gains(controller_config(Controller()).attitude, est.inertia_kg_m2,
                             1.0 / slow.rate_hz)
    assert expected != default


def test_diverged_physics_is_an_emergency_and_resets_the_vehicle(proc) -> None:
    proc.flight.commander.arm(0.0, force=True)
    proc.vehicle._y[0] = math.nan
    proc.opts.duration_s = 2 * proc.dt_s
    proc.run()
    assert proc.counters["emergencies"] == 1
    c = proc.flight.commander
    assert c.system_status == mavlink.MAV_STATE_EMERGENCY and not c.armed
    assert all(math.isfinite(v) for v in proc.vehicle.y)
    assert c.arm(1.0)[0] == mavlink.MAV_RESULT_DENIED  # "Arming denied: emergency"
    assert c.arm(1.0, force=True)[0] == mavlink.MAV_RESULT_ACCEPTED
    assert c.system_status == mavlink.MAV_STATE_ACTIVE


def test_a_failing_handler_is_counted_and_acked_failed_not_fatal(proc, monkeypatch) -> None:
    def broken(msg, t_s):
        raise ValueError("a field value nobody foresaw")

    sent: list = []
    monkeypatch.setattr(proc.flight, "handle", broken)
    monkeypatch.setattr(proc.gcs, "send", sent.extend)
    monkeypatch.setattr(proc.gcs, "reply", lambda addr, msgs: sent.extend(msgs))
    cmd = mavlink.MAVLink_command_long_message(1, 1, 31000, 0, *([math.nan] * 7))
    proc.gcs.serve(cmd, (LOOPBACK, GCS_PORT))
    assert proc.gcs.handler_errors == 1 and proc.counters["refused_commands"] == 1
    acks = [m for m in sent if m.get_type() == "COMMAND_ACK"]
    assert acks and acks[0].result == mavlink.MAV_RESULT_FAILED and acks[0].command == 31000

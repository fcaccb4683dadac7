"""The vehicle process's links, one module each (a new link is a new file).

A link owns its transport and its codec and implements ``Link``; it hands the process typed
commands through a ``VehiclePort`` (both in ``sim_vehicle.links.contract``):

- ``offboard``: native MAVLink to the offboard controller (state out every period, rotor or
  attitude commands in, services), the lockstep partner;
- ``gcs``: MAVLink to ground stations (streams at their rates, services);
- ``sim_vehicle.bridge``: the flight-stack bridges (PX4 simulator_mavlink, ArduPilot JSON),
  where a real flight stack is the clock: not MAVLink links but the process's ``Partner``
  in place of the onboard flight stack (``contract.Partner``).

Calls go one way: the process calls its links, a link calls only its ``VehiclePort``; no link
imports ``sim_vehicle.process`` (an import-linter contract, ``pyproject.toml``).
"""

from __future__ import annotations

from sim_vehicle.links.contract import (
    AttitudeCommand,
    Command,
    Link,
    RotorCommand,
    Setpoint,
    SigningCommand,
    VehiclePort,
)

__all__ = ["AttitudeCommand", "Command", "Link", "RotorCommand", "Setpoint", "SigningCommand",
           "VehiclePort"]

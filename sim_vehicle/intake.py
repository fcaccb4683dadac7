"""The process's side of a link's setpoint: the lockstep's stamp rules and the command in force.

A link hands the process a checked ``RotorCommand`` or ``AttitudeCommand``
(``sim_vehicle.links.contract``); ``take_setpoint`` decides what it is and, if it is taken,
makes it the pilot's external command (scaled by the vehicle's Ω_max and U1 max).

Lockstep: a command releases the period only if it answers the state sent last (its time
stamp equals that state's; SET_ATTITUDE_TARGET's ``time_boot_ms`` to the millisecond). A
stamp later than the last state sent cannot be an answer: ``FUTURE`` (the process refuses and
counts it). An earlier one (a late answer) is taken as the command in force but releases
nothing, unless it is older than the command in force (a late copy that a newer answer
overtook: duplicated, reordered or delayed on the way): ``STALE`` (dropped and counted,
``stale_commands``). A command with the stamp of the one in force is taken (a duplicate, or
an answer sent again, is the same command; another kind of command for the same state
replaces it). Values were checked by the link first: a bad command is refused whatever its
stamp.
"""

from __future__ import annotations

from enum import Enum

from sim_vehicle.flightstack.pilot import ExternalCommand, Omega4
from sim_vehicle.links.contract import RotorCommand, Setpoint
from sim_vehicle.params import VehicleParams


class Verdict(Enum):
    """What a setpoint turned out to be."""

    TAKEN = "taken"  # in force now (an answer to the last state also released its period)
    FUTURE = "future"  # stamped later than the last state sent: refused
    STALE = "stale"  # older than the command in force: dropped


def take_setpoint(ext: ExternalCommand, cmd: Setpoint, sent_us: int,
                  params: VehicleParams) -> Verdict:
    """Apply ``cmd`` to ``ext`` if it is taken; ``sent_us`` is the time stamp [µs] of the
    last state sent (what an answer echoes)."""
    unit = cmd.unit_us
    sent = sent_us // unit
    if cmd.stamp > sent:
        return Verdict.FUTURE
    stamp_us = cmd.stamp * unit
    if stamp_us < ext.stamp_us:
        return Verdict.STALE
    if isinstance(cmd, RotorCommand):
        k = params.omega_max_rad_s
        c = cmd.controls
        _rotors(ext, (c[0] * k, c[1] * k, c[2] * k, c[3] * k), cmd.armed)
    else:
        if cmd.thrust is not None:
            ext.u1_n = cmd.thrust * params.u1_max_n
        if cmd.q_ref is not None:
            ext.q_ref = cmd.q_ref
        ext.omega_ref_body_rad_s = cmd.body_rates_flu_rad_s
        ext.kind = "attitude"
    ext.stamp_us = stamp_us
    if cmd.stamp == sent:
        ext.answered_us = sent_us
    return Verdict.TAKEN


def _rotors(ext: ExternalCommand, omega_rad_s: Omega4, armed: bool) -> None:
    """Rotor speeds [rad/s] as the command in force."""
    ext.omega_rad_s = omega_rad_s
    ext.armed = armed
    ext.kind = "actuators"


def take_answer(ext: ExternalCommand, omega_rad_s: Omega4, sent_us: int) -> None:
    """What ``take_setpoint`` does with an armed ``RotorCommand`` stamped ``sent_us``, the
    state sent last (the lockstep's answer: never future, never stale, taken), its rotor
    speeds ``omega_rad_s`` [rad/s] (``Ω_i = c_i · Ω_max``) known already (the compiled
    period's checks and speeds, ``sim_vehicle.lockstep_period``)."""
    _rotors(ext, omega_rad_s, True)
    ext.stamp_us = sent_us
    ext.answered_us = sent_us

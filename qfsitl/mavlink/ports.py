"""Every network address qfsitl uses, in one place: loopback, and each port with its base.

All of it is 127.0.0.1; instance ``N`` adds ``N`` to a base (``10·N`` where the stack itself
steps by ten), as PX4's and ArduPilot's SITL do. The vehicle, the apps, the benches and the
tests import these; a test greps the tree so that no port literal lives anywhere else.

MAVLink over UDP (PX4 SITL's scheme):

===================================  =========  ===========================================
who listens                          base       note
===================================  =========  ===========================================
offboard / companion (API link)      14540 + N  PX4 sends its API link from 14580 + N here
vehicle's offboard link              14580 + N  the offboard sends here
vehicle's ground-station link        18570 + N  ground stations send here
vehicle's companion gate             14600 + N  a bridged vehicle: the companion's progress
ground station                       14550      every instance streams here (one GCS sees all);
                                                tests give instance N its own 14550 + N
===================================  =========  ===========================================

Flight-stack bridges: PX4's ``simulator_mavlink`` connects to TCP 4560 + N (we listen);
ArduPilot's SIM_JSON sends servo packets to UDP 9002 + 10·N; ArduCopter serves MAVLink on
TCP 5760 + 10·N (SERIAL0: the companion; SERIAL1, 5762: a ground station; SERIAL2, 5763: the
bridge's external navigation in the ``paper`` profile). Zenoh (TCP): router 7447, vehicle
7450 + N, offboard 7460 + N, tools the first free of 7440..7443. Foxglove WebSocket: 8765.
"""

from __future__ import annotations

LOOPBACK = "127.0.0.1"
"""The only address qfsitl binds or sends to."""

# MAVLink over UDP --------------------------------------------------------------------
OFFBOARD_PORT_BASE = 14540
"""The offboard (companion) listens on 14540 + N: PX4 SITL's API-link peer port."""
VEHICLE_OFFBOARD_PORT_BASE = 14580
"""The vehicle's offboard link listens on 14580 + N (PX4 SITL's API link)."""
VEHICLE_GCS_PORT_BASE = 18570
"""The vehicle's ground-station link listens on 18570 + N (PX4 SITL's GCS link)."""
GCS_PORT = 14550
"""Where ground stations listen; every instance streams here by default (PX4 SITL)."""
VEHICLE_GATE_PORT_BASE = 14600
"""A bridged vehicle's companion gate listens on 14600 + N (``qfsitl run --stack``: the
companion says how far it has answered, ``sim_vehicle.bridge.companion_gate``); clear of
the offboard, vehicle and ground-station bases above and of PX4 SITL's other UDP ports
(``tests/bridge/test_companion_gate.py`` checks instances 0 and 1)."""
SITL_UDP_BASES = (OFFBOARD_PORT_BASE, VEHICLE_OFFBOARD_PORT_BASE, VEHICLE_GCS_PORT_BASE,
                  GCS_PORT)
"""The UDP bases one SITL instance occupies (the GCS port as 14550 + N in the tests)."""

# Flight stacks -----------------------------------------------------------------------
PX4_SEPARATE_API_INSTANCES = 10
"""PX4 SITL instances 0..9 send their API link to 14540 + N; from 10 on every instance sends
it to 14549 (``px4-rc.mavlink``: "use the same ports for more than 10 instances"), where two
companions would collide: a companion flies PX4 instances 0..9 only."""
PX4_SIM_PORT_BASE = 4560
"""PX4's ``simulator_mavlink -t 4560 + N``: TCP, we listen, PX4 connects."""
ARDUPILOT_JSON_PORT_BASE = 9002
"""ArduPilot SIM_JSON: SITL sends servo packets to UDP 9002 + 10·N (``SIM_OUT_PORT``)."""
ARDUPILOT_MAVLINK_TCP_BASE = 5760
"""ArduCopter SITL serves MAVLink (SERIAL0) on TCP 5760 + 10·N."""
ARDUPILOT_SERIAL_OFFSETS = (0, 2, 3)
"""SERIAL0, SERIAL1, SERIAL2 of ArduPilot SITL: TCP 5760, 5762, 5763 (+ 10·N)."""
ARDUPILOT_INSTANCE_STEP = 10
"""ArduPilot SITL steps its ports by ten per instance."""

# Zenoh (TCP) -------------------------------------------------------------------------
ZENOH_ROUTER_PORT = 7447
ZENOH_VEHICLE_PORT_BASE = 7450
ZENOH_OFFBOARD_PORT_BASE = 7460
ZENOH_TOOL_PORT_BASE = 7440
ZENOH_INSTANCE_BASES = (ZENOH_VEHICLE_PORT_BASE, ZENOH_OFFBOARD_PORT_BASE)
"""The TCP bases one instance's telemetry occupies (vehicle and offboard listeners, + N)."""
ZENOH_TOOL_PORTS = 4
"""Tools listen on the first free of 7440..7443."""
ZENOH_SCHEME = "tcp"
"""Every zenoh endpoint is ``tcp/127.0.0.1:PORT``."""

# Foxglove ----------------------------------------------------------------------------
FOXGLOVE_PORT = 8765
"""Foxglove WebSocket server (``ws://127.0.0.1:8765``)."""


def with_instance(base: int, instance: int) -> int:
    """A UDP/TCP ``base`` port (the default or one given on the command line) for
    ``instance``: + N, as PX4 SITL steps its ports."""
    return base + instance


def offboard_port(instance: int = 0) -> int:
    """UDP port the offboard of ``instance`` listens on (14540 + N)."""
    return with_instance(OFFBOARD_PORT_BASE, instance)


def vehicle_offboard_port(instance: int = 0) -> int:
    """UDP port the vehicle's offboard link of ``instance`` listens on (14580 + N)."""
    return with_instance(VEHICLE_OFFBOARD_PORT_BASE, instance)


def vehicle_gcs_port(instance: int = 0) -> int:
    """UDP port the vehicle's ground-station link of ``instance`` listens on (18570 + N)."""
    return with_instance(VEHICLE_GCS_PORT_BASE, instance)


def vehicle_gate_port(instance: int = 0) -> int:
    """UDP port a bridged vehicle of ``instance`` hears its companion's progress on
    (14600 + N)."""
    return with_instance(VEHICLE_GATE_PORT_BASE, instance)


def gcs_port(instance: int | None = None) -> int:
    """The ground station's UDP port: 14550, or 14550 + N for a test's own instance N."""
    return GCS_PORT if instance is None else with_instance(GCS_PORT, instance)


def px4_sim_port(instance: int = 0) -> int:
    """TCP port PX4's simulator_mavlink of ``instance`` connects to (4560 + N)."""
    return with_instance(PX4_SIM_PORT_BASE, instance)


def ardupilot_json_port(instance: int = 0) -> int:
    """UDP port ArduPilot SITL of ``instance`` sends its servo packets to (9002 + 10·N)."""
    return ARDUPILOT_JSON_PORT_BASE + ARDUPILOT_INSTANCE_STEP * instance


def ardupilot_mavlink_port(instance: int = 0, serial: int = 0) -> int:
    """TCP port ArduCopter SITL of ``instance`` serves MAVLink on: SERIAL0 5760 + 10·N,
    SERIAL1 5762 + 10·N, SERIAL2 5763 + 10·N (``serial`` 0, 1, 2)."""
    return (ARDUPILOT_MAVLINK_TCP_BASE + ARDUPILOT_SERIAL_OFFSETS[serial]
            + ARDUPILOT_INSTANCE_STEP * instance)


def zenoh_vehicle_port(instance: int = 0) -> int:
    """TCP port the vehicle of ``instance`` listens on for zenoh (7450 + N)."""
    return with_instance(ZENOH_VEHICLE_PORT_BASE, instance)


def zenoh_offboard_port(instance: int = 0) -> int:
    """TCP port the offboard of ``instance`` listens on for zenoh (7460 + N)."""
    return with_instance(ZENOH_OFFBOARD_PORT_BASE, instance)


def zenoh_tool_ports() -> list[int]:
    """The TCP ports zenoh tools (record, monitor, foxglove) listen on: 7440..7443."""
    return [ZENOH_TOOL_PORT_BASE + i for i in range(ZENOH_TOOL_PORTS)]


def zenoh_endpoint(port: int) -> str:
    """The zenoh endpoint ``tcp/127.0.0.1:PORT`` of a loopback port."""
    return f"{ZENOH_SCHEME}/{LOOPBACK}:{port}"


def udp_url(port: int, listen: bool = True) -> str:
    """pymavlink's URL of a loopback UDP port: ``udpin:127.0.0.1:PORT`` (``listen``) or
    ``udpout:127.0.0.1:PORT``."""
    return f"{'udpin' if listen else 'udpout'}:{LOOPBACK}:{port}"


def tcp_url(port: int) -> str:
    """pymavlink's URL of a loopback TCP port: ``tcp:127.0.0.1:PORT``."""
    return f"tcp:{LOOPBACK}:{port}"


def ws_url(port: int) -> str:
    """The WebSocket URL of a loopback port: ``ws://127.0.0.1:PORT`` (Foxglove)."""
    return f"ws://{LOOPBACK}:{port}"

"""Flight-stack bridges: the paper's quadrotor as the physics of real PX4 and ArduPilot SITL.

- ``geometry``: rotor positions and spins of the paper's "+" and of each stack's motor
  orders, and the stack-output -> rotor mapping derived from them;
- ``environment``: Earth field (WMM), standard atmosphere, GPS, seeded noise;
- ``px4_hil``: PX4's ``simulator_mavlink`` peer (TCP 4560+N, HIL_SENSOR/HIL_GPS/
  HIL_STATE_QUATERNION out, HIL_ACTUATOR_CONTROLS in, freewheel then lockstep);
- ``ardupilot_json``: ArduPilot's JSON physics backend (UDP 9002+10N, servo packets in,
  one JSON line out);
- ``tuning`` / ``paramfiles``: the shipped stack parameter files and how their numbers
  follow from the vehicle parameters.

Each bridge has three parts and calls go one way: a thin transport (``*Server``: the
socket, one turn per ``serve_once``, run by ``_common.serve_bridge``, the one serving loop)
calls the **clock** (``Px4HilClock``, ``ArduPilotJsonClock``: the process's side, no
sockets: it steps the physics, synthesizes the sensors, keeps the stack's clock rule and its
fallback), which calls the **link** (``Px4HilLink``, ``ArduPilotJsonLink``: the wire only,
no physics: it decodes the stack's outputs into typed commands — ``RotorCommand`` of
``sim_vehicle.links.contract``, ``ServoFrame`` — and encodes the state). ``serve(vehicle,
*, stop=..., telemetry=...)`` builds the three and runs them.
"""

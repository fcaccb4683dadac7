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

Each bridge has three parts and calls go one way: a thin transport that is the vehicle
process's partner (``Px4HilBridge``, ``ArduPilotJsonBridge``: the socket, and the
``sim_vehicle.links.contract.Partner`` that ``VehicleProcess.run``, the one loop, drives with
the one lockstep rule, its counters, signals and telemetry) calls the **clock**
(``Px4HilClock``, ``ArduPilotJsonClock``: the process's side, no sockets: the step to take,
the sensors, the stack's clock rule and its fallback), which calls the **link**
(``Px4HilLink``, ``ArduPilotJsonLink``: the wire only, no physics: it decodes the stack's
outputs into typed commands — ``RotorCommand`` of ``sim_vehicle.links.contract``,
``ServoFrame`` — and encodes the state). The process advances the physics;
``qfsitl.compose.vehicle.VehicleSetup.build_bridge_process`` builds the process for a stack.
"""

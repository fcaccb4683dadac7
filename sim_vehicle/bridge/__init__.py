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

Each link is a pure part (bytes in -> physics step -> bytes out, no sockets), a thin
transport class and a ``serve(vehicle, *, stop=..., telemetry=...)`` loop.
"""

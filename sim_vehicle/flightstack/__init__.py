"""The simulated vehicle's own flight stack (PX4-like), pure: no sockets, no clocks.

- ``commander``: arming, flight modes, commands, the offboard failsafe (what to do);
- ``navigator``: what AUTO.TAKEOFF / LOITER / RTL / MISSION / LAND fly, and the takeoff,
  return, reposition and mission commands; ``trajectory``: its straight-line,
  trapezoidal-speed legs; ``mission_flight``: AUTO.MISSION's item-by-item flight;
- ``pilot``: the commander's motion -> rotor commands, with the onboard loops handed in;
- ``parameters``: the parameter table (derived from the vehicle's data file and the
  commander's settings) and the parameter microservice;
- ``missions``: the mission microservice and the storage of the waypoint plans (mission,
  geofence, rally; the autopilot's plans, not qfsitl's mission files); ``plan_items``: their
  items and feasibility checks; ``plan_wire``: the plan ids on the wire; ``qgc_plan``:
  QGroundControl .plan files; ``geofence``: the fence check and its breach action;
- ``streams``: the message-interval scheduler;
- ``stack``: ``OnboardFlightStack``, all of the above for one vehicle.
"""
